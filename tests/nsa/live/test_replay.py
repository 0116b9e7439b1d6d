"""Replay: every real nonverbal clip runs to the end on the mock backend within the limits; the
command writes the servo CSV and marker C3D; and it drives the real Dynamixel SDK against the
simulated Protocol 2.0 chain on a pseudo-terminal."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from nsa.classify import scan_folder
from nsa.io.audio import save_audio
from nsa.io.mocap import read_c3d
from nsa.live.replay import replay

FPS = 60


def nsa(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nsa.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def _limits(rig):
    return (np.array([s.min for s in rig.servos]), np.array([s.max for s in rig.servos]),
            np.array([s.max_speed for s in rig.servos]))


@pytest.mark.slow
def test_every_nonverbal_clip_replays_to_the_end_within_limits(shared_data, small_action_bank, tiny_retarget,
                                                               rig, tmp_path) -> None:
    from nsa.cli import build_gate

    lo, hi, vmax = _limits(rig)
    clips = scan_folder(shared_data / "nonverbal")
    assert len(clips) == 138
    for clip in clips:
        gate, clock = build_gate("mock", rig)
        mock = gate.backend
        s = replay(clip.path, small_action_bank, tiny_retarget, gate, tmp_path / "out", paced=False,
                   frame_clock=clock)
        assert s["stop_reason"] == "end of clip", (clip.path, s["stop_reason"])
        assert s["frames_played"] == s["frames"] and s["limit_violations"] == 0
        q = np.array([[w.targets[n] for n in rig.servo_names] for w in mock.writes])
        assert np.all((q >= lo - 1e-9) & (q <= hi + 1e-9)), clip.path
        assert np.all(np.abs(np.diff(q, axis=0)) * FPS <= vmax * (1 + 1e-6)), clip.path
        assert not any(mock.torque.values())


@pytest.fixture(scope="module")
def short_clip(corpus_clips, tmp_path_factory):
    path = tmp_path_factory.mktemp("clip") / "laugh.wav"
    return save_audio(path, corpus_clips["laugh"][: int(1.5 * 48000)], 48000)


def test_replay_command_writes_servo_csv_and_c3d(tiny_bank_dir, short_clip, rig, tmp_path) -> None:
    r = nsa("replay", str(short_clip), "--backend", "mock", "--fast", "--model", str(tiny_bank_dir),
            "--out", str(tmp_path / "out"), "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["action"] in ("laugh", "cry", "sneeze", "yawn") and s["limit_violations"] == 0
    with open(tmp_path / "out" / "servos.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["time_s", *rig.servo_names] and len(rows) - 1 == s["frames"]
    motion = read_c3d(tmp_path / "out" / "markers.c3d")
    assert motion.points.shape == (s["frames"], 30, 3) and motion.fps == FPS


def test_replay_bad_input_is_one_line(tmp_path, tiny_bank_dir) -> None:
    r = nsa("replay", str(tmp_path / "missing.wav"), "--backend", "mock", "--fast", "--model", str(tiny_bank_dir))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "missing.wav" in r.stderr and len(r.stderr.strip().splitlines()) <= 3
    r = nsa("replay", str(tmp_path / "x.wav"), "--backend", "dynamixel", "--fast")
    assert r.returncode == 2 and "--fast" in r.stderr


def test_replay_on_dynamixel_through_the_real_sdk_on_a_pty(tiny_bank_dir, short_clip, rig, tmp_path) -> None:
    from robot.dynamixel.tables import Reg
    from robot.simulated.chain import SimChain
    from robot.simulated.pty import PtyChain

    chain = SimChain.from_rig(rig)
    jaw = rig.servo("jaw").id
    with PtyChain(chain) as pty:
        r = nsa("replay", str(short_clip), "--backend", "dynamixel", "--port", pty.path,
                "--model", str(tiny_bank_dir), "--out", str(tmp_path / "out"), "--json")
        assert pty.error is None
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(r.stdout)
    assert s["stop_reason"] == "end of clip" and s["frames_played"] == s["frames"] == 90
    assert s["limit_violations"] == 0 and s["gate"]["faults"] == []
    # the servos were driven (goal registers written) and left in the safe state (torque off)
    assert chain.servo(jaw).get(Reg.GOAL_POSITION) != 0
    assert all(not chain.servo(sv.id).torque for sv in rig.servos)


@pytest.mark.slow
@pytest.mark.parametrize("signame", ["SIGTERM", "SIGHUP"])
def test_a_killed_replay_leaves_the_servos_torque_off(signame, tiny_bank_dir, short_clip, rig, tmp_path) -> None:
    """`kill` (or a closed terminal) mid-playback on the real SDK: torque off on every servo,
    wherever the signal lands (between frames, or inside an SDK transfer, which leaves the port
    "in use" unless the safe stop frees it)."""
    import signal
    import time

    import soundfile as sf

    from robot.simulated.chain import SimChain
    from robot.simulated.pty import PtyChain

    x, sr = sf.read(short_clip, dtype="float32")
    long_clip = save_audio(tmp_path / "long.wav", np.tile(x, 6), sr)
    jaw = rig.servo("jaw").id
    for delay in (0.1, 0.23, 0.37, 0.5):
        chain = SimChain.from_rig(rig)
        with PtyChain(chain) as pty:
            proc = subprocess.Popen([sys.executable, "-m", "nsa.cli", "replay", str(long_clip), "--backend",
                                     "dynamixel", "--port", pty.path, "--model", str(tiny_bank_dir),
                                     "--out", str(tmp_path / "out")],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            deadline = time.monotonic() + 120
            while not chain.servo(jaw).torque and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.01)
            assert chain.servo(jaw).torque, "playback never started"
            time.sleep(delay)
            proc.send_signal(getattr(signal, signame))
            _, err = proc.communicate(timeout=30)
        assert proc.returncode != 0, err[-2000:]
        assert "Traceback" not in err
        left_on = [sv.name for sv in rig.servos if chain.servo(sv.id).torque]
        assert not left_on, f"torque left on after {signame} at +{delay} s: {left_on}\n{err[-1500:]}"
