"""Replay's opt-in compensation (``synthesize_event(..., compensation=)``, ``nsa.hmm.compensate``):
it changes only the synthesis after the choice, records what it chose, and when no compensation
wins the output is the uncompensated one bit for bit."""

from __future__ import annotations

import numpy as np

from nsa.hmm.compensate import Compensation
from nsa.live.choose import choose_model
from nsa.live.replay import DEFAULT_BLEND, synthesize_event


def _own_take(bank, name: str) -> np.ndarray:
    """The first training take of a model: its own exemplars, so no compensation can explain it better."""
    m = bank.model(name)
    return np.asarray(m.train_audio_[: int(m.lengths_[0])], dtype=float)


def test_no_compensation_chosen_is_bit_identical(tiny_bank) -> None:
    name = sorted(n for n, e in tiny_bank.entries.items() if e.action == "laugh")[0]
    A = _own_take(tiny_bank, name)
    choice = choose_model(tiny_bank, A)
    plain_frames, plain, used0 = synthesize_event(tiny_bank, A, choice, DEFAULT_BLEND)
    frames, X, used = synthesize_event(tiny_bank, A, choice, DEFAULT_BLEND, Compensation.parse("reverb+noise"))
    assert used["compensation"]["condition"] == {"rt60_s": 0.0, "noise_db": None}
    assert len(used["compensation"]["candidates"]) == 4 * 5
    np.testing.assert_array_equal(X, plain)
    np.testing.assert_array_equal(frames.markers, plain_frames.markers)
    assert "compensation" not in used0                      # off: the record is as before
    assert used["models"] == used0["models"] and used["model"] == used0["model"]


def test_compensation_changes_the_face_not_the_choice(tiny_bank, corpus_clips) -> None:
    """A reverberated clip: the action, the models and their weights are those chosen without
    compensation; the chosen room is recorded and changes the face."""
    from scipy.signal import fftconvolve

    rng = np.random.default_rng(7)
    print("[seed] room impulse response: 7")
    t = np.arange(int(0.8 * tiny_bank.sr)) / tiny_bank.sr
    h = rng.normal(size=len(t)) * np.exp(-3.0 * np.log(10.0) * t / 0.8)
    h[0] = 2.0
    x = corpus_clips["laugh"]
    wet = fftconvolve(x, h / np.sqrt(np.sum(h * h)))[: len(x)]
    A = tiny_bank.audio_features(wet)
    choice = choose_model(tiny_bank, A)
    _, plain, used0 = synthesize_event(tiny_bank, A, choice, DEFAULT_BLEND)
    _, X, used = synthesize_event(tiny_bank, A, choice, DEFAULT_BLEND, Compensation())
    print("chosen:", used["compensation"]["condition"])
    assert used["models"] == used0["models"]
    assert used["compensation"]["condition"]["rt60_s"] > 0
    assert not np.array_equal(X, plain)


def test_replay_command_compensate_option(tiny_bank_dir, corpus_clips, tmp_path) -> None:
    """``nsa replay --compensate reverb --json``: each animated event records the condition chosen;
    without it the events have no ``compensation`` key (the JSON is as before); a kind it does not
    know is a usage error without a traceback."""
    import json
    import subprocess
    import sys

    from nsa.io.audio import save_audio

    clip = save_audio(tmp_path / "laugh.wav", np.concatenate([np.zeros(24000), corpus_clips["laugh"]]), 48000)

    def run(*extra: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "nsa.cli", "replay", str(clip), "--backend", "mock",
                               "--fast", "--model", str(tiny_bank_dir), "--out", str(tmp_path / "out"),
                               "--json", *extra], capture_output=True, text=True, timeout=180)

    on = run("--compensate", "reverb")
    assert on.returncode == 0, on.stderr
    events = [e for e in json.loads(on.stdout)["events"] if e["animated"]]
    assert events and all(set(e["compensation"]["condition"]) == {"rt60_s", "noise_db"} for e in events)
    off = run()
    assert off.returncode == 0, off.stderr
    assert all("compensation" not in e for e in json.loads(off.stdout)["events"])
    bad = run("--compensate", "echo")
    assert bad.returncode == 2 and "--compensate" in bad.stderr and "Traceback" not in bad.stderr


def test_synth_command_compensate_option(tiny_bank_dir, corpus_clips, tmp_path, capsys) -> None:
    """``nsa synth --compensate reverb`` per event records each animated event's condition; with
    the whole clip it is refused in one line (the condition is chosen per event)."""
    import json

    from nsa.cli import main
    from nsa.io.audio import save_audio

    wav = save_audio(tmp_path / "laugh.wav", np.concatenate([np.zeros(24000), corpus_clips["laugh"]]), 48000)
    assert main(["-q", "synth", str(tiny_bank_dir), str(wav), "-o", str(tmp_path / "m.c3d"), "--no-profile",
                 "--compensate", "reverb", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    animated = [e for e in s["events"] if e["animated"]]
    assert s["segmentation"] == "events" and animated
    assert all(set(e["compensation"]["condition"]) == {"rt60_s", "noise_db"} for e in animated)
    assert main(["synth", str(tiny_bank_dir), str(wav), "-o", str(tmp_path / "x.c3d"), "--no-profile",
                 "--whole-clip", "--compensate", "reverb"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--compensate" in err


def test_blind_compensation_reads_the_whole_recording(tiny_bank, corpus_clips) -> None:
    """A blind compensation estimates the room and noise once from the whole recording: two events
    of one reverberated clip get the same estimates and condition, the event's own frames alone
    may give others; a recording the gate calls dry is the uncompensated synthesis bit for bit."""
    from scipy.signal import fftconvolve

    from nsa.hmm.compensate import blind_gate

    rng = np.random.default_rng(8)
    print("[seed] room impulse response: 8")
    t = np.arange(int(1.0 * tiny_bank.sr)) / tiny_bank.sr
    h = rng.normal(size=len(t)) * np.exp(-3.0 * np.log(10.0) * t / 1.0)
    h[0] = 2.0
    x = np.concatenate([corpus_clips["laugh"], corpus_clips["cry"]])
    A = tiny_bank.audio_features(fftconvolve(x, h / np.sqrt(np.sum(h * h)))[: len(x)])
    gate = blind_gate([tiny_bank.model(n) for n in tiny_bank.names], tiny_bank.features, tiny_bank.fps)
    whole, est = gate.condition(A, tiny_bank.features, tiny_bank.fps)
    print("gate:", gate, "recording:", whole, est)
    assert whole.rt60 > 0
    blind = Compensation.parse("blind")
    half = len(A) // 2
    used = [synthesize_event(tiny_bank, Ae, choose_model(tiny_bank, Ae), DEFAULT_BLEND, blind, recording=A)[2]
            for Ae in (A[:half], A[half:])]
    assert [u["compensation"] for u in used] == [{"blind": est, "condition": whole.to_dict()}] * 2
    name = sorted(n for n, e in tiny_bank.entries.items() if e.action == "laugh")[0]
    dry = _own_take(tiny_bank, name)
    assert gate.condition(dry, tiny_bank.features, tiny_bank.fps)[0].clean  # a take of the null itself
    choice = choose_model(tiny_bank, dry)
    _, plain, _ = synthesize_event(tiny_bank, dry, choice, DEFAULT_BLEND)
    _, X, _ = synthesize_event(tiny_bank, dry, choice, DEFAULT_BLEND, blind)
    np.testing.assert_array_equal(X, plain)
