"""The live path plans its frames within the servo caps (issue 10 item 7): the follower never
exceeds its caps, is causal, reaches a target it can reach, and through the real safety gate on
the rig's caps leaves nothing for the gate to clip."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nsa.live.motion import CapFollower
from nsa.motion.plan import Caps

DT = 1 / 60
CAPS = Caps.of([2.0, 4.0, 6.0], [20.0, 150.0, 300.0], [-0.35, 0.0, -0.2], [0.35, 0.45, 0.5])


def _run(q: np.ndarray, caps: Caps = CAPS, start: np.ndarray | None = None, margin: float = 0.5) -> np.ndarray:
    f = CapFollower(caps, DT, margin=margin)
    f.reset(start)
    return np.array([f.step(r) for r in q])


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, (80, 3), elements=st.floats(-1.0, 1.0)), st.sampled_from([0.5, 1.0]))
def test_follower_never_exceeds_its_caps(q, margin) -> None:
    start = np.array([0.0, 0.2, 0.1])
    x = np.vstack([start, start, _run(q, start=start, margin=margin)])  # from rest at start
    c = CAPS.scaled(margin)
    v = np.abs(np.diff(x, axis=0)) / DT
    a = np.abs(np.diff(x, n=2, axis=0)) / DT ** 2
    assert (v <= c.max_speed * (1 + 1e-9)).all(), (v.max(0), c.max_speed)
    assert (a <= c.max_accel * (1 + 1e-9)).all(), (a.max(0), c.max_accel)
    assert ((x >= CAPS.lo - 1e-12) & (x <= CAPS.hi + 1e-12)).all()


def test_follower_is_causal_and_settles_on_a_reachable_target(rng) -> None:
    q = rng.uniform(-0.3, 0.3, (60, 3)) + [0.0, 0.2, 0.1]
    q = np.clip(q, CAPS.lo, CAPS.hi)
    base = _run(q, start=q[0])
    changed = q.copy()
    changed[30:] = rng.uniform(-0.3, 0.3, (30, 3))
    assert np.array_equal(_run(changed, start=q[0])[:30], base[:30])  # frame t sees targets <= t only
    hold = np.vstack([q, np.repeat(q[-1:], 120, 0)])
    x = _run(hold, start=q[0])
    assert np.abs(x[-1] - q[-1]).max() < 1e-9  # held, the target is reached and kept


def test_live_frames_through_the_real_gate_are_not_clipped(rig, rng) -> None:
    """A sneeze-like jerk, a 5 Hz laugh pulse and noise on every servo, at the rig's own caps:
    sent through the follower, the safety gate clips no velocity and no acceleration; sent raw,
    it clips both (the test can fail)."""
    from robot.safety import SafetyGate
    from robot.simulated import MockBackend

    from nsa.live.timing import FrameClock

    caps = Caps.from_servos(rig.servos)
    n, T = len(rig.servos), 360
    t = np.arange(T)
    lo, hi = caps.lo, caps.hi
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    shape = (np.exp(-0.5 * ((t - 120) / 2.0) ** 2)[:, None] * np.ones(n)
             + 0.5 * (np.sin(2 * np.pi * 5 * t / 60) > 0)[:, None] * (t > 200)[:, None])
    q = np.clip(mid + half * (0.8 * shape - 0.4) + rng.normal(0, 0.02, (T, n)) * half, lo, hi)
    neutral = np.array([s.neutral for s in rig.servos])

    def gate_clips(traj: np.ndarray) -> dict[str, int]:
        clock = FrameClock(rig.frame_rate)
        gate = SafetyGate(MockBackend(rig, clock=clock), rig, clock=clock)
        with gate:
            for row in traj:
                gate.send(dict(zip(rig.servo_names, row)))
                clock.advance()
        return gate.stats.by_kind()

    raw = gate_clips(q)
    f = CapFollower(caps, 1.0 / rig.frame_rate)
    f.reset(neutral)
    planned = gate_clips(np.array([f.step(r) for r in q]))
    assert raw.get("velocity", 0) + raw.get("acceleration", 0) > 0, raw
    assert planned.get("velocity", 0) == 0 and planned.get("acceleration", 0) == 0, planned


def test_a_live_session_with_the_caps_leaves_the_gate_nothing_to_clip(tiny_bank, tiny_retarget, rig,
                                                                      corpus_clips, rng) -> None:
    """The live pipeline on the mock (as `nsa live --backend mock` builds it) over a laugh and a
    sneeze: without planning the gate clips velocity or acceleration; planned on the frame side
    (``caps``), it clips neither, and the face still moves in the events."""
    from nsa.cli import build_gate
    from nsa.live.config import LiveConfig
    from nsa.live.pipeline import LivePipeline
    from nsa.live.sources import ArraySource
    from nsa.live.streams import mixed_stream

    sig, _ = mixed_stream([("laugh", corpus_clips["laugh"]), ("sneeze", corpus_clips["sneeze"])], 48000,
                          rng, total_s=9.0, speech_fraction=0.0, gap_s=(1.0, 1.5))
    runs = {}
    for planned in (False, True):
        gate, clock = build_gate("mock", rig)
        pipe = LivePipeline(tiny_bank, tiny_retarget, gate, config=LiveConfig.load(), frame_clock=clock,
                            caps=Caps.from_servos(rig.servos) if planned else None)
        res = pipe.run(ArraySource(sig, 48000))
        q = np.array([[w.targets[n] for n in rig.servo_names] for w in gate.backend.writes])
        runs[planned] = (res.stats["gate"]["clips_by_kind"], q)
    raw, (planned, q) = runs[False][0], runs[True]
    assert raw["velocity"] + raw["acceleration"] > 0, raw
    assert planned["velocity"] == 0 and planned["acceleration"] == 0, planned
    neutral = np.array([s.neutral for s in rig.servos])
    assert np.abs(q - neutral).max() > 0.05  # it still animates
