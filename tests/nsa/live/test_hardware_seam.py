"""The live -> hardware seam: the real classes meet the protocols of nsa.live.ports, and a run on
the physical head never loads the simulator. `nsa replay` / `nsa live` on the Dynamixel backend
with `--retarget FILE` (the real SDK against the simulated Protocol 2.0 chain on a pty), `nsa
--help` and `nsa servo scan` run in a fresh interpreter that records every import of `mujoco`
or `sim` (an import hook on sys.meta_path sees attempts, failed or silenced ones too)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nsa.io.audio import save_audio

# Runs `nsa ARGS...` in-process in a fresh interpreter; at exit prints which simulator modules
# anything tried to import, and whether mujoco is loaded.
_WATCHED = (
    "import atexit, json, sys\n"
    "seen = []\n"
    "class Watch:\n"
    "    def find_spec(self, name, path=None, target=None):\n"
    "        if name.split('.')[0] in ('mujoco', 'sim'):\n"
    "            seen.append(name)\n"
    "        return None\n"
    "sys.meta_path.insert(0, Watch())\n"
    "atexit.register(lambda: print('IMPORTS ' + json.dumps({'attempted': sorted(set(seen)),"
    " 'mujoco_loaded': 'mujoco' in sys.modules}), file=sys.stderr))\n"
    "from nsa.cli import main\n"
    "sys.exit(main(sys.argv[1:]))\n")


def nsa_watched(*args: str, timeout: float = 180) -> tuple[subprocess.CompletedProcess, dict]:
    r = subprocess.run([sys.executable, "-c", _WATCHED, *args], capture_output=True, text=True,
                       timeout=timeout)
    line = next(ln for ln in reversed(r.stderr.splitlines()) if ln.startswith("IMPORTS "))
    return r, json.loads(line[len("IMPORTS "):])


def test_the_watch_sees_a_simulator_run() -> None:
    """The check can fail: a command that does use the simulator is seen importing it."""
    r, imports = nsa_watched("sim", "play", "no-such-motion.csv")
    assert r.returncode == 1
    assert "sim.playback" in imports["attempted"] and imports["mujoco_loaded"]


@pytest.mark.parametrize("args", [["--help"], ["servo", "scan", "--help"], ["replay", "--help"]])
def test_help_never_loads_the_simulator(args: list[str]) -> None:
    r, imports = nsa_watched(*args)
    assert r.returncode == 0 and "usage: nsa" in r.stdout
    assert imports == {"attempted": [], "mujoco_loaded": False}


@pytest.fixture(scope="module")
def retarget_file(tiny_retarget, tmp_path_factory) -> Path:
    return tiny_retarget.save(tmp_path_factory.mktemp("retarget") / "retarget.npz")


@pytest.fixture(scope="module")
def clip(corpus_clips, tmp_path_factory) -> Path:
    return save_audio(tmp_path_factory.mktemp("clip") / "laugh.wav", corpus_clips["laugh"][: int(1.5 * 48000)],
                      48000)


def test_servo_scan_never_loads_the_simulator(rig) -> None:
    from robot.simulated.chain import SimChain
    from robot.simulated.pty import PtyChain

    with PtyChain(SimChain.from_rig(rig)) as pty:
        r, imports = nsa_watched("servo", "scan", "--port", pty.path, "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    assert len(json.loads(r.stdout)["found"]) == len(rig.servos)
    assert imports == {"attempted": [], "mujoco_loaded": False}


@pytest.mark.parametrize("command", ["replay", "live"])
def test_dynamixel_with_a_retarget_file_never_loads_the_simulator(command, tiny_bank_dir, retarget_file, clip,
                                                                 rig, tmp_path) -> None:
    from robot.dynamixel.tables import Reg
    from robot.simulated.chain import SimChain
    from robot.simulated.pty import PtyChain

    chain = SimChain.from_rig(rig)
    jaw = rig.servo("jaw").id
    source = [str(clip)] if command == "replay" else ["--input-file", str(clip), "--realtime"]
    out = ["--out", str(tmp_path / "out")] if command == "replay" else ["--record", str(tmp_path / "out")]
    # the servos' stand-in at real-time priority: on a loaded machine a normal-priority server
    # misses the host's read timeouts, which is a fault of the test rig, not of nsa
    with PtyChain(chain, realtime=True) as pty:
        r, imports = nsa_watched(command, *source, "--backend", "dynamixel", "--port", pty.path,
                                 "--retarget", str(retarget_file), "--model", str(tiny_bank_dir), *out, "--json")
        assert pty.error is None
    assert r.returncode == 0, r.stderr[-2000:]
    assert imports == {"attempted": [], "mujoco_loaded": False}, imports
    s = json.loads(r.stdout)
    assert s["stop_reason"] in ("end of clip", "end of input")
    # the head moved and was left safe (torque off on every servo)
    assert chain.servo(jaw).get(Reg.GOAL_POSITION) != 0
    assert all(not chain.servo(sv.id).torque for sv in rig.servos)
    sent = np.loadtxt(tmp_path / "out" / ("servos_sent.csv" if command == "replay" else "servos.csv"),
                      delimiter=",", skiprows=1)
    assert len(sent) == 90 and np.isfinite(sent).all()


def test_the_real_classes_meet_the_live_protocols(tmp_path) -> None:
    """mypy holds SafetyGate, Retarget and Bank to nsa.live.ports (a missing or retyped member
    fails here, not on the head)."""
    pytest.importorskip("mypy")
    probe = tmp_path / "probe.py"
    probe.write_text("from nsa.hmm.bank import Bank\nfrom nsa.live.ports import Gate, ModelBank, Retargeter\n"
                     "from nsa.retarget import Retarget\nfrom robot.safety import SafetyGate\n\n\n"
                     "def gate(g: SafetyGate) -> Gate:\n    return g\n\n\n"
                     "def retarget(r: Retarget) -> Retargeter:\n    return r\n\n\n"
                     "def bank(b: Bank) -> ModelBank:\n    return b\n")
    r = subprocess.run([sys.executable, "-m", "mypy", "--ignore-missing-imports", "--follow-imports=silent",
                        "--no-error-summary", "--cache-dir", str(tmp_path / "mypy_cache"), str(probe)],
                       capture_output=True, text=True, timeout=300, cwd=Path(__file__).resolve().parents[3])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
