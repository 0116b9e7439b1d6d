"""`nsa enroll` and speaker profiles: the guided session on file-backed takes (no microphone),
the profile file, its refusal rules, and `nsa live`/`nsa replay` picking it up."""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.app.enroll import (FileFeed, Prompt, Session, analyse_take, folder_prompts, make_profile,
                            meter, session_prompts)
from nsa.errors import InputError, ModelFileError
from nsa.live.config import LiveConfig
from nsa.live.events import EventDetector
from nsa.markers import ACTIONS
from nsa.profile import Profile, active_profile, activate, room_thresholds
from tools.enroll_results import synthetic_voice

VOICE_SEED = 101      # a performer seed the tiny bank (corpus seed 0) never heard
VOICE_PERFORMER = 9   # P10


def nsa(*args: str, env: dict[str, str] | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nsa.cli", *args], capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, **(env or {})})


@pytest.fixture(scope="module")
def voice(tmp_path_factory) -> Path:
    """An unseen synthetic performer through the corpus's channel model: 2 takes per action,
    a room take and speech-shaped babble."""
    print(f"[seed] enrolment voice: performer index {VOICE_PERFORMER}, seed {VOICE_SEED}")
    folder = tmp_path_factory.mktemp("voice") / "takes"
    synthetic_voice(folder, VOICE_PERFORMER, VOICE_SEED, range(2))
    return folder


@pytest.fixture(scope="module")
def detect() -> dict[str, float]:
    return dict(LiveConfig.load().detect)


def _session(bank, feed, prompts, detect, ask=None) -> Session:
    s = Session(bank, detect, out=io.StringIO(), ask=ask)
    s.run(feed, prompts)
    return s


@pytest.fixture(scope="module")
def enrolled(tiny_bank, voice, detect, tmp_path_factory) -> Profile:
    clips, prompts = folder_prompts(voice)
    s = _session(tiny_bank, FileFeed(clips, tiny_bank.sr), prompts, detect)
    out = tmp_path_factory.mktemp("profile") / "alex"
    return make_profile(s.results, tiny_bank, out, name="alex", base_detect=detect).profile


def test_file_backed_session_completes_and_writes_one_profile(enrolled, tiny_bank) -> None:
    folder = enrolled.path.parent
    # one profile + its bank, nothing half-written left beside them
    assert sorted(p.name for p in folder.iterdir()) == ["alex.bank.npz", "alex.npz"]
    loaded = Profile.load(enrolled.path)
    assert loaded.name == "alex" and loaded.created[:4].isdigit()
    assert set(loaded.classifier.classes_) == {*ACTIONS, "other"}
    assert loaded.report["takes"] == {**{a: 2 for a in ACTIONS}, "other": loaded.report["takes"]["other"]}
    assert loaded.report["takes"]["other"] >= 2          # the room take and the speech
    for a in ACTIONS:
        assert 0.0 <= loaded.report["cv"]["per_action"][a]["accuracy"] <= 1.0
    bank = loaded.load_bank()
    assert bank.names == tiny_bank.names
    # the stored classifier is the trained one
    A = tiny_bank.audio_features(np.random.default_rng(0).normal(0, 0.1, 48000).astype(np.float32))
    np.testing.assert_allclose(loaded.classifier.log_proba(A), enrolled.classifier.log_proba(A))
    on, off = loaded.detect["on_db"], loaded.detect["off_db"]
    EventDetector(**{**LiveConfig.load().detect, **loaded.detect})  # valid detector settings
    assert on > off > 0


def test_a_failed_write_leaves_no_profile_and_keeps_the_old_one(enrolled, monkeypatch, tmp_path) -> None:
    import shutil

    target = tmp_path / "alex.npz"
    shutil.copy(enrolled.path, target)
    shutil.copy(enrolled.bank_path, tmp_path / enrolled.bank_file)
    before = target.read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(OSError, match="disk full"):
        Profile.load(target).save(target)
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["alex.bank.npz", "alex.npz"]


def test_redo_takes_the_next_clip_and_quit_stops(tiny_bank, detect, rng) -> None:
    """Keys: r (redo), Enter (keep), q (quit); a redo records the take again."""
    clips = {"laugh": [rng.normal(0, 1e-3, 24000).astype(np.float32),
                       np.concatenate([rng.normal(0, 1e-3, 12000), 0.3 * rng.standard_normal(12000),
                                       rng.normal(0, 1e-3, 24000)]).astype(np.float32)],
             "cry": [0.2 * rng.standard_normal(24000).astype(np.float32)]}
    prompts = [Prompt("laugh", "laugh", "laugh now", 1.0), Prompt("cry", "cry", "cry now", 1.0),
               Prompt("yawn", "yawn", "yawn now", 1.0)]
    answers = iter(["r", "", "q"])
    s = _session(tiny_bank, FileFeed(clips, tiny_bank.sr), prompts, detect, ask=lambda q: next(answers))
    assert s.quit and len(s.results) == 1                  # laugh kept after a redo; cry quit
    res = s.results[0]
    assert res.events and not res.problems                 # the second laugh clip has a burst
    text = s.out.getvalue()
    assert text.count(">>> laugh now") == 2 and "no event detected" in text and "yawn now" not in text


def test_take_problems_say_what_to_fix(tiny_bank, detect, rng) -> None:
    quiet = rng.normal(0, 1e-3, 24000).astype(np.float32)
    loud_to_the_end = np.concatenate([quiet, 0.3 * rng.standard_normal(24000)]).astype(np.float32)
    cut = analyse_take(Prompt("cry", "cry", "cry now", 1.0), loud_to_the_end, "mic", tiny_bank, detect)
    assert cut.events and any("cut off" in p for p in cut.problems)
    room = analyse_take(Prompt("other", "room", "quiet", 1.0), loud_to_the_end, "mic", tiny_bank, detect)
    assert any("not quiet" in p for p in room.problems)
    silent = analyse_take(Prompt("laugh", "laugh", "laugh now", 0.5), quiet, "mic", tiny_bank, detect)
    assert not silent.events and any("no event" in p for p in silent.problems) \
        and any("too quiet" in p for p in silent.problems)
    clipped = np.clip(loud_to_the_end * 10, -1, 1)
    assert any("clipped" in p for p in analyse_take(Prompt("cry", "cry", "c", float("inf")), clipped,
                                                    "f", tiny_bank, detect).problems)


def test_prompts_cover_room_every_action_and_speech() -> None:
    p = session_prompts(4)
    assert p[0].kind == "room" and p[-1].kind == "speech"
    assert [x.kind for x in p[1:-1]] == [a for a in ACTIONS for _ in range(4)]
    assert all(x.label == "other" for x in (p[0], p[-1]))
    with pytest.raises(InputError, match="takes"):
        session_prompts(0)


def test_meter_is_a_readable_line() -> None:
    line = meter(-30.0, -12.0, width=30)
    assert line.startswith("[###############") and "-30.0 dBFS" in line and "peak  -12.0" in line
    assert len(meter(-200.0, -200.0)) == len(meter(5.0, 5.0))   # clamped: the line never grows


def test_room_thresholds_follow_the_room_and_the_voice(rng) -> None:
    base = {"on_db": 8.0, "off_db": 4.0, "floor_percentile": 20.0}
    quiet = room_thresholds(rng.normal(0, 0.5, 300), [np.full(60, 30.0)], base)
    assert quiet["on_db"] == 8.0                                   # a quiet room keeps the default
    noisy = room_thresholds(rng.normal(0, 4.0, 300), [np.full(60, 40.0)], base)
    assert noisy["on_db"] > 10.0 and noisy["noise_spread_db"] > 7.0   # clears the room's fluctuation
    soft = room_thresholds(rng.normal(0, 0.5, 300), [np.r_[np.zeros(20), np.full(40, 10.0)]], base)
    assert soft["on_db"] < 8.0                                     # a soft voice still starts events
    assert noisy["off_db"] / noisy["on_db"] == pytest.approx(0.5)


@settings(max_examples=60, deadline=None)
@given(noise=st.lists(st.floats(-20, 60), min_size=0, max_size=80),
       voice=st.lists(st.lists(st.floats(-20, 80), min_size=0, max_size=30), max_size=4),
       on=st.floats(0.5, 20), ratio=st.floats(0.0, 0.95))
def test_room_thresholds_always_make_a_valid_detector(noise, voice, on, ratio) -> None:
    base = {"on_db": on, "off_db": on * ratio}
    r = room_thresholds(np.array(noise) if noise else None, [np.array(v) for v in voice], base)
    EventDetector(on_db=r["on_db"], off_db=r["off_db"])           # on_db > off_db >= 0
    assert r["on_db"] >= 0.5 * on


# --- refusals -----------------------------------------------------------------------------------
def _copy_profile(enrolled: Profile, folder: Path) -> Path:
    import shutil

    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(enrolled.path, folder / "p.npz")
    shutil.copy(enrolled.bank_path, folder / enrolled.bank_file)
    prof = Profile.load(folder / "p.npz")
    prof.bank_file = enrolled.bank_file
    return prof.save(folder / "p.npz")


def test_another_front_end_is_refused_with_re_enroll(enrolled, tmp_path) -> None:
    path = _copy_profile(enrolled, tmp_path)
    prof = Profile.load(path)
    prof.features = {**prof.features, "front_end": prof.features["front_end"] - 1}
    prof.save(path)
    with pytest.raises(ModelFileError, match="front end .*re-enroll"):
        Profile.load(path)
    prof.features = {**enrolled.features, "highfreq": 7000.0}   # same version, other settings
    prof.save(path)
    with pytest.raises(ModelFileError, match="front end.*re-enroll"):
        Profile.load(path).load_bank()


def test_a_changed_bank_file_or_another_bank_is_refused(enrolled, tiny_bank, small_action_bank, tmp_path) -> None:
    path = _copy_profile(enrolled, tmp_path)
    prof = Profile.load(path)
    prof.check_bank(tiny_bank)                                   # the bank it was made from
    with pytest.raises(ModelFileError, match="another bank.*re-enroll"):
        prof.check_bank(small_action_bank, "small.npz")
    small_action_bank.save(prof.bank_path)                       # the bank file swapped
    with pytest.raises(ModelFileError, match="bank file changed.*re-enroll"):
        prof.load_bank()
    prof.bank_path.unlink()
    with pytest.raises(ModelFileError, match="bank file is missing.*re-enroll"):
        prof.load_bank()


def test_activate_records_the_profile_in_the_user_config_folder(enrolled, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("NSA_CONFIG", str(tmp_path / "conf"))
    assert active_profile() is None
    rec = activate(enrolled.path)
    assert rec.parent == tmp_path / "conf" and json.loads(rec.read_text())["profile"] == str(enrolled.path)
    assert active_profile().name == "alex"
    rec.write_text("{not json")
    with pytest.raises(InputError, match="active-profile"):
        active_profile()


# --- the commands -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cli_profile(voice, tiny_bank_dir, tmp_path_factory) -> tuple[dict[str, str], Path]:
    """`nsa enroll --from ... --activate` in its own user config folder."""
    conf = tmp_path_factory.mktemp("conf")
    env = {"NSA_CONFIG": str(conf)}
    out = conf.parent / "profiles" / "sam"
    r = nsa("enroll", "--from", str(voice), "--model", str(tiny_bank_dir), "--name", "sam", "-o", str(out),
            "--activate", env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert ">>> laugh (P10_laugh_00.wav) (take 1 of 2)" in r.stdout and "dBFS" in r.stdout
    assert "your own cross-validated accuracy" in r.stdout and "active profile:" in r.stdout
    return env, out.with_suffix(".npz")


@pytest.fixture(scope="module")
def stream_wav(voice, tmp_path_factory) -> Path:
    from nsa.io.audio import load_audio, save_audio

    x = load_audio(voice / "laugh" / "P10_laugh_01.wav", 48000).samples
    rng = np.random.default_rng(3)
    sig = np.concatenate([rng.normal(0, 1e-3, 24000), x, rng.normal(0, 1e-3, 36000)]).astype(np.float32)
    return save_audio(tmp_path_factory.mktemp("stream") / "stream.wav", sig, 48000)


@pytest.mark.slow
def test_live_realtime_picks_up_the_active_profile(cli_profile, stream_wav) -> None:
    env, path = cli_profile
    r = nsa("live", "--input-file", str(stream_wav), "--realtime", "--backend", "mock", "--lag", "3",
            "--json", env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    said = [ln for ln in r.stderr.splitlines() if "using profile" in ln]
    assert len(said) == 1 and "'sam'" in said[0] and str(path) in said[0]
    out = json.loads(r.stdout)
    assert out["stop_reason"] == "end of input" and out["events"]
    # the profile's classifier chose: the bank alone gives no "other" class
    assert any("other" in c["probs"] for ev in out["events"] for c in ev["choices"])


@pytest.mark.slow
def test_live_with_no_profile_leaves_the_active_profile_out(cli_profile, stream_wav) -> None:
    # (not paced, so not serial: the paced run above is the one against the wall clock)
    env, _ = cli_profile
    r = nsa("live", "--input-file", str(stream_wav), "--backend", "mock", "--lag", "3", "--no-profile",
            "--json", env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "profile" not in r.stderr
    assert not any("other" in c["probs"] for ev in json.loads(r.stdout)["events"] for c in ev["choices"])


@pytest.mark.slow  # subprocesses / real clips with adaptation: 10-30 s on the shared machine
def test_commands_refuse_a_profile_from_another_front_end(cli_profile, stream_wav, tmp_path) -> None:
    env, path = cli_profile
    bad = _copy_profile(Profile.load(path), tmp_path / "old")
    prof = Profile.load(bad)
    prof.features = {**prof.features, "front_end": 1}
    prof.save(bad)
    for cmd in (["live", "--input-file", str(stream_wav)], ["replay", str(stream_wav), "--fast"]):
        r = nsa(*cmd, "--backend", "mock", "--profile", str(bad), env=env)
        assert r.returncode == 1, r.stderr[-2000:]
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "re-enroll" in lines[0] and "front end 1" in lines[0]


@pytest.mark.slow  # subprocesses / real clips with adaptation: 10-30 s on the shared machine
def test_replay_with_another_bank_than_the_profiles_is_refused(cli_profile, stream_wav, small_action_bank,
                                                              tmp_path) -> None:
    env, _ = cli_profile
    other = small_action_bank.save(tmp_path / "other.npz")
    r = nsa("replay", str(stream_wav), "--fast", "--backend", "mock", "--model", str(other), env=env)
    assert r.returncode == 1 and "another bank" in r.stderr and "re-enroll" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 2      # the "using profile" line, then the error


@pytest.mark.slow  # subprocesses / real clips with adaptation: 10-30 s on the shared machine
def test_enroll_from_real_speakers(shared_data, tiny_bank, detect, tmp_path) -> None:
    """Two real clips of every label (../shared/data/nonverbal) as the takes."""
    import csv

    folder = shared_data / "nonverbal"
    with (folder / "manifest.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    picked: dict[str, list[str]] = {}
    for r in rows:
        if len(picked.setdefault(r["label"], [])) < 2:
            picked[r["label"]].append(r["file"])
    enroll = tmp_path / "takes"
    for files in picked.values():
        for file in files:
            (enroll / file).parent.mkdir(parents=True, exist_ok=True)
            (enroll / file).symlink_to(folder / file)
    clips, prompts = folder_prompts(enroll)
    s = _session(tiny_bank, FileFeed(clips, tiny_bank.sr), prompts, detect)
    assert len(s.results) == sum(map(len, picked.values()))
    prof = make_profile(s.results, tiny_bank, tmp_path / "real", name="real", base_detect=detect).profile
    loaded = Profile.load(prof.path)
    assert loaded.report["takes"]["other"] >= 4             # coughs and sighs are "other"
    assert set(loaded.classifier.classes_) == {*ACTIONS, "other"}


@pytest.mark.slow  # subprocesses with the profile's adapted bank: 10-30 s on the shared machine
def test_synth_uses_the_active_profile_of_its_bank_and_passes_over_another_banks(
        cli_profile, stream_wav, tiny_bank_dir, small_action_bank, tmp_path) -> None:
    env, path = cli_profile
    r = nsa("-q", "synth", str(tiny_bank_dir), str(stream_wav), "-o", str(tmp_path / "p.c3d"), "--json", env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    said = [ln for ln in r.stderr.splitlines() if "using profile" in ln]
    assert len(said) == 1 and "'sam'" in said[0] and out["profile"] == str(path) and out["profile_skipped"] is None
    # the profile's classifier chose each event: the bank's default one has no "other" class
    assert out["segmentation"] == "events" and out["events"]
    assert all("other" in ev["probs"] for ev in out["events"])
    r = nsa("-q", "synth", str(tiny_bank_dir), str(stream_wav), "-o", str(tmp_path / "n.c3d"), "--json",
            "--no-profile", env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    assert out["profile"] is None and "profile" not in r.stderr
    assert not any("other" in ev["probs"] for ev in out["events"])
    # the active profile belongs to another bank than this one: said in one line, not used (the choice of
    # profile comes before segmentation; --whole-clip spares a default classifier for this bank that no
    # other CI test needs, a first-use build of ~20-40 s)
    other = small_action_bank.save(tmp_path / "other.npz")
    r = nsa("-q", "synth", str(other), str(stream_wav), "-o", str(tmp_path / "o.c3d"), "--json", "--whole-clip",
            env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    assert out["profile"] is None and "'sam'" in out["profile_skipped"]
    assert [ln for ln in r.stderr.splitlines() if "not used" in ln] == [r.stderr.strip()]
    # ... but named with --profile, another bank's profile is refused in one line
    r = nsa("-q", "synth", str(other), str(stream_wav), "-o", str(tmp_path / "x.c3d"), "--profile", str(path),
            env=env)
    assert r.returncode == 1 and "another bank" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_the_peak_is_the_recordings_own_not_the_resamplers_overshoot(tiny_bank, detect, tmp_path) -> None:
    # a 44.1 kHz clip peaking at -0.2 dBFS, played at the bank's 48 kHz, read "peak +1.9 dBFS" and
    # "clipped (3.1% of samples)": the resampler's overshoot between samples, not the recording's
    from nsa.io.audio import load_audio, resample, save_audio

    sr = 44_100
    t = np.arange(2 * sr) / sr
    x = np.where((t > 0.5) & (t < 1.5), 0.98 * np.sign(np.sin(2 * np.pi * 300 * t)), 0.0)
    clip = save_audio(tmp_path / "hot.wav", x, sr, subtype="FLOAT")
    own_peak = 20 * np.log10(0.98)
    assert 20 * np.log10(np.abs(resample(load_audio(clip, sr=None).samples, sr, tiny_bank.sr)).max()) > 1.0
    s = Session(tiny_bank, detect, out=io.StringIO(), live_meter=True)
    res = s.record(FileFeed({"laugh": [clip]}, tiny_bank.sr), Prompt("laugh", "laugh", "laugh now", float("inf")))
    assert res.peak_dbfs == pytest.approx(own_peak, abs=0.01)
    assert res.clipped == 0 and not any("clipped" in p for p in res.problems), res.problems
    shown = [float(v) for v in re.findall(r"peak\s+(-?[\d.]+)", s.out.getvalue())]
    assert shown and max(shown) == pytest.approx(own_peak, abs=0.05)  # the live meter's peak too
    assert len(res.samples) == pytest.approx(2 * tiny_bank.sr, abs=2)  # the take is still at the bank's rate
    # a clip that does clip at its own rate still says so; a take cut short measures its own part
    clipped = save_audio(tmp_path / "clipped.wav", np.clip(3 * x, -1, 1), sr, subtype="FLOAT")
    res = Session(tiny_bank, detect, out=io.StringIO()).record(FileFeed({"cry": [clipped]}, tiny_bank.sr),
                                                               Prompt("cry", "cry", "cry now", float("inf")))
    assert res.peak_dbfs == pytest.approx(0.0, abs=1e-3) and any("clipped" in p for p in res.problems)
    res = Session(tiny_bank, detect, out=io.StringIO()).record(FileFeed({"cry": [clipped]}, tiny_bank.sr),
                                                               Prompt("cry", "cry", "cry now", 0.4))
    assert res.peak_dbfs < -100 and res.clipped == 0  # the first 0.4 s are silent
