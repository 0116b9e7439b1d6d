"""The goal write never waits behind a state read (issue 11): the output's deadline loop tells
the gate when the next write is due, the backend starts a read only when it fits before then
and cuts one that runs late. Run on the real SDK against the simulated chain in virtual time,
with a 16 ms USB latency timer (what the SDK assumes for a pty: a missing reply costs 34 ms),
and replies the host gets late by injection. The safety behaviour of a silent servo and of a
bus that is down is kept: a read left open over a tick still gives each reply its own timeout."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.live.output import DeadlineSender, PlayoutSchedule
from robot.dynamixel.backend import BUS_DOWN_S, KEEP_ALIVE_FRAMES, DynamixelBackend
from robot.safety import SafetyGate
from robot.simulated.chain import SimChain
from robot.simulated.fakeport import FakePortHandler

RATE_HZ = 120.0
PERIOD = 1.0 / RATE_HZ
JAW = 4   # config/rig.toml: the jaw's id


class Rig:
    def __init__(self, rig, latency_ms: float = 16.0):
        self.rig = rig
        self.chain = SimChain.from_rig(rig)
        self.port = FakePortHandler(self.chain, latency_ms=latency_ms)
        # a pty's bus: the SDK's 16 ms latency margin in every reply timeout, none on the wire
        self.backend = DynamixelBackend(rig, port_handler=self.port, clock=self.clock, check_budget=False)
        self.gate = SafetyGate(self.backend, rig, clock=self.clock, sleep=self.sleep)

    def __enter__(self) -> "Rig":
        self.gate.__enter__()
        self.backend._budget_latency_ms = 0.0
        return self

    def __exit__(self, *exc) -> None:
        self.gate.__exit__(*exc)

    def clock(self) -> float:
        return self.chain.now

    def sleep(self, dt: float) -> None:
        self.chain.advance_to(self.chain.now + dt)

    def run(self, seconds: float, *, bounded: bool = True, frames: bool = True) -> list[float]:
        """The deadline loop for ``seconds`` (frames of a slow jaw wave put as they are due, or
        none); returns the times goal SYNC_WRITEs reached the chain."""
        schedule = PlayoutSchedule(1.0 / self.rig.frame_rate)
        gate = self.gate if bounded else _Unbounded(self.gate)
        sender = DeadlineSender(gate, RATE_HZ, schedule, clock=self.clock, sleep=self.sleep)
        t_end = self.chain.now + seconds
        t0 = self.chain.now
        writes: list[float] = []
        n0 = self.chain.stats.packets["SYNC_WRITE"]
        k = 0
        q = np.array([s.neutral for s in self.rig.servos])

        def poll() -> bool:
            nonlocal k, n0
            now = self.chain.now
            n = self.chain.stats.packets["SYNC_WRITE"]
            if n > n0:
                writes.append(self.chain.stats.last_goal[JAW])
                n0 = n
            while frames and k <= (now - t0) * self.rig.frame_rate:
                qk = q.copy()
                qk[self.rig.servo_names.index("jaw")] = 0.05 * np.sin(k / 20.0)
                schedule.put(k, qk, now)
                k += 1
            return now < t_end and gate.fault is None
        sender.run(poll)
        return writes


class _Unbounded:
    """The gate without ``set_read_deadline``: reads wait for their replies' own timeouts."""

    def __init__(self, gate: SafetyGate):
        self._gate = gate

    def __getattr__(self, name: str):
        if name == "set_read_deadline":
            raise AttributeError(name)
        return getattr(self._gate, name)


@pytest.mark.parametrize("bounded", [True, False])
def test_a_late_reply_does_not_delay_the_next_goal_write(rig, bounded) -> None:
    r = Rig(rig)
    with r:
        r.run(0.3, bounded=bounded)
        # the host gets the jaw's next 3 replies 30 ms late (a busy tty layer, a USB timer)
        r.chain.delay_replies(JAW, 0.030, count=3)
        writes = np.array(r.run(0.5, bounded=bounded))
        gaps = np.diff(writes)
        stats = r.backend.bus.stats
        print(f"bounded={bounded}: max goal-write gap {1e3 * gaps.max():.1f} ms, cut reads {stats.cut_reads}, "
              f"late replies {stats.late_replies}, timeouts {dict(stats.timeouts)}")
        assert r.gate.fault is None
        if bounded:
            # every write on its tick (one tick of slack for the tick's own work)
            assert gaps.max() <= 2 * PERIOD, "a late reply delayed the goal write"
            assert stats.cut_reads >= 1 and stats.late_replies >= 1
            assert not stats.timeouts and stats.missing_replies == 0   # late is not silent
            assert JAW in r.backend._fast.ids                         # nor isolated
            assert stats.corrupt_replies == 0                        # nor taken apart
        else:   # the same late replies without the deadline: the write waits behind the read
            assert gaps.max() > 0.025


def test_a_read_that_does_not_fit_waits_for_a_tick_with_time(rig) -> None:
    r = Rig(rig, latency_ms=1.0)
    with r:
        r.run(1.2)
        b = r.backend
        # the 1 Hz temperature read falls due with the 60 Hz position read now and then: they
        # do not both fit one 8.3 ms tick at 1 Mbps, so one waits for the next tick
        assert b.reads_postponed >= 1
        assert b.bus.stats.cut_reads == 0
        assert all(np.isfinite(st.temperature) for st in b.read_state().values())


def test_a_servo_that_stays_silent_is_still_isolated_and_declared_gone(rig) -> None:
    r = Rig(rig)
    with r:
        r.run(0.2)
        r.chain.vanish(JAW)
        r.run(0.6)
        # the jaw is not in safety.continue_without: its loss is a fault, the safe state follows
        assert r.gate.fault is not None and r.gate.fault.kind == "comm"
        assert "jaw" in r.gate.fault.message and r.gate.mode == "fault"


def test_a_bus_that_goes_down_is_still_a_fault(rig) -> None:
    r = Rig(rig)
    with r:
        r.run(0.2)
        for s in rig.servos:
            r.chain.vanish(s.id)
        t0 = r.chain.now
        r.run(1.0)
        assert r.gate.fault is not None and r.gate.fault.kind == "comm"
        assert "bus-wide" in r.gate.fault.message
        # BUS_DOWN_S of reads with no reply (a tty layer late for a moment is not a bus gone:
        # tests/robot/test_late_replies.py), after the first such read's own timeouts (34 ms here)
        assert BUS_DOWN_S <= r.gate.fault.time - t0 < BUS_DOWN_S + 0.1


def test_with_no_frames_the_last_goals_go_out_at_the_frame_cadence(rig) -> None:
    r = Rig(rig, latency_ms=1.0)
    with r:
        writes = np.diff(r.run(0.2, frames=False))   # before the watchdog's neutral ease (250 ms)
    # keep-alive: the last goals again once KEEP_ALIVE_FRAMES of a frame passed without one
    assert len(writes) >= 8
    assert writes.max() <= KEEP_ALIVE_FRAMES / rig.frame_rate + PERIOD + 1e-6
