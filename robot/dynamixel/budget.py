"""The bus budget: bytes per cycle and wire time at the baud, and the frame rates it can carry.

Every frame sends one SYNC_WRITE of goal positions; state is read with SYNC_READs at lower
rates. Wire time counts 10 bits per byte (8N1), each servo's Return Delay Time before its reply,
and one USB latency-timer wait per transfer that expects replies.

Some reads can wait (``POSTPONABLE``): given a read deadline (nsa live's output loop sets the
next goal write's time), the backend starts one only in a frame that has time left for it, else
a later frame (``robot.dynamixel.backend``), so they take turns in the frames' spare time and
never delay a goal write. A frame must therefore fit its period with the goal write, every read
that cannot wait falling due in it, and the longest read that can; without a deadline (nsa
replay) every read due runs in its frame, and the frame must carry them all (``postpone``
False). What waiting costs is said too: ``wait_s``, the longest a read that can wait is held
back by the backend's rule, and ``found_within_s``, the bound on finding a servo stopped by its
Bus Watchdog that gives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from robot.config import WATCHDOG_CHECK_HZ, RigConfig
from robot.errors import SafetyError

# SYNC_WRITE: header(4) id(1) len(2) inst(1) addr(2) size(2) crc(2) + n*(id + data)
SYNC_WRITE_OVERHEAD, SYNC_ID = 14, 1
# SYNC_READ request: the same 14 + n ids; each status reply: header(4) id len(2) inst err crc(2) + data
STATUS_OVERHEAD = 11

# The register blocks the backend reads (bytes per servo) for each state_rate_hz key, in the
# order it starts them in a frame (DynamixelBackend._poll).
# present current..position; input voltage..temperature; the Bus Watchdog (address 98)
READ_BLOCKS = {"position": 10, "temperature": 3, "watchdog": 1}
# Reads the next goal write does not need, so they can wait a few frames: the temperature block
# (a servo heats over seconds, and the alert bit of every status packet, the position read's
# too, says at once that it shut itself down) and the Bus Watchdog check (a wait only adds to
# the time until a stopped servo is found: ``found_within_s``). The position block cannot wait:
# the gate steps from it, and its status packets carry the alert bits every frame.
POSTPONABLE = frozenset({"temperature", "watchdog"})
# The backend's rule for starting a read given a deadline: its wire time plus READ_MARGIN_S (the
# SDK's per-packet Python work, a reply's scheduling) must fit before the deadline, else it waits
# for a frame with time, up to POSTPONE_MAX of its own periods overdue (then it starts anyway, and
# what does not fit is taken next frame). The deadline nsa live's output loop sets is
# READ_GUARD_S before the next goal write (nsa.live.output.READ_GUARD_S, the same number).
READ_MARGIN_S = 0.0015
POSTPONE_MAX = 2.0
READ_GUARD_S = 0.0008


@dataclass(frozen=True)
class Transfer:
    name: str
    rate_hz: float
    tx_bytes: int
    rx_bytes: int
    replies: int
    postponable: bool = False   # it can wait for a frame with time (POSTPONABLE)

    def wire_s(self, baud: int, return_delay_us: float, latency_ms: float) -> float:
        t = (self.tx_bytes + self.rx_bytes) * 10.0 / baud + self.replies * return_delay_us * 1e-6
        return t + (latency_ms * 1e-3 if self.replies else 0.0)


@dataclass(frozen=True)
class BusBudget:
    baudrate: int
    frame_rate: float
    n_servos: int
    return_delay_us: float
    latency_ms: float
    transfers: tuple[Transfer, ...]
    # the backend is given a read deadline (nsa live), so the reads that can wait take turns in
    # the frames' spare time; False: every read due runs in its frame (nsa replay)
    postpone: bool = True

    @property
    def period_ms(self) -> float:
        return 1000.0 / self.frame_rate

    def _ms(self, t: Transfer) -> float:
        return 1000.0 * t.wire_s(self.baudrate, self.return_delay_us, self.latency_ms)

    def _waits(self, t: Transfer) -> bool:
        return self.postpone and t.postponable

    @property
    def worst_cycle_ms(self) -> float:
        """The longest frame: the goal write, every read that cannot wait falling due in it, and
        the longest read that can (they take turns); every read when reads are not postponed."""
        fixed = sum(self._ms(t) for t in self.transfers if not self._waits(t))
        return fixed + max((self._ms(t) for t in self.transfers if self._waits(t)), default=0.0)

    @property
    def all_due_ms(self) -> float:
        """A frame in which every read falls due (the worst frame before session 29)."""
        return sum(self._ms(t) for t in self.transfers)

    def wait_s(self, name: str, *, phases: int = 8, seconds: float = 1.0) -> float:
        """The longest the read ``name`` ("watchdog read") is held back after the first frame in
        which it falls due (a whole number of frames), by the backend's rule (READ_MARGIN_S,
        READ_GUARD_S, POSTPONE_MAX) on this budget's wire times: in every frame of ``seconds`` of
        the reads that cannot wait (their schedules started at ``phases`` points of their
        periods), it falls due together with every other read that can wait (the worst contention;
        those before it in the backend's order go first). 0 for a read that cannot wait, or when
        reads are not postponed."""
        (read,) = [t for t in self.transfers if t.name == name]
        if not self._waits(read):
            return 0.0
        period = 1.0 / self.frame_rate
        room = period - READ_MARGIN_S - READ_GUARD_S
        fixed = [t for t in self.transfers if t.replies and not self._waits(t)]
        waiting = [t for t in self.transfers if self._waits(t)]   # the backend's order
        goal = sum(self._ms(t) for t in self.transfers if not t.replies) / 1e3
        horizon = math.ceil(POSTPONE_MAX * self.frame_rate / min(t.rate_hz for t in waiting)) + 1
        n = int(seconds * self.frame_rate)
        worst = 0
        for combo in range(phases ** len(fixed)):
            due = {}
            for t in fixed:
                combo, p = divmod(combo, phases)
                due[t.name] = p / phases / t.rate_hz
            load = []   # per frame: the goal write and the reads that cannot wait due in it
            for i in range(n + horizon):
                now, used = i * period, goal
                for t in fixed:
                    if now >= due[t.name] - 1e-12:
                        used += self._ms(t) / 1e3
                        nxt = due[t.name] + 1.0 / t.rate_hz   # the backend's _schedule: keep the phase
                        due[t.name] = nxt if now - nxt < 1.0 / t.rate_hz else now + 1.0 / t.rate_hz
                load.append(used)
            for i in range(n):
                pending = list(waiting)
                for j in range(i, n + horizon):
                    used = load[j]
                    for t in list(pending):
                        wire = self._ms(t) / 1e3
                        if used + wire > room and (j - i) * period < POSTPONE_MAX / t.rate_hz - 1e-12:
                            continue
                        used += wire
                        pending.remove(t)
                    if read not in pending:
                        worst = max(worst, j - i)
                        break
        return worst * period

    def found_within_s(self) -> float | None:
        """The bound on finding a servo stopped by its Bus Watchdog while the host kept sending,
        until a goal write moves it again: the check's period and its longest wait (``wait_s``),
        the frame its due time falls in, and the frame after the recovery. With reads postponed
        (a read deadline) the recovery also waits for the frames' next position read (it says
        where each servo stopped) and for a frame with time for its writes: the next one when a
        frame has room for them beside the goal write, else up to ``POSTPONE_MAX`` position
        periods (robot.dynamixel.backend._recover_found). None without a check. (1 Mbps, the
        shipped 18 servos at 100 Hz: 250 + 40 + 10 + 20 + 10 + 10 = 340 ms.)"""
        check = [t for t in self.transfers if t.name == "watchdog read"]
        if not check:
            return None
        bound = 1.0 / check[0].rate_hz + self.wait_s("watchdog read") + 2.0 / self.frame_rate
        if not self.postpone:
            return bound
        position = [t for t in self.transfers if t.name == "position read"]
        pos_hz = position[0].rate_hz if position else self.frame_rate
        period = 1.0 / self.frame_rate
        writes = sum(self._ms(t) for t in recovery_transfers(self.n_servos)) / 1e3
        goal = sum(self._ms(t) for t in self.transfers if not t.replies) / 1e3
        room = goal + writes + READ_MARGIN_S + READ_GUARD_S <= period
        return bound + math.ceil(self.frame_rate / pos_hz - 1e-9) * period + \
            (period if room else POSTPONE_MAX / pos_hz)

    @property
    def mean_cycle_ms(self) -> float:
        return sum(self._ms(t) * min(1.0, t.rate_hz / self.frame_rate) for t in self.transfers)

    @property
    def bytes_per_cycle(self) -> float:
        return sum((t.tx_bytes + t.rx_bytes) * min(1.0, t.rate_hz / self.frame_rate) for t in self.transfers)

    @property
    def utilisation(self) -> float:
        return self.mean_cycle_ms / self.period_ms

    @property
    def max_frame_rate(self) -> float:
        return 1000.0 / self.worst_cycle_ms

    def min_baudrate(self) -> int | None:
        """The slowest standard baud at which this frame rate fits, if any."""
        for b in (57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000):
            if replace(self, baudrate=b).worst_cycle_ms <= self.period_ms:
                return b
        return None

    def row(self) -> dict[str, float | int]:
        return {"baud": self.baudrate, "servos": self.n_servos, "frame_hz": self.frame_rate,
                "bytes_per_cycle": round(self.bytes_per_cycle, 1), "mean_ms": round(self.mean_cycle_ms, 3),
                "worst_ms": round(self.worst_cycle_ms, 3), "period_ms": round(self.period_ms, 3),
                "utilisation": round(self.utilisation, 4), "max_frame_hz": round(self.max_frame_rate, 1),
                "fits": self.worst_cycle_ms <= self.period_ms, "all_due_ms": round(self.all_due_ms, 3),
                "postponed": self.postpone}

    def check(self) -> None:
        """Refuse, with the numbers, a frame rate the bus cannot carry."""
        if self.worst_cycle_ms <= self.period_ms:
            return
        parts = ", ".join(f"{t.name} {self._ms(t):.2f} ms" + (" (can wait)" if self._waits(t) else "")
                          for t in self.transfers)
        b = self.min_baudrate()
        fix = f"lower [rig].frame_rate to {math.floor(self.max_frame_rate)} Hz or less"
        if b:
            fix += f", or raise the baud rate to {b}"
        if self.latency_ms > 1.0:
            fix += f", or set the USB latency timer to 1 ms (it is {self.latency_ms:g} ms)"
        raise SafetyError(f"bus budget: {self.n_servos} servos at {self.frame_rate:g} Hz need "
                          f"{self.worst_cycle_ms:.2f} ms per cycle at {self.baudrate} baud ({parts}; "
                          f"Return Delay {self.return_delay_us:g} us, USB latency {self.latency_ms:g} ms) "
                          f"but a cycle is {self.period_ms:.2f} ms"
                          + ("; the reads that can wait take turns, the longest counted" if any(
                              self._waits(t) for t in self.transfers) else "") + f"; {fix}")


def read_transfer(name: str, rate_hz: float, n_servos: int, block_bytes: int,
                  postponable: bool = False) -> Transfer:
    """One SYNC_READ of a ``block_bytes`` register block from ``n_servos`` servos."""
    return Transfer(name, rate_hz, SYNC_WRITE_OVERHEAD + n_servos * SYNC_ID,
                    n_servos * (STATUS_OVERHEAD + block_bytes), n_servos, postponable)


def recovery_transfers(n_servos: int) -> tuple[Transfer, ...]:
    """The writes of a Bus Watchdog recovery of ``n_servos`` (robot.dynamixel.backend._recover):
    address 98 cleared, the goals set where they stopped, Profile Velocity again (SYNC_WRITEs),
    the watchdog re-armed (a broadcast WRITE: header 4, id, length 2, instruction, address 2,
    value, CRC 2). No replies."""
    return (Transfer("recovery: clear 98", 0.0, SYNC_WRITE_OVERHEAD + n_servos * (SYNC_ID + 1), 0, 0),
            Transfer("recovery: goals", 0.0, SYNC_WRITE_OVERHEAD + n_servos * (SYNC_ID + 4), 0, 0),
            Transfer("recovery: profile velocity", 0.0, SYNC_WRITE_OVERHEAD + n_servos * (SYNC_ID + 4), 0, 0),
            Transfer("recovery: re-arm", 0.0, 13, 0, 0))


def bus_budget(rig: RigConfig, baudrate: int | None = None, *, latency_ms: float = 1.0,
               return_delay_us: float | None = None, frame_rate: float | None = None,
               postpone: bool = True) -> BusBudget:
    """The rig's bus at ``frame_rate`` (default ``[rig].frame_rate``); ``postpone`` False for a
    caller that gives the backend no read deadline (nsa replay: every read due in one frame)."""
    n = len(rig.servos)
    transfers = [Transfer("goal write", rig.frame_rate if frame_rate is None else frame_rate,
                          SYNC_WRITE_OVERHEAD + n * (SYNC_ID + 4), 0, 0)]
    rates = {"watchdog": WATCHDOG_CHECK_HZ, **rig.bus.state_rate_hz}
    for key, size in READ_BLOCKS.items():   # (in the order the backend starts them)
        rate = rates.get(key, 0.0)
        if rate <= 0:
            continue
        transfers.append(read_transfer(f"{key} read", float(rate), n, size, key in POSTPONABLE))
    return BusBudget(baudrate or rig.bus.baudrate, rig.frame_rate if frame_rate is None else frame_rate, n,
                     rig.bus.return_delay_us if return_delay_us is None else return_delay_us, latency_ms,
                     tuple(transfers), postpone)
