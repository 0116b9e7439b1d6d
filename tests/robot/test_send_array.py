"""SafetyGate.send_array: the servo-order form of send. The same bounds as send (limits and
speed caps hold for any input), what was written comes back in servo order, a latched fault
gives NaN, and a vector of the wrong length is refused."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from robot.config import load_rig
from robot.errors import SafetyError
from robot.safety import SafetyGate
from robot.simulated import MockBackend

RIG = load_rig()
LO = np.array([s.min for s in RIG.servos])
HI = np.array([s.max for s in RIG.servos])
VMAX = np.array([s.max_speed for s in RIG.servos])


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@settings(derandomize=True, max_examples=25, deadline=None)
@given(st.lists(st.lists(st.floats(-10, 10), min_size=len(RIG.servos), max_size=len(RIG.servos)),
                min_size=1, max_size=8))
def test_send_array_bounds_like_send_and_returns_servo_order(frames: list[list[float]]) -> None:
    clock = _Clock()
    mock = MockBackend(RIG, clock=clock)
    twin = MockBackend(RIG, clock=clock)
    with SafetyGate(mock, RIG, clock=clock) as gate, SafetyGate(twin, RIG, clock=clock) as ref:
        prev = None
        for q in frames:
            clock.t += 1.0 / RIG.frame_rate
            got = gate.send_array(np.array(q))
            want = ref.send(dict(zip(RIG.servo_names, q)))
            np.testing.assert_array_equal(got, [want[n] for n in RIG.servo_names])
            assert np.all(got >= LO - 1e-12) and np.all(got <= HI + 1e-12)
            if prev is not None:
                assert np.all(np.abs(got - prev) * RIG.frame_rate <= VMAX * (1 + 1e-9))
            prev = got
        # what came back is what the backend was given, in the gate's servo order
        last = mock.writes[-1].targets
        np.testing.assert_array_equal(prev, [last[n] for n in RIG.servo_names])


def test_send_array_after_a_torque_off_fault_is_nan_and_sends_nothing() -> None:
    clock = _Clock()
    mock = MockBackend(RIG, clock=clock)
    with SafetyGate(mock, RIG, clock=clock) as gate:
        neutral = np.array([s.neutral for s in RIG.servos])
        assert np.isfinite(gate.send_array(neutral)).all()
        mock.inject("overload", "jaw")
        clock.t += 1.0 / RIG.frame_rate
        gate.send_array(neutral)
        assert gate.fault is not None and gate.fault.action == "torque_off"
        n_writes = len(mock.writes)
        clock.t += 1.0 / RIG.frame_rate
        assert np.isnan(gate.send_array(neutral)).all()
        assert len(mock.writes) == n_writes


def test_send_array_refuses_the_wrong_length() -> None:
    with SafetyGate(MockBackend(RIG), RIG) as gate:
        with pytest.raises(SafetyError, match=f"expected {len(RIG.servos)} angles"):
            gate.send_array(np.zeros(3))
