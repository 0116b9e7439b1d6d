"""The commands end to end: ``nsa servo scan|ping|calibrate --port /dev/pts/N`` run as real
processes against the simulated chain served on a pseudo-terminal, and ``nsa devices``."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from nsa.paths import DEFAULT_RIG
from robot.config import load_rig
from robot.dynamixel.calibration import load_calibration
from robot.dynamixel.tables import Reg
from robot.simulated.chain import SimChain
from robot.simulated.pty import PtyChain


def nsa(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nsa.cli", *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def pty_chain(rig):
    chain = SimChain.from_rig(rig)
    with PtyChain(chain) as pty:
        yield chain, pty
    assert pty.error is None


@pytest.fixture
def chain_process():
    """The chain of ``pty_chain`` served from its own process (tests/robot/chain_process.py: in
    the test process, its replies came late during a replay beside CPU hogs)."""
    from tests.robot.chain_process import ChainProcess

    with ChainProcess() as (chain, pty):
        yield chain, pty
    assert pty.error is None


def test_servo_scan_end_to_end_on_a_pty(pty_chain) -> None:
    chain, pty = pty_chain
    chain.vanish(12)
    chain.servo(4).set(Reg.MODEL_NUMBER, 1200)
    r = nsa("servo", "scan", "--port", pty.path, "--json")
    assert r.returncode == 1, r.stderr  # not ok: one missing, one wrong model
    res = json.loads(r.stdout)
    assert res["baudrate"] == 1_000_000 and len(res["found"]) == 17
    assert res["missing"] == [{"id": 12, "servo": "cheek_r", "model": "XL330-M288"}]
    bad = [x for x in res["found"] if not x["ok"]]
    assert bad == [{"id": 4, "model_number": 1200, "model": "XL330-M288", "firmware": 52, "servo": "jaw",
                    "expected_model": "XM430-W350", "ok": False}]
    text = nsa("servo", "scan", "--port", pty.path)
    assert "MISSING cheek_r" in text.stdout and "rig expects XM430-W350" in text.stdout


def test_servo_scan_finds_servos_at_another_baud(rig) -> None:
    with PtyChain(SimChain.from_rig(rig, baudrate=57_600)) as pty:
        r = nsa("servo", "scan", "--port", pty.path, "--json", timeout=120)
    res = json.loads(r.stdout)
    assert res["found"] == [] and res["found_at_other_baud"] == 57_600


def test_servo_ping_names_what_does_not_answer(pty_chain) -> None:
    chain, pty = pty_chain
    chain.hardware_error(17, "overheating")
    r = nsa("servo", "ping", "--port", pty.path, "--id", "17", "--id", "99", "--json")
    assert r.returncode == 1
    rows = {x["id"]: x for x in json.loads(r.stdout)["servos"]}
    assert rows[17]["ok"] and rows[17]["hardware_error"] == 0x04 and rows[17]["servo"] == "lid_l"
    assert not rows[99]["ok"] and "PING failed" in rows[99]["error"]
    r = nsa("servo", "ping", "--port", pty.path, "--id", "17", "--reboot", "--json")
    assert r.returncode == 0 and chain.servo(17).hardware_error == 0


def test_servo_calibrate_non_interactive_writes_the_file_atomically(chain_process, tmp_path) -> None:
    # the chain in its own process: served from a thread of this one, `nsa servo calibrate` missed its
    # replies beside two CPU hogs (1 of 30); the backend below, at normal priority, missed a PING reply
    # (1 of 22), as a host descheduled between its last look and the deadline check can (now fixed:
    # robot.dynamixel.port, tests/robot/test_port_deadline.py)
    chain, pty = chain_process
    rig_file = tmp_path / "rig.toml"
    shutil.copy(DEFAULT_RIG, rig_file)
    rig = load_rig(rig_file)
    chain.servo(4).pos = 2101.0  # the builder left the (limp) jaw a little open
    chain.servo(1).write(64, b"\x01")  # and the neck with torque on
    r = nsa("servo", "calibrate", "--port", pty.path, "--rig", str(rig_file), "--non-interactive",
            "--write-eeprom", "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    path = tmp_path / "rig.calibration.json"
    assert res["calibration_file"] == str(path) and res["eeprom_written"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.calibration.json", "rig.toml"]  # no temp left
    cal = load_calibration(path, rig)
    assert cal.servos["jaw"].neutral_tick == 2101 and cal.baudrate == 1_000_000
    assert not any(s.torque for s in chain.servos.values())  # calibrated with torque off
    # EEPROM limits now bracket the rig's range as seen through the calibration
    from robot.dynamixel.backend import DynamixelBackend

    be = DynamixelBackend(rig, port=pty.path, calibration=path)
    lo, hi = be.tick_limits["jaw"]
    jaw = chain.servo(4)
    assert jaw.get(Reg.MIN_POSITION_LIMIT) <= lo < hi <= jaw.get(Reg.MAX_POSITION_LIMIT)
    with be:
        assert be.read_state()["jaw"].position == pytest.approx(rig.servo("jaw").neutral, abs=1e-3)


def test_non_interactive_calibration_keeps_the_limits_measured_by_hand(pty_chain, tmp_path) -> None:
    # the builder measured MIN/MAX interactively, then re-recorded neutral with --non-interactive:
    # the hand-measured ticks were silently replaced by "not measured"
    from robot.dynamixel.calibration import Calibration, ServoCalibration, save_calibration

    chain, pty = pty_chain
    rig_file = tmp_path / "rig.toml"
    shutil.copy(DEFAULT_RIG, rig_file)
    rig = load_rig(rig_file)
    earlier = {"jaw": ServoCalibration(4, 2048, 1900, 2400),
               "neck_yaw": ServoCalibration(rig.servo("neck_yaw").id, 2048)}
    path = save_calibration(Calibration(earlier), tmp_path / "rig.calibration.json")
    chain.servo(4).pos = 2101.0
    r = nsa("servo", "calibrate", "--port", pty.path, "--rig", str(rig_file), "--non-interactive")
    assert r.returncode == 0, r.stderr
    cal = load_calibration(path, rig)
    jaw = cal.servos["jaw"]
    assert (jaw.neutral_tick, jaw.min_tick, jaw.max_tick) == (2101, 1900, 2400)
    assert cal.servos["neck_yaw"].min_tick is None  # never measured: still not measured
    said = [line for line in r.stdout.splitlines() if "kept" in line]
    assert said == ["  MIN/MAX ticks kept from the earlier calibration for 1 servo(s); neutral re-recorded "
                    "(run without --non-interactive to measure them again)"], r.stdout
    # an unreadable earlier file is not replaced blindly: one line, nothing written, before the bus
    path.write_text('{"format": 1, "servos": {"jaw": {"id": 4, "neutral_tick": "x"}}}')
    r = nsa("servo", "calibrate", "--port", pty.path, "--rig", str(rig_file), "--non-interactive")
    assert r.returncode == 1 and r.stderr.strip().count("\n") == 0, r.stderr
    assert "neutral_tick: expected an integer" in r.stderr and "fix or remove the file first" in r.stderr
    assert "x" in path.read_text()


def test_bad_calibration_file_is_one_clear_line(pty_chain, tmp_path) -> None:
    chain, pty = pty_chain
    rig_file = tmp_path / "rig.toml"
    shutil.copy(DEFAULT_RIG, rig_file)
    (tmp_path / "rig.calibration.json").write_text('{"format": 1, "servos": {"jaw": {"id": 4, "neutral_tick": "x"}}}')
    code = "from robot.config import load_rig; from robot.dynamixel.backend import DynamixelBackend; " \
           f"DynamixelBackend(load_rig({str(rig_file)!r}))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert "servos.jaw.neutral_tick: expected an integer, got 'x'" in r.stderr
    r = nsa("servo", "scan", "--rig", str(tmp_path / "nope.toml"))
    assert r.returncode == 1 and r.stderr.strip().count("\n") == 0 and "rig file not found" in r.stderr


def test_devices_lists_ports_and_explains_missing_audio() -> None:
    r = nsa("devices", "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert isinstance(info["serial_ports"], list)
    if not info["audio_inputs"]:
        assert info["audio_note"] and "PortAudio" in info["audio_note"]
    text = nsa("devices")
    assert text.returncode == 0 and "serial ports:" in text.stdout


def test_interactive_calibration_records_neutral_and_limits(pty_chain, tmp_path, rig) -> None:
    from robot.dynamixel import tools as servo_tools
    from robot.dynamixel.tables import MODELS
    from robot.dynamixel.units import ServoUnits

    chain, pty = pty_chain
    rig_file = tmp_path / "rig.toml"
    shutil.copy(DEFAULT_RIG, rig_file)
    rig = load_rig(rig_file)
    jaw = rig.servo("jaw")
    units = ServoUnits.for_servo(jaw, MODELS[jaw.model])
    # what the builder's hands do at each prompt: the jaw only opens to 0.30 rad, not the rig's 0.45
    poses = {"NEUTRAL": jaw.neutral, "MIN": jaw.min, "MAX": 0.30}
    asked = []

    def hands(question: str) -> str:
        asked.append(question)
        if question.startswith("move jaw "):
            which = next(k for k in poses if k in question)
            chain.servo(jaw.id).pos = float(units.to_ticks(poses[which]))
        return ""

    res = servo_tools.calibrate(rig, pty.path, prompt=hands)
    assert len(asked) == 3 * len(rig.servos)
    cal = load_calibration(res["calibration_file"], rig)
    c = cal.servos["jaw"]
    assert (c.neutral_tick, c.min_tick, c.max_tick) == tuple(units.to_ticks(poses[k]) for k in ("NEUTRAL", "MIN", "MAX"))
    assert any(a.startswith("jaw: the rig allows +0.00..+0.45 rad but the part only reaches") for a in res["advice"])
    # the parts the hands did not move: not "narrow min/max to +0.00..+0.00" (a frozen part), but redo
    others = [a for a in res["advice"] if not a.startswith("jaw:")]
    assert len(others) == len(rig.servos) - 1 and all("did not move between the prompts" in a for a in others), others
    assert res["kept_limit_ticks"] == []  # measured, not kept


def test_calibrate_prints_each_advice_once(pty_chain, tmp_path) -> None:
    # each advice came twice: a WARNING on stderr and an "advice:" line on stdout
    chain, pty = pty_chain
    rig_file = tmp_path / "rig.toml"
    shutil.copy(DEFAULT_RIG, rig_file)
    proc = subprocess.run([sys.executable, "-m", "nsa.cli", "servo", "calibrate", "--port", pty.path, "--rig",
                           str(rig_file)], input="\n" * 54, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout + proc.stderr
    assert out.count("did not move between the prompts") == 18, out  # the hands moved nothing: 18 advices
    assert out.count("jaw: MIN and MAX read the same position") == 1, out


def test_servo_simulate_serves_a_chain_for_other_commands() -> None:
    proc = subprocess.Popen([sys.executable, "-m", "nsa.cli", "servo", "simulate", "--duration", "20", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()  # with --json the announcement goes to stderr
        path = line.split(" at ")[1].split(" ")[0]
        r = nsa("servo", "ping", "--port", path, "--id", "4", "--json")
        assert r.returncode == 0 and json.loads(r.stdout)["servos"][0]["model"] == "XM430-W350"
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert json.loads(proc.stdout.read())["packets"]["PING"] == 1
    from robot.dynamixel.tools import format_result

    # the text summary reads as counts, not a Python dict
    assert format_result("simulate", {"port": "/dev/pts/9", "packets": {"READ": 3, "PING": 18}}) == \
        "served /dev/pts/9: 18 PING, 3 READ"


def _may_use_sched_fifo() -> bool:
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0


def test_servo_simulate_serves_at_real_time_priority_where_granted() -> None:
    # at normal priority a loaded host starved the simulated servos: nsa live stopped on a
    # "bus-wide failure: no servo answers" that no real servo would have caused (load ~11)
    import os

    granted = _may_use_sched_fifo()
    proc = subprocess.Popen([sys.executable, "-m", "nsa.cli", "servo", "simulate", "--duration", "20"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        fifo = [int(t) for t in os.listdir(f"/proc/{proc.pid}/task")
                if os.sched_getscheduler(int(t)) == os.SCHED_FIFO]
        if granted:
            assert "(1000000 baud, real-time priority)" in line, line
            assert len(fifo) == 1, fifo  # the thread that answers the packets, and only it
        else:  # refused: it says so and serves at normal priority
            assert "normal priority" in line and "CAP_SYS_NICE" in line, line
            assert fifo == [], fifo
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_a_refused_real_time_priority_still_serves(rig, monkeypatch) -> None:
    """Where the OS refuses SCHED_FIFO (no root, no CAP_SYS_NICE) the chain serves anyway, and
    says it was not granted: the branch a root CI machine never takes by itself."""
    import os

    from robot.dynamixel.tables import Reg

    def refuse(*_: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    from dynamixel_sdk import COMM_SUCCESS, PacketHandler

    from robot.dynamixel.port import NsaPortHandler

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    chain = SimChain.from_rig(rig)
    with PtyChain(chain, realtime=True) as pty:
        assert not pty.realtime_granted
        # What is tested is that it answers, so the client waits as long as a normal-priority
        # server may take on a loaded host (robot.md says its replies come late; beside two CPU
        # hogs, load 9-15, `nsa servo ping` with its 34 ms per try saw none in 3 tries, 1 of 7
        # runs): 0.5 s latency timer -> ~1 s per try.
        port = NsaPortHandler(pty.path, latency_ms=500.0)
        assert port.openPort() and port.setBaudRate(rig.bus.baudrate)
        try:
            model, result, error = PacketHandler(2.0).ping(port, 4)
        finally:
            port.closePort()
    assert pty.error is None and result == COMM_SUCCESS and error == 0, (result, error)
    assert model == 1020 == chain.servo(4).get(Reg.MODEL_NUMBER)   # the jaw's XM430-W350


def test_ping_finds_a_servo_whose_first_reply_is_lost(rig) -> None:
    # one try only: a lost or late reply said "no status packet ... check the cable and the baud
    # rate" for a servo that answers; beside two CPU hogs a normal-priority chain (the refused-
    # priority test above, the README's `nsa servo simulate` for a user without root) lost 2 of 25
    chain = SimChain.from_rig(rig)
    with PtyChain(chain, realtime=True) as pty:
        chain.drop_replies(4, 1)
        r = nsa("servo", "ping", "--port", pty.path, "--id", "4", "--id", "5", "--json")
        chain.drop_replies(4, 1)
        text = nsa("servo", "ping", "--port", pty.path, "--id", "4", "--id", "5")
    assert r.returncode == 0, r.stdout + r.stderr
    four, five = json.loads(r.stdout)["servos"]
    assert four["ok"] and chain.stats.packets["PING"] >= 2
    # ... and the retries do not hide it (a flaky cable): the tries per servo, a note in the text
    assert (four["tries"], five["tries"]) == (2, 1), (four, five)
    assert text.returncode == 0, text.stdout + text.stderr
    lines = [ln for ln in text.stdout.splitlines() if ln.strip().startswith("id")]
    assert "answered on try 2" in lines[0] and "cable" in lines[0] and "answered on try" not in lines[1], lines


def test_calibrate_at_end_of_input_is_one_line_with_the_servos_safe(pty_chain, tmp_path) -> None:
    chain, pty = pty_chain
    rig_file = tmp_path / "rig.toml"
    shutil.copy(DEFAULT_RIG, rig_file)
    chain.servo(1).write(64, b"\x01")  # one servo with torque on: calibrate turns it off
    r = subprocess.run([sys.executable, "-m", "nsa.cli", "servo", "calibrate", "--port", pty.path, "--rig",
                        str(rig_file)], stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0, r.stderr
    assert "end of input" in r.stderr and "torque off: 18/18 servos confirmed" in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.toml"]  # nothing written
    assert not any(s.torque for s in chain.servos.values())


def test_calibration_of_the_shipped_rig_goes_to_the_user_config_folder(pty_chain, tmp_path) -> None:
    import os

    chain, pty = pty_chain
    env = {**os.environ, "NSA_CONFIG": str(tmp_path / "conf")}
    r = subprocess.run([sys.executable, "-m", "nsa.cli", "servo", "calibrate", "--port", pty.path,
                        "--non-interactive", "--json"], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["calibration_file"] == str(tmp_path / "conf" / "rig.calibration.json")
    assert res["torque_off"] == "torque off: 18/18 servos confirmed"
    assert not (DEFAULT_RIG.parent / "rig.calibration.json").exists()  # never into the source tree


def test_servo_subcommands_have_their_own_flags_and_exit_codes(pty_chain) -> None:
    chain, pty = pty_chain
    r = nsa("servo", "scan", "--port", pty.path, "--non-interactive")
    assert r.returncode == 2 and "--non-interactive" in r.stderr  # a calibrate-only flag
    r = nsa("servo", "reboot", "--port", pty.path)
    assert r.returncode == 2 and "--id" in r.stderr
    help_text = nsa("servo", "calibrate", "--help").stdout
    assert "--write-eeprom" in help_text and "--reboot" not in help_text
    r = nsa("servo", "ping", "--port", "/dev/nonexistent-nsa-port")
    assert r.returncode == 1 and "cannot open serial port" in r.stderr and "Traceback" not in r.stderr


def test_a_baud_rate_no_servo_has_is_a_usage_error(pty_chain) -> None:
    # --baud 12345 ended in a traceback from the SDK's closePort (its openPort had returned False)
    chain, pty = pty_chain
    for action in (["scan"], ["ping"], ["reboot", "--id", "4"], ["calibrate", "--non-interactive"]):
        r = nsa("servo", *action, "--port", pty.path, "--baud", "12345")
        assert r.returncode == 2 and "Traceback" not in r.stderr, (action, r.stderr[-2000:])
        assert r.stderr.strip() == "nsa: error: --baud 12345: not a Dynamixel baud rate dynamixel_sdk can set; " \
                                   "expected one of 9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000", r.stderr
    r = nsa("servo", "simulate", "--baud", "12345", "--duration", "1")
    assert r.returncode == 2 and "not a Dynamixel baud rate" in r.stderr and "simulated chain" not in r.stdout
    assert sum(chain.stats.packets.values()) == 0


def test_a_baud_rate_the_sdk_cannot_set_is_never_offered(pty_chain, tmp_path) -> None:
    # 4.5 Mbps is a Dynamixel rate, but dynamixel_sdk cannot set it: the --baud usage message
    # listed it, and the rig file took it, then the port said "not one dynamixel_sdk supports"
    from dynamixel_sdk import PortHandler

    from robot.dynamixel.tables import BAUD_RATES, HOST_BAUD_RATES

    assert HOST_BAUD_RATES == tuple(b for b in BAUD_RATES.values() if PortHandler.getCFlagBaud(None, b) > 0)
    chain, pty = pty_chain
    r = nsa("servo", "scan", "--port", pty.path, "--baud", "4500000")
    assert r.returncode == 2 and "4500000" not in r.stderr.split("expected one of")[1], r.stderr
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(DEFAULT_RIG.read_text().replace("baudrate = 1000000", "baudrate = 4500000"))
    r = nsa("servo", "scan", "--port", pty.path, "--rig", str(rig_file))
    assert r.returncode == 1 and r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr, r.stderr
    assert "bus.baudrate" in r.stderr and "4000000" in r.stderr and "4500000" in r.stderr, r.stderr
    assert sum(chain.stats.packets.values()) == 0  # refused before the bus
    # the port's own refusal (a rate the OS or adapter cannot set) lists the same rates
    from robot.dynamixel.port import NsaPortHandler, open_port
    from robot.errors import CommError

    port = NsaPortHandler(pty.path)
    port.baudrate = 4_500_000
    with pytest.raises(CommError, match="use one of 9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000$"):
        open_port(port, pty.path)


def test_servo_reboot_clears_a_hardware_error_and_confirms_torque_off(pty_chain) -> None:
    chain, pty = pty_chain
    chain.hardware_error(17, "overheating")
    r = nsa("servo", "reboot", "--port", pty.path, "--id", "17")
    assert r.returncode == 0, r.stderr
    assert "rebooted, hw error 0x00" in r.stdout and r.stdout.strip().endswith("torque off: 1/1 servos confirmed")
    assert chain.servo(17).hardware_error == 0 and chain.stats.packets["REBOOT"] == 1


def test_a_replay_that_animates_nothing_says_so(replay_files, tmp_path) -> None:
    # it used to end "quiet.wav: none -> None, ..." after "first: none (0.00) -> model None"
    import numpy as np

    from nsa.io.audio import save_audio

    quiet = save_audio(tmp_path / "quiet.wav", np.zeros(96000, np.float32), 48000)
    r = nsa("replay", str(quiet), "--backend", "mock", "--fast", "--model", str(replay_files["bank"]),
            "--retarget", str(replay_files["retarget"]), "--out", str(tmp_path / "o"), timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = r.stdout.strip().splitlines()[-1]
    assert summary.startswith(f"{quiet}: nothing animated (0 event(s))") and "servos.csv" in summary, summary
    assert "None" not in r.stdout + r.stderr and "the face rests throughout" in r.stderr


def test_replay_ends_with_the_torque_line(replay_files, tmp_path) -> None:
    r = nsa("replay", str(replay_files["clip"]), "--backend", "mock", "--fast", "--model",
            str(replay_files["bank"]), "--retarget", str(replay_files["retarget"]), "--out", str(tmp_path / "o"),
            timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stderr.strip().splitlines()[-1] == "torque off: 18/18 servos confirmed"
    # the summary names what reached the servos too, not only the synthesised targets and markers
    out = tmp_path / "o"
    assert r.stdout.strip().endswith(f"wrote {out / 'servos.csv'}, {out / 'servos_sent.csv'}, {out / 'markers.c3d'}"), \
        r.stdout


def test_replay_refuses_a_bus_too_slow_for_the_motion_frames_before_synthesising(replay_files, tmp_path) -> None:
    # [rig].frame_rate 7 (what the bus budget advised at 57600 baud) passed the connect check, but
    # replay still sent 60 frames a second: 557 of 1282 frames in 62 s, the Bus Watchdog fired,
    # and the run stopped on a "bus-wide failure: no servo answers"
    rig_file = tmp_path / "slow.toml"
    rig_file.write_text(DEFAULT_RIG.read_text().replace("baudrate = 1000000", "baudrate = 57600")
                        .replace("frame_rate = 60 ", "frame_rate = 7 ", 1))
    assert load_rig(rig_file).frame_rate == 7.0
    chain = SimChain.from_rig(load_rig(rig_file))  # the servos are at 57600 too: they answer the PINGs
    chain.drop_replies(load_rig(rig_file).servo("jaw").id, 1)  # a PING tried again: the resync read, always
    with PtyChain(chain) as pty:
        r = nsa("replay", str(replay_files["clip"]), "--backend", "dynamixel", "--port", pty.path, "--rig",
                str(rig_file), "--model", str(replay_files["bank"]), "--retarget", str(replay_files["retarget"]),
                "--out", str(tmp_path / "o"), timeout=120)
    assert pty.error is None
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("nsa: error: nsa replay sends each of the motion's 60 frames a second, and 18 servos "
                           "at 57600 baud need "), last
    assert "raise [bus].baudrate to 1000000, or play the clip with nsa live --input-file CLIP --realtime" in last
    assert "synthesising" not in r.stderr and not (tmp_path / "o" / "servos.csv").exists()  # refused first
    # the servos were looked for, nothing written: 18 PINGs, and a PING whose reply did not come
    # (jaw's first, dropped; under load one that came late) is tried again and followed by the bus's
    # resync read, one READ of 3 bytes from the ID register (session 30: {'PING': 20, 'READ': 2}
    # beside the lead's suite, load 8); any other read, or any write, fails this
    packets = dict(chain.stats.packets)
    assert set(packets) <= {"PING", "READ"}, packets
    assert packets["PING"] >= 19 and packets["READ"] == packets["PING"] - 18, packets
    resync = (chain.servos[4].spec.addr(Reg.ID)[0], 3)
    assert dict(chain.stats.reads) == {resync: packets["READ"]}, chain.stats.reads


def test_live_from_a_file_on_the_bus_without_realtime_is_refused_before_the_models_load(replay_files,
                                                                                       tmp_path) -> None:
    # it was refused only after the bank and classifier had loaded (on a first run: minutes of
    # training); a bank that does not exist shows the order: usage (2) comes first now
    r = nsa("live", "--input-file", str(replay_files["clip"]), "--backend", "dynamixel", "--port", "/dev/null",
            "--model", str(tmp_path / "no-such-bank"))
    assert r.returncode == 2, r.stderr[-2000:]
    assert r.stderr.strip().splitlines()[-1] == \
        "nsa: error: --backend dynamixel runs in real time only (use --realtime or a microphone)"


@pytest.mark.parametrize("command", [["replay", "CLIP"], ["live", "--input-file", "CLIP", "--realtime"]])
def test_a_port_that_does_not_open_is_reported_before_the_models_load(command, replay_files, tmp_path) -> None:
    # a mistyped --port was reported only after the bank had loaded and (replay) the clip had been
    # synthesised; a bank that does not exist shows the order
    args = [str(replay_files["clip"]) if a == "CLIP" else a for a in command]
    r = nsa(*args, "--backend", "dynamixel", "--port", "/dev/nonexistent-nsa-port",
            "--model", str(tmp_path / "no-such-bank"), "--retarget", str(replay_files["retarget"]),
            *(["--out", str(tmp_path / "o")] if command[0] == "replay" else []))
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("nsa: error: cannot open serial port /dev/nonexistent-nsa-port: "), last


@pytest.mark.parametrize("command", [["replay", "CLIP"], ["live", "--input-file", "CLIP", "--realtime"]])
@pytest.mark.parametrize("mistake", ["servo id", "baud rate"])
def test_a_wrong_servo_id_or_baud_is_reported_before_the_models_load(command, mistake, replay_files, pty_chain,
                                                                     tmp_path) -> None:
    # the port was checked first, but a wrong servo id or baud rate came out only after the
    # synthesis (a first replay: minutes of training); a bank that does not exist shows the order
    chain, pty = pty_chain
    rig_file = tmp_path / "rig.toml"
    text = DEFAULT_RIG.read_text()
    wrong = text.replace("baudrate = 1000000", "baudrate = 57600") if mistake == "baud rate" else \
        text.replace("id = 4\n", "id = 40\n", 1)
    assert wrong != text
    rig_file.write_text(wrong)
    args = [str(replay_files["clip"]) if a == "CLIP" else a for a in command]
    r = nsa(*args, "--backend", "dynamixel", "--port", pty.path, "--rig", str(rig_file),
            "--model", str(tmp_path / "no-such-bank"), "--retarget", str(replay_files["retarget"]),
            *(["--out", str(tmp_path / "o")] if command[0] == "replay" else []))
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    last = r.stderr.strip().splitlines()[-1]
    if mistake == "baud rate":
        assert "did not answer PING at 57600 baud" in last and \
            "servos answer at 1000000 baud: set [bus].baudrate = 1000000" in last, last
    else:
        assert last.startswith("nsa: error: jaw (id 40) did not answer PING at 1000000 baud") and \
            "their ids (nsa servo scan)" in last, last
    assert not any(s.torque for s in chain.servos.values())  # looked, moved nothing


@pytest.mark.parametrize("safe_state", ["hold", "neutral"])
def test_a_safe_state_that_keeps_torque_is_not_reported_as_never_switched_on(safe_state, replay_files,
                                                                             chain_process, tmp_path) -> None:
    # the last line said "torque off: it was never switched on" while every servo held torque
    chain, pty = chain_process
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(DEFAULT_RIG.read_text().replace('safe_state = "torque_off"', f'safe_state = "{safe_state}"'))
    assert load_rig(rig_file).safety.safe_state == safe_state
    r = nsa("replay", str(replay_files["clip"]), "--backend", "dynamixel", "--port", pty.path, "--rig", str(rig_file),
            "--model", str(replay_files["bank"]), "--retarget", str(replay_files["retarget"]),
            "--out", str(tmp_path / "o"), timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert all(s.torque for s in chain.servos.values())  # what the servos say
    assert r.stderr.strip().splitlines()[-1] == \
        f"torque left on: safety.safe_state is '{safe_state}' (the servos hold; power them off to release)"


def test_live_on_the_bus_with_a_safe_state_that_keeps_torque_says_so(replay_files, tmp_path, rig) -> None:
    # the output process's run ended "torque off: 0/18 servos confirmed ... their bus watchdog stops
    # them" while every servo held torque with its watchdog cleared (a clean stop)
    chain = SimChain.from_rig(rig)
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(DEFAULT_RIG.read_text().replace('safe_state = "torque_off"', 'safe_state = "hold"'))
    with PtyChain(chain, realtime=True) as pty:
        r = nsa("live", "--input-file", str(replay_files["clip"]), "--realtime", "--backend", "dynamixel",
                "--port", pty.path, "--rig", str(rig_file), "--model", str(replay_files["bank"]),
                "--retarget", str(replay_files["retarget"]), "--duration", "2", timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert all(s.torque for s in chain.servos.values())
    lines = r.stderr.strip().splitlines()
    assert "torque left on: safety.safe_state is 'hold' (the servos hold; power them off to release)" in lines, \
        lines[-3:]


def test_a_bus_in_use_by_another_program_is_refused_in_one_line(pty_chain) -> None:
    # a scan during a replay read the replay's replies ("unknown model 120") and the replay
    # declared brow_outer_l gone from the bus; the second program is now refused
    from robot.dynamixel.port import NsaPortHandler

    chain, pty = pty_chain
    owner = NsaPortHandler(pty.path)
    assert owner.openPort()
    try:
        r = nsa("servo", "scan", "--port", pty.path)
        assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
        assert r.stderr.strip() == f"nsa: error: {pty.path} is in use by another program (an nsa replay, live or " \
                                   "servo command, a serial terminal): stop it first"
        assert sum(chain.stats.packets.values()) == 0
    finally:
        owner.closePort()
    assert nsa("servo", "scan", "--port", pty.path).returncode == 0  # free again once the owner lets go


def _wait_blocked_in_read(pid: int, timeout: float = 30.0) -> bool:
    """Whether the process ``pid`` comes to sleep in a pipe read (Linux /proc) within ``timeout``."""
    import time

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        wchan = Path(f"/proc/{pid}/wchan").read_text()
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        if state == "S" and ("pipe_read" in wchan or wchan in ("", "0")):  # "0": a kernel that hides it
            return True
        time.sleep(0.005)
    return False


def test_calibration_interrupted_at_a_prompt_ends_with_the_torque_line(pty_chain, tmp_path) -> None:
    # Ctrl-C at a prompt ended "nsa: interrupted" alone, though the tools end every stop that
    # leaves the servos limp with the torque line
    import signal

    chain, pty = pty_chain
    out = tmp_path / "cal.json"
    proc = subprocess.Popen([sys.executable, "-m", "nsa.cli", "servo", "calibrate", "--port", pty.path,
                             "--output", str(out)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.read(len("move neck_pitch")) == "move neck_pitch"  # at the first prompt
        # Ctrl-C as a person presses it: once the prompt waits in its read, and with stdin still
        # open. Signalled the instant the prompt appeared, it could land between input()'s flush
        # and its read on the pipe, where CPython runs the handler only once the read returns (at
        # the end of input); a beside-hogs CI run hit that window
        assert _wait_blocked_in_read(proc.pid), "calibrate never waited at its prompt"
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        err = proc.stderr.read()
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == \
        "nsa: error: calibration interrupted: nothing was written; torque off: 18/18 servos confirmed", err
    assert not out.exists() and not any(s.torque for s in chain.servos.values())


def test_nsa_live_given_a_clip_as_an_argument_says_how_to_give_it(tmp_path) -> None:
    # it was "nsa: error: unrecognized arguments: laugh.wav" under the top-level usage
    r = nsa("live", "laugh.wav", "--backend", "mock")
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == "nsa: error: nsa live takes a clip as --input-file laugh.wav (add --realtime to " \
                               "pace it); nsa replay laugh.wav plays it offline"
