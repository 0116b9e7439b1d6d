"""docs/JSON.md is the `--json` outputs' contract: every key a command prints is named there, and
every key it marks *always* is printed; the documents are strict JSON (no NaN / Infinity)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from nsa.cli import main
from nsa.io.audio import save_audio

DOC = Path(__file__).resolve().parents[3] / "docs" / "JSON.md"


def _tables() -> dict[str, dict[str, bool]]:
    """Section heading -> {key: always?} from the page's tables."""
    out: dict[str, dict[str, bool]] = {}
    section = None
    for line in DOC.read_text().splitlines():
        if line.startswith("#"):
            section = line.lstrip("#").strip()
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if section is None or len(cells) < 3 or not cells[0].startswith("`"):
            continue
        for key in re.findall(r"`([^`]+)`", cells[0]):
            out.setdefault(section, {})[key] = cells[1] == "always"
    return out


def _section(prefix: str) -> dict[str, bool]:
    (name,) = [s for s in TABLES if s.startswith(prefix)]
    return TABLES[name]


TABLES = _tables()


def _strict(text: str) -> dict:
    def refuse(c: str) -> None:
        raise AssertionError(f"non-JSON constant {c} in the output")
    return json.loads(text, parse_constant=refuse)


def _check(doc: dict, keys: dict[str, bool], where: str, always: bool = True) -> None:
    undocumented = set(doc) - set(keys)
    assert not undocumented, f"{where}: keys printed but not in docs/JSON.md: {sorted(undocumented)}"
    if always:
        missing = {k for k, a in keys.items() if a} - set(doc)
        assert not missing, f"{where}: docs/JSON.md says always, but not printed: {sorted(missing)}"


def _run(capsys, *argv: str) -> dict:
    capsys.readouterr()
    assert main(["-q", *argv, "--json"]) == 0
    return _strict(capsys.readouterr().out)


@pytest.fixture(scope="module")
def clip(corpus_clips, tmp_path_factory) -> Path:
    return save_audio(tmp_path_factory.mktemp("json") / "laugh.wav", corpus_clips["laugh"][: int(1.5 * 48000)], 48000)


def test_the_page_has_every_table() -> None:
    for prefix in ("`nsa replay", "Events", "gate", "`nsa synth", "`nsa live", "Live events", "Live stats",
                   "`nsa sim play", "`nsa adapt", "`nsa corpus make", "`nsa train", "`nsa detect train",
                   "`nsa retarget fit", "`nsa devices", "`nsa servo"):
        assert _section(prefix), prefix


def test_replay_and_sim_play_keys_are_the_documented_ones(tiny_bank_dir, clip, tmp_path, capsys) -> None:
    r = _run(capsys, "replay", str(clip), "--backend", "mock", "--fast", "--model", str(tiny_bank_dir),
             "--out", str(tmp_path / "o"))
    _check(r, _section("`nsa replay"), "nsa replay")
    assert r["events"], "the laugh gave no event"
    for ev in r["events"]:
        _check(ev, _section("Events"), "nsa replay event")
    _check(r["gate"], {k: v for k, v in _section("gate").items() if k != "backend_clamped"}, "nsa replay gate")
    s = _run(capsys, "sim", "play", r["files"]["markers"])
    _check(s, _section("`nsa sim play"), "nsa sim play")
    _check(s["gate"], _section("gate"), "nsa sim play gate")


def test_sim_play_keys_for_markers_and_a_live_link_face_capture(tiny_bank_dir, clip, tmp_path, capsys) -> None:
    """A researcher's own Live Link Face CSV on the simulated rig: its `tracks` key (how the
    channels drove the servos) is documented, and the marker-only keys are printed for markers."""
    from tests.nsa.tracks.test_live_link import _capture, write_live_link

    keys = _section("`nsa sim play")
    r = _run(capsys, "synth", str(tiny_bank_dir), str(clip), "-o", str(tmp_path / "m.c3d"))
    m = _run(capsys, "sim", "play", r["output"])
    _check(m, keys, "nsa sim play (markers)")
    assert m["input"] == "markers" and {"refine_steps", "retarget_ms_per_frame"} <= set(m) and "tracks" not in m
    t = _run(capsys, "sim", "play", str(write_live_link(tmp_path / "take_iPhone.csv", _capture(150, 60))))
    _check(t, keys, "nsa sim play (Live Link Face)")
    assert t["input"] == "servos" and t["tracks"]["driver"] == "map" and t["tracks"]["frames"] == 150


