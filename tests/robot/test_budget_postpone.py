"""The reads that can wait (the temperature block, the Bus Watchdog check) take turns in the
frames' spare time instead of counting in every frame of the bus budget: session 28 counted the
4 Hz read of address 98 in the worst frame, and nsa live lowered the shipped rig's output from
120 to 74 Hz (docs/results/latency.md, final_tree_session28). Real SDK on the simulated chain
in virtual time, driven by the output's own deadline loop at 100 Hz."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from nsa.cli import _bus_output_rate, _replay_bus_check
from nsa.live.config import LiveConfig
from nsa.live.output import READ_GUARD_S, DeadlineSender, PlayoutSchedule
from robot.config import ServoConfig
from robot.dynamixel.backend import DynamixelBackend
from robot.dynamixel.budget import POSTPONABLE, READ_GUARD_S as BUDGET_GUARD_S, bus_budget
from robot.dynamixel.tables import Reg
from robot.errors import SafetyError
from robot.safety import SafetyGate
from robot.simulated.chain import SimChain
from robot.simulated.fakeport import FakePortHandler
from robot.simulated.protocol import SYNC_WRITE

TICK_RAD = 2 * math.pi / 4096


def _more_servos(rig, n: int):
    """The rig with ``n`` servos (copies of its first, new ids and names)."""
    first = rig.servos[0]
    servos = tuple(dataclasses.replace(first, name=f"s{i}", id=i) for i in range(1, n + 1))
    assert all(isinstance(s, ServoConfig) for s in servos)
    return dataclasses.replace(rig, servos=servos, constraints=(),
                               safety=dataclasses.replace(rig.safety, continue_without=()))


def test_the_shipped_rig_runs_its_output_at_100_hz_at_1_mbps(rig) -> None:
    cfg = LiveConfig.load()
    assert cfg.output_hz == 120.0 and rig.bus.baudrate == 1_000_000
    # until session 29 the 4 Hz check counted in every frame: 13.46 ms, 74 Hz
    assert _bus_output_rate(cfg, rig).output_hz == 100.0
    b = bus_budget(rig, frame_rate=100.0)
    print(b.row(), {t.name: round(b._ms(t), 3) for t in b.transfers})
    assert {t.name for t in b.transfers if t.postponable} == {f"{k} read" for k in POSTPONABLE}
    # goal write 1.04 + position 5.10 (every frame) + the longest read that can wait (temperature 3.84)
    assert b.worst_cycle_ms == pytest.approx(1.04 + 5.10 + 3.84, abs=1e-6)
    assert b.worst_cycle_ms <= b.period_ms
    assert b.all_due_ms == pytest.approx(b.worst_cycle_ms + 3.48, abs=1e-6)
    assert b.max_frame_rate == pytest.approx(100.2, abs=0.05)
    # what waiting costs: the check is held back up to 4 frames (the temperature read ahead of it)
    assert b.wait_s("watchdog read") == pytest.approx(0.04) and b.wait_s("position read") == 0.0
    # + the frame its due time falls in, the next position read (2 frames: it says where each servo
    # stopped), the frame of the recovery's writes, and the goal write after it
    assert b.found_within_s() == pytest.approx(0.25 + 0.04 + 0.01 + 0.02 + 0.01 + 0.01)
    assert bus_budget(rig, frame_rate=100.0, postpone=False).found_within_s() == pytest.approx(0.25 + 0.02)
    assert READ_GUARD_S == BUDGET_GUARD_S   # the budget plays the output loop's deadline


def test_a_rig_whose_reads_that_cannot_wait_do_not_fit_still_lowers_the_rate(rig) -> None:
    cfg = LiveConfig.load()
    big = _more_servos(rig, 30)
    b = bus_budget(big, frame_rate=cfg.output_hz)
    fixed = sum(b._ms(t) for t in b.transfers if not t.postponable)
    # 30 servos: goal write 1.64 + position 7.74 ms; + the temperature read, 5.64 ms, does not fit 10 ms
    assert fixed < 10.0 < b.worst_cycle_ms
    out = _bus_output_rate(cfg, big)
    assert out.output_hz == math.floor(b.max_frame_rate) < 100.0
    assert bus_budget(big, frame_rate=out.output_hz).worst_cycle_ms <= 1000.0 / out.output_hz
    # the goal write alone does not fit at 57 600 baud (18.06 ms): down to the rig's own rate
    slow = dataclasses.replace(rig, bus=dataclasses.replace(rig.bus, baudrate=57_600))
    assert _bus_output_rate(cfg, slow).output_hz == rig.frame_rate
    with pytest.raises(SafetyError, match=r"the reads that can wait take turns"):
        bus_budget(slow).check()


def test_replay_gives_no_read_deadline_so_its_check_counts_every_read(rig) -> None:
    """nsa replay sends with no read deadline: every read due runs in its frame. 24 servos at
    60 Hz: all four transfers in one frame are 16.76 ms (> 16.67), though live's frames fit."""
    r24 = _more_servos(rig, 24)
    live, replay = bus_budget(r24, frame_rate=60.0), bus_budget(r24, frame_rate=60.0, postpone=False)
    assert replay.worst_cycle_ms == replay.all_due_ms == live.all_due_ms > 1000.0 / 60.0 > live.worst_cycle_ms
    assert replay.wait_s("watchdog read") == 0.0
    with pytest.raises(SafetyError, match="nsa replay sends each of the motion's 60 frames a second"):
        _replay_bus_check(r24, 60.0)
    _replay_bus_check(rig, 60.0)


