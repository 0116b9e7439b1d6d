"""The CLI never destroys a user's files, checks every output before the work, fails in one line
and exits with the documented code (README "Commands"): 0 done, 1 failed, 2 usage,
130 / 143 / 129 interrupted by SIGINT / SIGTERM / SIGHUP (issue 12)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from nsa.cli import main


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(["-q", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(err: str, *needles: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("nsa: error:"), err
    for n in needles:
        assert n in lines[0], (n, err)


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    from nsa.corpus import make_corpus

    return make_corpus(tmp_path_factory.mktemp("cli_outputs") / "c", performers=1, takes=1, seed=0)


@pytest.fixture(scope="module")
def bank_file(corpus, tmp_path_factory) -> Path:
    from nsa.dataset import Dataset
    from nsa.hmm.train import train_bank

    bank = train_bank(Dataset.load(corpus), mode="action", n_states=2, seed=0,
                      params={"n_restarts": 1, "n_iter": 5})
    return bank.save(tmp_path_factory.mktemp("bank") / "bank.npz")


# --- nsa corpus make ---------------------------------------------------------------------------
def test_corpus_make_over_a_corpus_keeps_the_users_files(tmp_path, capsys) -> None:
    out = tmp_path / "c"
    assert run(capsys, "corpus", "make", str(out), "--performers", "1", "--takes", "1")[0] == 0
    (out / "notes.txt").write_text("my notes")
    before = snapshot(out)
    code, _, err = run(capsys, "corpus", "make", str(out), "--performers", "1", "--takes", "1")
    assert code == 1
    one_line_error(err, str(out), "not empty", "--force")
    assert snapshot(out) == before
    code, _, err = run(capsys, "corpus", "make", str(out), "--performers", "1", "--takes", "1", "--seed", "3",
                       "--force")
    assert code == 0, err
    assert (out / "notes.txt").read_text() == "my notes"
    assert json.loads((out / "corpus.json").read_text())["params"]["seed"] == 3
    assert not list(tmp_path.glob(".c.*")), "build folders left behind"


def test_corpus_make_never_replaces_a_file_it_did_not_write(tmp_path, capsys) -> None:
    out = tmp_path / "c"
    (out / "audio").mkdir(parents=True)
    (out / "manifest.csv").write_text("the user's own manifest")
    code, _, err = run(capsys, "corpus", "make", str(out), "--performers", "1", "--takes", "1", "--force")
    assert code == 1
    one_line_error(err, "manifest.csv was not written by nsa")
    assert (out / "manifest.csv").read_text() == "the user's own manifest"


def test_corpus_make_onto_a_file_is_one_line(tmp_path, capsys) -> None:
    f = tmp_path / "notes.txt"
    f.write_text("keep me")
    code, _, err = run(capsys, "corpus", "make", str(f), "--performers", "1", "--takes", "1")
    assert code == 1
    one_line_error(err, "notes.txt", "is a file; expected a folder")
    assert f.read_text() == "keep me"


# --- nsa train ---------------------------------------------------------------------------------
def _unloadable(tmp_path: Path, corpus: Path) -> Path:
    """A data set whose manifest is fine but whose takes cannot be read: the error order shows
    whether the output was checked before the (long) training starts."""
    data = tmp_path / "data"
    data.mkdir()
    (data / "manifest.csv").write_text((corpus / "manifest.csv").read_text())
    return data


def test_train_onto_an_existing_file_fails_before_training(tmp_path, corpus, capsys) -> None:
    data = _unloadable(tmp_path, corpus)
    model = tmp_path / "model.npz"
    model.write_bytes(b"a model the user keeps")
    code, _, err = run(capsys, "train", str(data), "-o", str(model))
    assert code == 1
    one_line_error(err, "model.npz", "file exists", "--force")
    assert model.read_bytes() == b"a model the user keeps"
    other = tmp_path / "notes"
    other.write_text("not a folder")
    code, _, err = run(capsys, "train", str(data), "-o", str(other / "bank.npz"))
    assert code == 1
    one_line_error(err, "notes", "is a file, not a folder")
    assert other.read_text() == "not a folder"


def test_train_into_a_folder_keeps_the_users_models(tmp_path, corpus, capsys) -> None:
    from nsa.hmm.bank import Bank

    u = tmp_path / "u"
    u.mkdir()
    (u / "laugh.npz").write_bytes(b"the user's laugh model")
    args = ("train", str(corpus), "--mode", "action", "--states", "2", "-o", str(u))
    code, out, err = run(capsys, *args, "--json")
    assert code == 0, err
    assert (u / "laugh.npz").read_bytes() == b"the user's laugh model"
    assert json.loads(out)["file"] == str(u / "bank.npz")
    assert len(Bank.load(u)) == 4
    code, _, err = run(capsys, *args)
    assert code == 1
    one_line_error(err, "bank.npz", "--force")
    assert run(capsys, *args, "--force")[0] == 0
    assert (u / "laugh.npz").read_bytes() == b"the user's laugh model"


# --- single-file outputs into a folder -----------------------------------------------------------
def _labelled_clips(tmp_path: Path) -> Path:
    from nsa.io.audio import save_audio

    rng = np.random.default_rng(0)
    root = tmp_path / "clips"
    for label, f0 in (("laugh", 220.0), ("cry", 400.0)):
        (root / label).mkdir(parents=True)
        for k in range(3):
            t = np.arange(24000) / 48000
            x = 0.3 * np.sin(2 * np.pi * f0 * (1 + 0.1 * k) * t) * np.hanning(t.size) + 0.01 * rng.normal(size=t.size)
            save_audio(root / label / f"s{k}_{label}.wav", x.astype(np.float32), 48000)
    return root


def test_detect_train_into_an_existing_folder_writes_inside_it(tmp_path, capsys) -> None:
    clips = _labelled_clips(tmp_path)
    o = tmp_path / "o"
    o.mkdir()
    code, _, err = run(capsys, "detect", "train", str(clips), "--cv", "0", "-o", str(o))
    assert code == 0, err
    assert (o / "detector.npz").is_file() and not (tmp_path / "o.npz").exists()
    code, _, err = run(capsys, "detect", "train", str(clips), "--cv", "0", "-o", str(o))
    assert code == 1
    one_line_error(err, "detector.npz", "--force")


def test_retarget_fit_into_an_existing_folder_writes_inside_it(tmp_path, capsys) -> None:
    o = tmp_path / "o"
    o.mkdir()
    (o / "notes.txt").write_text("mine")
    code, _, err = run(capsys, "retarget", "fit", "--samples", "200", "-o", str(o))
    assert code == 0, err
    assert (o / "retarget.npz").is_file() and not (tmp_path / "o.npz").exists()
    assert (o / "notes.txt").read_text() == "mine"
    before = (o / "retarget.npz").read_bytes()
    code, _, err = run(capsys, "retarget", "fit", "--samples", "200", "-o", str(o))
    assert code == 1
    one_line_error(err, "retarget.npz", "--force")
    assert (o / "retarget.npz").read_bytes() == before


def test_synth_checks_its_output_before_synthesising(tmp_path, bank_file, corpus, capsys) -> None:
    clip = sorted((corpus / "audio").glob("*.wav"))[0]
    motion = tmp_path / "motion.c3d"
    motion.write_bytes(b"keep")
    code, _, err = run(capsys, "synth", str(bank_file), str(clip), "-o", str(motion))
    assert code == 1
    one_line_error(err, "motion.c3d", "--force")
    code, _, err = run(capsys, "synth", str(bank_file), str(clip), "-o", str(tmp_path / "m.txt"))
    assert code == 1
    one_line_error(err, "expected a .c3d")
    out = tmp_path / "out"
    out.mkdir()
    code, _, err = run(capsys, "synth", str(bank_file), str(clip), "-o", str(out))
    assert code == 0, err
    assert (out / "motion.c3d").is_file()


def test_render_and_profile_outputs_are_checked_before_the_work(tmp_path, bank_file, corpus, capsys) -> None:
    """A bad --render or enroll -o path fails in one line before the clip is played, the session
    runs or the bank loads (the motion file and the enrolment folder here do not even exist)."""
    missing = str(tmp_path / "no_such_motion.c3d")
    code, _, err = run(capsys, "sim", "play", missing, "--render", str(tmp_path / "play.avi"))
    assert code == 1
    one_line_error(err, "--render", "expected a .mp4")
    (tmp_path / "play_sheet.png").mkdir()  # where the contact sheet would go
    code, _, err = run(capsys, "sim", "play", missing, "--render", str(tmp_path / "play.mp4"))
    assert code == 1
    one_line_error(err, "play_sheet.png", "is a folder")
    clip = sorted((corpus / "audio").glob("*.wav"))[0]
    code, _, err = run(capsys, "replay", str(clip), "--model", str(bank_file), "--backend", "mock",
                       "--out", str(tmp_path / "r"), "--render", str(tmp_path / "r.mov"))
    assert code == 1
    one_line_error(err, "--render", "expected a .mp4")
    assert not (tmp_path / "r" / "servos.csv").exists()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, _, err = run(capsys, "enroll", "--from", str(tmp_path / "nowhere"), "-o", str(blocker / "p.npz"))
    assert code == 1
    one_line_error(err, "is a file, not a folder")


# --- bad input ---------------------------------------------------------------------------------
def test_a_c3d_cut_short_is_refused_in_one_line(tmp_path, capsys) -> None:
    from nsa.io.mocap import Motion, write_c3d
    from nsa.markers import MARKER_NAMES

    rng = np.random.default_rng(0)
    full = write_c3d(tmp_path / "full.c3d", Motion(MARKER_NAMES, rng.normal(scale=40, size=(133, 30, 3)), 60.0))
    half = tmp_path / "half.c3d"
    half.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    code, _, err = run(capsys, "sim", "play", str(half))
    assert code == 1
    one_line_error(err, "half.c3d", "truncated C3D", "promises 133 frames", "holds 65")


# --- exit codes and --version --------------------------------------------------------------------
def nsa(*argv: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nsa.cli", *argv], capture_output=True, text=True,
                          timeout=300, **kw)


def test_version() -> None:
    import nsa as pkg

    r = nsa("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"nsa {pkg.__version__}"


def test_usage_errors_exit_2_and_failures_exit_1(tmp_path) -> None:
    r = nsa("train")  # DATA and -o missing
    assert r.returncode == 2 and "usage:" in r.stderr
    r = nsa("replay", str(tmp_path / "x.wav"), "--backend", "dynamixel", "--fast")
    assert r.returncode == 2 and "--fast" in r.stderr and "Traceback" not in r.stderr
    r = nsa("sim", "play", str(tmp_path / "missing.c3d"))
    assert r.returncode == 1 and "missing.c3d" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("relevance", ["-3", "0", "nan", "inf"])
def test_a_relevance_that_is_no_prior_is_a_usage_error(tmp_path, bank_file, corpus, capsys, relevance) -> None:
    # -3 used to end in a LinAlgError traceback from the MAP update, 0 divides by zero in an unvisited state
    clips = tmp_path / "clips" / "laugh"
    clips.mkdir(parents=True)
    (clips / "a.wav").write_bytes(sorted((corpus / "audio").glob("*laugh*.wav"))[0].read_bytes())
    out = tmp_path / "adapted.npz"
    code, _, err = run(capsys, "adapt", str(bank_file), str(tmp_path / "clips"), "-o", str(out),
                       "--relevance", relevance)
    assert code == 2
    one_line_error(err, "--relevance", "positive")
    assert not out.exists()


def test_the_detector_help_says_what_chooses_without_it() -> None:
    from nsa.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.choices and "replay" in a.choices).choices
    for command in ("replay", "live"):
        text = " ".join(sub[command].format_help().split())
        assert "else the default classifier" in text and "likelihoods choose" not in text, command


def test_loading_a_cached_default_bank_announces_no_training_time(monkeypatch, caplog) -> None:
    # every replay and live used to say "the first run trains it: about a minute and a half", cached or not
    import logging

    import nsa.hmm.train
    from nsa.cli import _live_bank

    cached = object()
    monkeypatch.setattr(nsa.hmm.train, "default_bank", lambda **kw: cached)  # trains nothing
    with caplog.at_level(logging.INFO, logger="nsa"):  # other tests set "nsa" to WARNING
        assert _live_bank(None) is cached
    said = " ".join(r.getMessage() for r in caplog.records)
    assert "default model bank" in said and "minute" not in said and "trains it" not in said


def test_the_replay_video_labels_each_event_over_its_own_span() -> None:
    # the video used to show the first event's action over the whole clip, silence and later events too
    from nsa.cli import replay_labels
    from sim.render import label_at

    events = [{"start_s": 2.0, "end_s": 4.0, "action": "laugh", "confidence": 0.9, "model": "P01_laugh",
               "animated": True},
              {"start_s": 5.0, "end_s": 6.0, "action": "other", "confidence": 0.4, "model": None, "animated": False},
              {"start_s": 7.0, "end_s": 9.5, "action": "yawn", "confidence": 0.7, "model": "P02_yawn", "animated": True}]
    labels = replay_labels({"action": "laugh", "confidence": 0.9, "model": "P01_laugh", "events": events}, 10.0)
    said = {t: getattr(label_at(labels, t), "action", None) for t in (1.0, 3.0, 5.5, 8.0, 9.8)}
    assert said == {1.0: None, 3.0: "laugh", 5.5: None, 8.0: "yawn", 9.8: None}


def test_the_replay_view_shows_each_event_at_its_own_time(tmp_path) -> None:
    # --view used to log one state at 0 s, the first event's, for the whole clip
    pytest.importorskip("rerun", reason="rerun-sdk is not installed (pip install 'nsa[view]')")
    import pyarrow as pa
    from rerun.chunk import RrdReader

    from nsa.app.view import SessionView
    from nsa.cli import view_replay_events

    events = [{"start_s": 2.0, "end_s": 4.0, "action": "laugh", "confidence": 0.9, "model": "P01_laugh"},
              {"start_s": 7.0, "end_s": 9.5, "action": "other", "confidence": 0.4, "model": None}]
    view = SessionView(str(tmp_path / "r.rrd"), ["jaw"])
    view_replay_events(view, events)
    view.close()
    times: dict[str, list[float]] = {}
    for chunk in RrdReader(tmp_path / "r.rrd").stream():
        rb = chunk.to_record_batch()
        if "session_time" in rb.schema.names:
            times.setdefault(chunk.entity_path, []).extend(
                t / 1e9 for t in rb.column("session_time").cast(pa.int64()).to_pylist())
    active = sorted(times["/events/active"])
    assert active == [2.0, 4.0, 7.0, 9.5], times


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupted_replay_exits_128_plus_the_signal(tmp_path, bank_file, corpus, sig, code) -> None:
    clip = sorted((corpus / "audio").glob("*.wav"))[0]
    proc = subprocess.Popen([sys.executable, "-m", "nsa.cli", "replay", str(clip), "--backend", "mock",
                             "--model", str(bank_file), "--out", str(tmp_path / "out")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # wait until playback runs (paced: the clip lasts seconds), then signal
        deadline = time.monotonic() + 240
        said: list[str] = []
        while not said or "playing" not in said[-1]:
            said.append(proc.stderr.readline())
            if (not said[-1] and proc.poll() is not None) or time.monotonic() > deadline:
                break
        # A child that ended before playing (an error at start) is reported with its own stderr, not as
        # os.kill's ProcessLookupError on a reaped pid (which a new process may already reuse): send_signal
        # signals only a child not yet reaped.
        assert "playing" in said[-1], f"no playback to interrupt (exit {proc.poll()}): " + "".join(said)[-2000:]
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, err[-2000:]
    assert "Traceback" not in err
