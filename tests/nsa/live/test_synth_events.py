"""``nsa synth`` per event (issue 9, item 5): a clip of several nonverbal sounds becomes one event
per sound, each with its own action, model and confidence, the face resting at the bank's neutral
between them, exactly what replay synthesises; the paper's whole-clip path stays one flag away."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nsa.cli import main
from nsa.io.audio import save_audio
from nsa.io.mocap import read_c3d
from nsa.live.pipeline import bank_neutral_face
from nsa.live.streams import mixed_stream

SR = 48000
SEED = 12345
KEYS = {"start_s", "end_s", "action", "confidence", "animated", "model", "ood_fraction"}


@pytest.fixture(scope="module")
def stream(corpus_clips, tmp_path_factory):
    print(f"[seed] test_synth_events stream: {SEED}")
    rng = np.random.default_rng(SEED)
    clips = [(a, corpus_clips[a]) for a in ("laugh", "sneeze", "yawn") if a in corpus_clips]
    sig, placed = mixed_stream(clips, SR, rng, total_s=16.0, speech_fraction=0.0, gap_s=(1.5, 2.5))
    return save_audio(tmp_path_factory.mktemp("synth") / "three.wav", sig, SR), placed


def _synth(capsys, *argv: str) -> dict:
    assert main(["-q", "synth", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)   # strict JSON: no NaN anywhere


def test_synth_gives_one_event_per_sound_and_rests_between(tiny_bank, tiny_bank_dir, stream, tmp_path,
                                                         capsys) -> None:
    wav, placed = stream
    out = tmp_path / "m.c3d"
    s = _synth(capsys, str(tiny_bank_dir), str(wav), "-o", str(out))
    events = s["events"]
    print([(round(e["start_s"], 2), e["action"], round(e["confidence"], 2)) for e in events],
          [(round(p.start_s, 2), p.label) for p in placed])
    assert s["segmentation"] == "events" and s["margin"] is None
    assert len(events) == len(placed)
    for ev, p in zip(events, placed):
        # the event covers its sound (a yawn's quiet inspiration can start it before the loud part)
        assert KEYS <= set(ev) and ev["start_s"] < p.end_s and ev["end_s"] > p.start_s
        assert abs(ev["start_s"] - p.start_s) < 1.0
        if ev["animated"]:
            assert tiny_bank.entries[ev["model"]].action == ev["action"]
    first = next(e for e in events if e["animated"])
    assert (s["action"], s["model"], s["confidence"]) == (first["action"], first["model"], first["confidence"])
    motion = read_c3d(out)
    assert motion.points.shape == (s["frames"], 30, 3) and np.isfinite(motion.points).all()
    # between the first two events the face rests at the bank's neutral face
    a, b = int((events[0]["end_s"] + 0.3) * 60), int((events[1]["start_s"] - 0.1) * 60)
    neutral = bank_neutral_face(tiny_bank)
    np.testing.assert_allclose(motion.points[a:b], np.broadcast_to(neutral, motion.points[a:b].shape), atol=1e-3)
    # and the events move the face: it is not the neutral throughout
    assert np.abs(motion.points - neutral).max() > 1.0


def test_whole_clip_is_the_papers_path(tiny_bank, tiny_bank_dir, stream, tmp_path, capsys) -> None:
    wav, _ = stream
    whole = _synth(capsys, str(tiny_bank_dir), str(wav), "-o", str(tmp_path / "w.c3d"), "--whole-clip")
    assert whole["segmentation"] == "whole_clip" and "events" not in whole
    assert whole["model"] in tiny_bank.entries and np.isfinite(whole["margin"])
    name = next(iter(tiny_bank.entries))
    named = _synth(capsys, str(tiny_bank_dir), str(wav), "-o", str(tmp_path / "n.c3d"), "--model-name", name)
    assert named["segmentation"] == "whole_clip:model_name" and named["model"] == name and named["margin"] is None
    paper = _synth(capsys, str(tiny_bank_dir), str(wav), "-o", str(tmp_path / "p.c3d"), "--method", "avhmm")
    assert paper["segmentation"] == "whole_clip:method"


def test_a_detector_with_the_whole_clip_is_refused_in_one_line(tiny_bank_dir, stream, tmp_path, capsys) -> None:
    wav, _ = stream
    assert main(["synth", str(tiny_bank_dir), str(wav), "-o", str(tmp_path / "x.c3d"), "--whole-clip",
                 "--detector", str(tmp_path / "none.npz")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--detector" in err


def test_synth_default_is_the_default_bank_as_replay_takes_it(stream, tmp_path, capsys) -> None:
    """MODEL ``default`` (a new user has no bank file after ``make demo``; ``nsa adapt`` already took
    the word): the cached default bank, its default classifier and its audio widened to the voice
    world, exactly as ``nsa replay`` without --model. Loads the default bank, classifier and widened
    bank the suite's other tests build (cached)."""
    from nsa.hmm.bank_classifier import default_classifier
    from nsa.hmm.train import default_bank
    from nsa.hmm.world_bank import world_adapted
    from nsa.io.audio import load_audio
    from nsa.live.config import LiveConfig
    from nsa.live.replay import synthesize_clip

    wav, placed = stream
    out = tmp_path / "d.c3d"
    s = _synth(capsys, "default", str(wav), "-o", str(out), "--no-profile")
    bank = default_bank()
    X, info = synthesize_clip(world_adapted(bank), load_audio(wav, bank.sr).samples, default_classifier(bank),
                              detect=dict(LiveConfig.load().detect))
    assert s["segmentation"] == "events" and len(s["events"]) == len(info["events"]) == len(placed)
    for got, want in zip(s["events"], info["events"]):
        assert (got["action"], got["model"], got["animated"]) == (want["action"], want["model"], want["animated"])
        assert got["start_s"] == pytest.approx(want["start_s"]) and got["ood_fraction"] == pytest.approx(want["ood_fraction"])
    np.testing.assert_allclose(read_c3d(out).points, X, atol=1e-3)


def test_live_link_layout_of_a_marker_bank_is_refused_in_one_line(tiny_bank_dir, stream, tmp_path, capsys) -> None:
    wav, _ = stream
    assert main(["synth", str(tiny_bank_dir), str(wav), "-o", str(tmp_path / "m.csv"), "--live-link"]) == 1
    err = capsys.readouterr().err.strip()
    assert "--live-link" in err and "markers" in err and "\n" not in err and not (tmp_path / "m.csv").exists()