# -- the output's deadline loop at 100 Hz on the real SDK ----------------------------------------


class GoalsChain(SimChain):
    """The chain, keeping every goal SYNC_WRITE (address 116) it took: arrival time, goals (ticks)."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.writes: list[tuple[float, np.ndarray]] = []

    def _handle(self, pkt):
        out = super()._handle(pkt)
        if pkt.instruction == SYNC_WRITE and int.from_bytes(pkt.params[0:2], "little") == 116:
            self.writes.append((self.now, np.array([s.get(Reg.GOAL_POSITION) for s in self.servos.values()])))
        return out


class Loop:
    """The rig on the chain, and DeadlineSender (nsa live's output loop) at ``rate_hz`` over it."""

    def __init__(self, rig, rate_hz: float):
        self.rig = rig
        self.rate_hz = rate_hz
        self.chain = GoalsChain.from_rig(rig)
        self.backend = DynamixelBackend(rig, port_handler=FakePortHandler(self.chain, latency_ms=1.0),
                                        clock=self.clock)
        self.gate = SafetyGate(self.backend, rig, clock=self.clock, sleep=self.sleep)
        self.k = 0
        self.t0 = 0.0

    def clock(self) -> float:
        return self.chain.now

    def sleep(self, dt: float) -> None:
        self.chain.advance_to(self.chain.now + dt)

    def run(self, seconds: float, pose, at: tuple[float, object] | None = None) -> None:
        """The deadline loop for ``seconds``, putting ``pose(k)`` as each motion frame is due;
        ``at`` = (s into the run, fn): ``fn()`` once, on the first pass after it."""
        fps = self.rig.frame_rate
        schedule = PlayoutSchedule(1.0 / fps)
        sender = DeadlineSender(self.gate, self.rate_hz, schedule, clock=self.clock, sleep=self.sleep)
        t0 = self.chain.now
        hook = None if at is None else [t0 + at[0], at[1]]

        def poll() -> bool:
            now = self.chain.now
            if hook is not None and now >= hook[0]:
                hook[1]()
                hook[0] = math.inf
            while self.k <= (now - t0) * fps:
                schedule.put(self.k, pose(self.k), now)
                self.k += 1
            return now < t0 + seconds and self.gate.fault is None
        sender.run(poll)
        self.t0 = t0


@pytest.mark.parametrize("rate_hz", [100.0, 60.0])
@pytest.mark.parametrize("phase", [0.0, 0.3, 0.55, 0.8])
def test_in_the_live_loop_the_check_still_finds_a_stopped_head_within_the_stated_bound(rig, phase, rate_hz) -> None:
    """Every goal write on its 10 ms tick, the reads that can wait postponed (never cut), and a
    head whose Bus Watchdog fired while the host kept sending moves again within the budget's
    ``found_within_s`` (``phase``: where in the check's period it stops; at 60 Hz too, where
    session 28's bound of one check period and two frames now holds for replay only), at most one speed cap
    per write from where each servo stopped; the recovery's writes wait for the frames' next
    position read and a tick with time for them, so no goal write is late for it either."""
    lo, hi = np.array([s.min for s in rig.servos]), np.array([s.max for s in rig.servos])
    vmax = np.array([s.max_speed for s in rig.servos])

    def sweep(k: int) -> np.ndarray:   # limit to limit at full speed
        return hi if (k // 40) % 2 == 0 else lo

    RATE_HZ = rate_hz
    bound = bus_budget(rig, frame_rate=RATE_HZ).found_within_s()
    loop = Loop(rig, RATE_HZ)
    fired: list[tuple[float, int, np.ndarray]] = []

    def fire() -> None:   # the head stops while the host keeps sending
        loop.chain.fire_watchdogs()
        # (a servo that was moving sets its goal where it stops: the goals after the stop)
        stopped = np.array([sv.get(Reg.GOAL_POSITION) for sv in loop.chain.servos.values()])
        fired.append((loop.chain.now, len(loop.chain.writes), stopped))

    t_stop = 1.0 + phase * 0.25
    with loop.gate:
        loop.run(t_stop + 0.6, lambda k: sweep(k) if k < t_stop * rig.frame_rate else hi, at=(t_stop, fire))
        b = loop.backend
        print(f"phase {phase}: postponed {b.reads_postponed}, cut {b.bus.stats.cut_reads}, "
              f"recoveries {b.watchdog_recoveries}")
        assert loop.gate.fault is None
        (rec,) = b.watchdog_recoveries
        assert rec["found"] == "check" and len(rec["servos"]) == 18
        postponed, cut = b.reads_postponed, b.bus.stats.cut_reads
        assert all(np.isfinite(st.temperature) for st in b.read_state().values())
    ((t_fired, n_before, frozen),) = fired
    t = np.array([w[0] for w in loop.chain.writes])
    goals = np.array([w[1] for w in loop.chain.writes])
    units = [loop.backend.units[s.name] for s in rig.servos]
    q = np.array([[u.to_rad(int(v)) for u, v in zip(units, row)] for row in goals])
    # the goal writes: one per 10 ms tick, none later for a read or the recovery (from 0.1 s into
    # the run: its first ticks wait for the playout's first frame). Until session 29 the recovery
    # read the positions itself and wrote at once (7.8 ms of wire at 1 Mbps): the next tick's goal
    # write came 2.33 ms late. Off the grid now only the recovery's own write of where each servo
    # stopped, in a tick's spare time.
    t_rec = rec["time"]
    tt = t[t > loop.t0 + 0.1]
    ticks = (tt * RATE_HZ) % 1.0
    # how far past its tick each write came (the run's ticks: where most writes came)
    phase_of = ((ticks - np.median(ticks) + 0.5) % 1.0 - 0.5) / RATE_HZ
    off = np.flatnonzero(np.abs(phase_of) > 1e-6)
    print(f"{len(tt)} writes, off the tick {[(round(tt[i], 5), round(1e3 * phase_of[i], 3)) for i in off]}, "
          f"recovery ended {t_rec:.5f}")
    assert len(off) == 1 and tt[off[0]] < t_rec, "a read or the recovery delayed a goal write"
    assert np.all(np.diff(tt[np.abs(phase_of) <= 1e-6]) <= 1.0 / RATE_HZ + 1e-6), "a tick without its goal write"
    after = np.arange(len(t)) >= n_before
    moved = np.flatnonzero(after & np.any(goals != frozen, axis=1))
    assert len(moved), "the head stood still: the check never found the stop"
    print(f"phase {phase}: moved {1e3 * (t[moved[0]] - t_fired):.1f} ms after the stop (bound {1e3 * bound:.0f} ms)")
    assert t[moved[0]] - t_fired <= bound
    # every write steps at most max_speed x its interval (one tick of rounding) from the last
    step = np.abs(np.diff(q[n_before - 1:], axis=0))
    dt = np.diff(t[n_before - 1:])[:, None]
    assert np.all(step <= vmax * np.maximum(dt, 1.0 / RATE_HZ) + 1.5 * TICK_RAD), \
        f"a goal jumped {np.max(step / (vmax / RATE_HZ)):.1f} speed caps"
    # the reads that can wait waited at 100 Hz (at 60 Hz every one fits its frame), and were never cut
    assert (postponed >= 1 or RATE_HZ == 60.0) and cut == 0
