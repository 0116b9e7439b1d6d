"""SimBackend: a robot.backend.Backend whose servos respect their speed caps and limits, go limp
with torque off, reject bad targets clearly and leave the safe state on any exit."""

from __future__ import annotations

import numpy as np
import pytest

from robot.backend import Backend
from robot.errors import UnknownServoError
from sim.backend import SimBackend
from sim.errors import DivergenceError, RigModelError, TargetError


def test_is_a_backend() -> None:
    assert isinstance(SimBackend(), Backend)


def test_step_goal_moves_no_faster_than_the_servo_profile() -> None:
    with SimBackend() as b:
        b.enable_torque()
        jaw = b.servo_names.index("jaw")
        vmax = b.config.servo("jaw").max_speed
        b.goal[jaw] = 0.45  # a full-range step in one command
        speeds = []
        for _ in range(30):
            b.advance(1 / 60)
            speeds.append(abs(b.read_state(["jaw"])["jaw"].velocity))
        assert max(speeds) <= vmax * 1.05, f"jaw reached {max(speeds):.2f} rad/s, cap {vmax}"
        assert max(speeds) > 0.5 * vmax  # it does move at speed, not crawl
        b.advance(1.0)
        assert abs(b.positions()[jaw] - 0.45) < 1e-3


def test_targets_outside_limits_are_clamped_and_counted() -> None:
    with SimBackend() as b:
        b.enable_torque()
        for _ in range(90):
            b.write_targets({"lid_l": 5.0, "cheek_r": -1.0})
        st = b.read_state(["lid_l", "cheek_r"])
        assert abs(st["lid_l"].position - 1.20) < 0.01 and abs(st["cheek_r"].position - 0.0) < 0.01
        assert b.clamped == 180


def test_torque_off_goes_limp_and_torque_on_holds_where_it_is() -> None:
    with SimBackend() as b:
        b.enable_torque()
        for _ in range(60):
            b.write_targets({"jaw": 0.3})
        b.disable_torque()
        before = b.positions()
        b.write_targets({"jaw": 0.0})
        b.advance(0.5)
        assert abs(b.positions()[b.servo_names.index("jaw")] - before[b.servo_names.index("jaw")]) < 0.01
        b.enable_torque(["jaw"])  # resumes from where it is, no jump to the old goal
        b.advance(0.2)
        assert abs(b.read_state(["jaw"])["jaw"].velocity) < 0.05


def test_bad_targets_are_clear_errors() -> None:
    with SimBackend() as b:
        with pytest.raises(UnknownServoError, match="no servo named 'jaw_l'"):
            b.write_targets({"jaw_l": 0.1})
        with pytest.raises(TargetError, match="servo 'jaw'"):
            b.write_targets({"jaw": float("nan")})
    with pytest.raises(RigModelError, match="not connected"):
        SimBackend().read_state()


def test_context_manager_leaves_torque_off_on_exception() -> None:
    b = SimBackend()
    with pytest.raises(RuntimeError, match="boom"):
        with b:
            b.enable_torque()
            raise RuntimeError("boom")
    assert not b._torque.any()
    assert np.all(b.model.actuator_gainprm[b.rig.actuator_ids, 0] == 0)


def test_divergence_is_detected(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # MuJoCo logs the instability to ./MUJOCO_LOG.TXT
    with SimBackend() as b:
        b.data.qvel[0] = np.inf
        with pytest.raises(DivergenceError):
            b.advance(0.01)


def test_realtime_mode_follows_the_wall_clock() -> None:
    now = [0.0]
    with SimBackend(realtime=True, clock=lambda: now[0]) as b:
        b.enable_torque()
        for k in range(10):
            now[0] += 0.05
            b.write_targets({"jaw": 0.2})
        assert abs(b.time - 0.5) < 0.01
        now[0] += 10.0  # a stalled caller: the simulation catches up at most MAX_CATCHUP_S
        b.write_targets({"jaw": 0.2})
        assert b.time < 0.8
