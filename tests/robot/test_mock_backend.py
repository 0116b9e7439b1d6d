"""The device-level fake itself: it records, tracks torque, and injects the faults it promises."""

from __future__ import annotations

import pytest

from robot.backend import Backend, HARDWARE_ERROR_FLAGS
from robot.errors import CommError, UnknownServoError
from robot.simulated import MockBackend


def test_mock_is_a_backend_and_records_every_write(rig, clock) -> None:
    mock = MockBackend(rig, clock=clock)
    assert isinstance(mock, Backend)
    with pytest.raises(CommError, match="not connected"):
        mock.write_targets({"jaw": 0.1})
    with mock:
        mock.enable_torque(["jaw"])
        clock.advance(0.5)
        mock.write_targets({"jaw": 0.2, "lid_l": 0.5})
        assert mock.writes[-1].time == 0.5 and mock.writes[-1].targets == {"jaw": 0.2, "lid_l": 0.5}
        state = mock.read_state()
        assert state["jaw"].position == 0.2              # torqued: follows
        assert state["lid_l"].position == rig.servo("lid_l").neutral  # limp: does not
        assert mock.torque_log == [(0.0, "jaw", True)]
        with pytest.raises(UnknownServoError, match="no servo named 'nose'"):
            mock.write_targets({"nose": 0.0})
    assert mock.closed and not any(mock.torque.values())
    assert mock.torque_log[-1] == (0.5, "jaw", False)


def test_mock_fault_injection(rig) -> None:
    mock = MockBackend(rig)
    mock.connect()
    mock.inject("comm", "jaw", count=2)
    for _ in range(2):
        with pytest.raises(CommError, match=r"servo jaw \(id 4\)") as e:
            mock.write_targets({"jaw": 0.1})
        assert e.value.servo == "jaw" and e.value.servo_id == 4 and e.value.kind == "comm"
    mock.write_targets({"jaw": 0.1})  # the count ran out
    mock.inject("overheating", "lid_r")
    st = mock.read_state()["lid_r"]
    assert st.hardware_error == HARDWARE_ERROR_FLAGS["overheating"]
    assert st.temperature > rig.safety.max_temperature_c
    assert mock.read_state()["jaw"].hardware_error == 0
    mock.clear_faults()
    assert mock.read_state()["lid_r"].hardware_error == 0
    mock.inject("crash", on="read")
    with pytest.raises(RuntimeError, match="injected crash"):
        mock.read_state()
    with pytest.raises(ValueError, match="unknown fault kind"):
        mock.inject("gremlins")