def test_synth_keys_per_event_and_whole_clip(tiny_bank_dir, clip, tmp_path, capsys) -> None:
    keys = _section("`nsa synth")
    per_event = _run(capsys, "synth", str(tiny_bank_dir), str(clip), "-o", str(tmp_path / "a.c3d"))
    assert per_event["segmentation"] == "events"
    _check(per_event, keys, "nsa synth")
    assert not ({k for k in keys if not keys[k]} - set(per_event)), "per-event keys missing"
    whole = _run(capsys, "synth", str(tiny_bank_dir), str(clip), "-o", str(tmp_path / "b.c3d"), "--whole-clip")
    assert whole["segmentation"] == "whole_clip"
    _check(whole, keys, "nsa synth --whole-clip")


def test_a_one_model_file_prints_strict_json(tiny_bank, clip, tmp_path, capsys) -> None:
    """A lone model has no runner-up: its margin is infinite, printed as null, not `Infinity`."""
    from nsa.features import front_end_record
    from nsa.hmm.modelfile import save_model

    name = tiny_bank.names[0]
    save_model(tmp_path / "one.npz", tiny_bank.entries[name].model, tiny_bank.preprocessor,
               {"name": name, "action": tiny_bank.entries[name].action, "fps": tiny_bank.fps,
                "sr": tiny_bank.sr, "features": front_end_record(tiny_bank.features)})
    s = _run(capsys, "synth", str(tmp_path / "one.npz"), str(clip), "-o", str(tmp_path / "c.c3d"))
    assert s["segmentation"] == "whole_clip:one_model" and s["model"] == name and s["margin"] is None
    _check(s, _section("`nsa synth"), "nsa synth (one model)")


def test_live_keys_and_stats_file(tiny_bank_dir, clip, tmp_path, capsys) -> None:
    stats = tmp_path / "stats.json"
    d = _run(capsys, "live", "--input-file", str(clip), "--backend", "mock", "--model", str(tiny_bank_dir),
             "--stats", str(stats))
    assert _strict(stats.read_text()) == d
    _check(d, _section("`nsa live"), "nsa live")
    assert d["events"], "the laugh gave no live event"
    for ev in d["events"]:
        _check(ev, _section("Live events"), "nsa live event")
    _check(d["stats"], _section("Live stats"), "nsa live stats")


def test_corpus_train_detect_and_devices_keys(tiny_corpus, corpus_clips, tmp_path, capsys) -> None:
    c = _run(capsys, "corpus", "make", str(tmp_path / "c"), "--performers", "1", "--takes", "1")
    _check(c, _section("`nsa corpus make"), "nsa corpus make")
    t = _run(capsys, "train", str(tiny_corpus), "-o", str(tmp_path / "m.npz"), "--mode", "action", "--states", "3")
    _check(t, _section("`nsa train"), "nsa train")
    clips = tmp_path / "clips"
    for action, x in corpus_clips.items():
        (clips / action).mkdir(parents=True)
        for i in range(3):
            save_audio(clips / action / f"s{i}_{action}.wav", x, 48000)
    d = _run(capsys, "detect", "train", str(clips), "-o", str(tmp_path / "det.npz"), "--cv", "0")
    _check(d, _section("`nsa detect train"), "nsa detect train")
    _check(_run(capsys, "devices"), _section("`nsa devices"), "nsa devices")


def test_retarget_fit_keys(tmp_path, capsys) -> None:
    _check(_run(capsys, "retarget", "fit", "-o", str(tmp_path / "r.npz")), _section("`nsa retarget fit"),
           "nsa retarget fit")


def test_servo_keys_against_the_simulated_bus(rig, tmp_path, capsys) -> None:
    import shutil

    from nsa.paths import DEFAULT_RIG
    from robot.simulated.chain import SimChain
    from robot.simulated.pty import PtyChain

    keys = _section("`nsa servo")
    common = {k for k, a in keys.items() if a}
    rig_file = tmp_path / "rig.toml"
    shutil.copy(DEFAULT_RIG, rig_file)
    with PtyChain(SimChain.from_rig(rig)) as pty:
        for argv, own in ((["scan"], {"port", "baudrate", "found", "missing", "found_at_other_baud"}),
                          (["ping", "--id", "1"], {"port", "servos"}),
                          (["reboot", "--id", "1"], {"port", "servos", "torque_off"}),
                          (["calibrate", "--rig", str(rig_file), "--non-interactive"],
                           {"servos", "torque_off", "calibration_file", "eeprom_written", "advice",
                            "kept_limit_ticks"})):
            doc = _run(capsys, "servo", argv[0], "--port", pty.path, *argv[1:])
            _check(doc, keys, f"nsa servo {argv[0]}")
            assert set(doc) == common | own, (argv[0], sorted(set(doc) ^ (common | own)))
