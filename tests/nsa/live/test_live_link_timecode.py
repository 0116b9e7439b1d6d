"""The Live Link Face packets' frame time (``nsa.live.stream.TimeOfDay``): the local time of day
at the packet's frame rate, as the app stamps it, so an engine that syncs sources on timecode
lines nsa up with its own clock. Injected clocks (wall, monotonic, UTC offset), no sleeps; the
packets go through a real localhost socket and this project's test decoder.

- frame = floor(local seconds since midnight x fps), sub-frame the fraction in [0, 1);
- a wall clock stepped back never moves frame times back (the monotonic clock bridges it until
  the wall clock catches up); a step forward is followed;
- past midnight the count runs on (24:00:00:00 and up), never wrapping back within a session."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.live.stream import LiveLinkUdp, PacketReceiver, TimeOfDay
from tests.nsa.live.test_live_link_stream import decode

# 2026-12-17 13:45:30.25 UTC; in a zone one hour ahead that is 14:45:30.25 local
NOON_ISH = 1797515130.25
assert NOON_ISH % 86400 == 13 * 3600 + 45 * 60 + 30.25


class Clocks:
    """A wall clock and a monotonic clock that the test moves."""

    def __init__(self, wall: float, offset: float = 3600.0) -> None:
        self.w, self.m, self.offset = wall, 100.0, offset

    def tick(self, dt: float, wall_step: float = 0.0) -> None:
        self.m += dt
        self.w += dt + wall_step

    def clock(self, fps: int) -> TimeOfDay:
        return TimeOfDay(fps, wall=lambda: self.w, mono=lambda: self.m, utc_offset=lambda w: self.offset)


def timecode(frame: int, sub: float, fps: int) -> str:
    """HH:MM:SS:FF.sss, the app's CSV timecode, from a packet's frame time."""
    s, ff = divmod(frame, fps)
    return f"{s // 3600:02d}:{s // 60 % 60:02d}:{s % 60:02d}:{ff:02d}{f'{sub:.3f}'[1:]}"


def test_packets_carry_the_local_time_of_day_at_their_frame_rate() -> None:
    c = Clocks(NOON_ISH)
    with PacketReceiver() as rx:
        with LiveLinkUdp("127.0.0.1", rx.port, ("jawOpen",), 30.0, timecode=c.clock(30)) as udp:
            udp.put(0, np.array([0.5]))
            c.tick(0.1)
            udp.put(1, np.array([0.5]))
    a, b = [decode(p) for _, p in rx.packets]
    assert (a["fps"], a["den"]) == (30, 1)
    # 30.25 s into the minute at 30 fps: frame 907.5 of the minute -> FF 07, sub-frame 0.5
    assert timecode(a["frame"], a["sub"], 30) == "14:45:30:07.500"
    assert timecode(b["frame"], b["sub"], 30) == "14:45:30:10.500"
    assert b["frame"] - a["frame"] == 3
    # UTC (offset 0) is the same instant an hour earlier on the clock face
    u = Clocks(NOON_ISH, offset=0.0).clock(30)()
    assert timecode(*u, 30) == "13:45:30:07.500"


def test_the_sub_frame_stays_below_one_on_the_wire() -> None:
    # 1e-10 s before a frame boundary (two days and 10 s after the epoch: an epoch-sized wall time
    # cannot hold it): float32 would round the fraction, 1 - 6e-9, up to 1.0
    c = Clocks(2 * 86400 + 10 - 1e-10, offset=0.0)
    with PacketReceiver() as rx:
        with LiveLinkUdp("127.0.0.1", rx.port, ("jawOpen",), 60.0, timecode=c.clock(60)) as udp:
            udp.put(0, np.array([0.0]))
    (d,) = [decode(p) for _, p in rx.packets]
    assert 0.99 < d["sub"] < 1.0 and timecode(d["frame"], 0.0, 60) == "00:00:09:59.000"


def test_a_clock_stepped_back_does_not_move_frames_back_and_a_step_forward_is_followed() -> None:
    c = Clocks(NOON_ISH + 0.5 / 60)   # mid-frame: counts of frames, not rounding at a boundary
    tc = c.clock(60)
    frames = [tc()[0]]
    for i in range(20):
        c.tick(1 / 60, wall_step=-30.0 if i == 5 else 0.0)   # NTP steps the wall clock 30 s back
        frames.append(tc()[0])
    assert np.all(np.diff(frames) == 1), "one frame per 1/60 s of monotonic time, through the step"
    # the wall clock set right again and half a second on: 29.5 s of it is the bridged time, the
    # rest is followed
    c.tick(1 / 60, wall_step=30.5)
    f, _ = tc()
    assert f - frames[-1] == 1 + 30
    # then an hour forward (a wrong clock corrected): followed too
    c.tick(1 / 60, wall_step=3600.0)
    g, _ = tc()
    assert g - f == 1 + 3600 * 60
    assert timecode(g, 0.0, 60)[:8] == "15:45:31"


def test_midnight_runs_on_past_24h_instead_of_wrapping() -> None:
    local_midnight = NOON_ISH - (NOON_ISH + 3600) % 86400 + 86400
    c = Clocks(local_midnight - 0.05 + 0.5 / 60)
    tc = c.clock(60)
    got = [tc()]
    for _ in range(6):
        c.tick(1 / 60)
        got.append(tc())
    frames = [f for f, _ in got]
    assert np.all(np.diff(frames) == 1)
    assert frames[0] == 86400 * 60 - 3 and frames[3] == 86400 * 60   # 24:00:00:00
    assert timecode(frames[3], 0.0, 60) == "24:00:00:00.000"
    # an engine reading the timecode modulo 24 h sees the time of day
    assert timecode(frames[4] % (86400 * 60), 0.0, 60) == "00:00:00:01.000"


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 0.2), st.floats(-90000.0, 90000.0)), max_size=40),
       st.sampled_from([24, 25, 30, 50, 60]))
def test_frame_times_never_go_back_whatever_the_wall_clock_does(steps, fps) -> None:
    c = Clocks(NOON_ISH)
    tc = c.clock(fps)
    times = [sum(tc()) / fps]
    for dt, jump in steps:
        c.tick(dt, wall_step=jump)
        f, sub = tc()
        assert 0.0 <= sub < 1.0
        times.append((f + sub) / fps)
        # at least the monotonic time since the last packet; never less than the wall clock's
        # seconds since the session's first midnight
        assert times[-1] >= times[-2] + dt - 1e-6
        assert times[-1] >= c.w - (NOON_ISH - (NOON_ISH + 3600) % 86400) - 1e-6
