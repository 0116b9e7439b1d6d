"""Replay blends an action's near-tied models (``nsa.live.choose.blend``,
``nsa.live.replay.synthesize_event``): the weights are a distribution that moves continuously
with the scores, a clear winner is the single-model synthesis, two tied models give a face
between theirs, and the JSON lists the models blended."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.hmm.synth import combine_frames, options_for
from nsa.live.choose import Choice, blend
from nsa.live.replay import DEFAULT_BLEND, SINGLE_MODEL, synthesize_clip, synthesize_event
from nsa.research.evaluate import rms_mm


@settings(max_examples=200, deadline=None)
@given(ll=st.lists(st.floats(-50, 5, allow_nan=False), min_size=1, max_size=8),
       temperature=st.floats(0.01, 10.0), top_k=st.integers(1, 6), min_weight=st.floats(0.0, 0.6))
def test_blend_weights_are_a_distribution_over_the_best_models(ll, temperature, top_k, min_weight) -> None:
    ranked = [(f"m{i}", v) for i, v in enumerate(sorted(ll, reverse=True))]
    w = blend(ranked, temperature, top_k, min_weight)
    names, weights = [n for n, _ in w], np.array([x for _, x in w])
    assert names[0] == "m0" and 1 <= len(w) <= top_k
    assert names == [n for n, _ in ranked[:len(w)]]            # the best ones, best first
    assert abs(weights.sum() - 1.0) < 1e-12 and np.all(weights > 0)
    assert np.all(np.diff(weights) <= 1e-15)                   # a better score never weighs less
    assert np.all(weights[1:] >= min_weight)


def test_blend_moves_smoothly_where_the_best_model_flips() -> None:
    """Model B's score passes A's in steps of 0.01 nats per frame: the argmax flips from A to B
    at once, the blend's weight of A moves by less than 0.01 per step (T = 0.5)."""
    weight_a = []
    for d in np.arange(-0.3, 0.301, 0.01):
        ranked = sorted([("A", 0.0), ("B", float(d)), ("C", -5.0)], key=lambda r: -r[1])
        weight_a.append(dict(blend(ranked, 0.5, 3, 0.05)).get("A", 0.0))
    steps = np.abs(np.diff(weight_a))
    print("largest step of A's weight", steps.max().round(4))
    assert weight_a[0] > 0.6 and weight_a[-1] < 0.4 and steps.max() < 0.01


def test_blend_rejects_bad_settings() -> None:
    with pytest.raises(ValueError, match="temperature"):
        blend([("a", 0.0)], 0.0, 3)
    with pytest.raises(ValueError, match="top_k"):
        blend([("a", 0.0)], 1.0, 0)
    assert blend([], 1.0, 3) == []


@pytest.fixture(scope="module")
def laugh(tiny_bank, corpus_clips) -> tuple[np.ndarray, list[str]]:
    """A laugh's features and the tiny bank's two laugh models."""
    A = tiny_bank.audio_features(corpus_clips["laugh"])
    return A, sorted(n for n, e in tiny_bank.entries.items() if e.action == "laugh")


def _choice(ranked: list[tuple[str, float]]) -> Choice:
    return Choice("laugh", ranked[0][0], 1.0, {"laugh": 1.0}, tuple(ranked))


def test_a_clear_winner_is_the_single_model_synthesis(tiny_bank, laugh) -> None:
    A, (a, b) = laugh
    frames, X, used = synthesize_event(tiny_bank, A, _choice([(a, -20.0), (b, -25.0)]), DEFAULT_BLEND)
    assert used["models"] == [{"name": a, "weight": 1.0}] and used["model"] == a
    single = tiny_bank.synthesizer(a, options_for("avhmm+"))
    np.testing.assert_array_equal(X, single.synthesize(A))      # the path before the blend
    _, X1, _ = synthesize_event(tiny_bank, A, _choice([(a, -20.0), (b, -20.1)]), SINGLE_MODEL)
    np.testing.assert_array_equal(X1, X)


def test_two_tied_models_give_a_face_between_theirs(tiny_bank, laugh) -> None:
    """Without GV the blend is exactly the weighted mean of the two models' faces; with the
    shipped GV (once, on the blend) the face still moves monotonically from B's to A's as A's
    weight grows, and the tie sits strictly between them."""
    A, (a, b) = laugh
    shipped = options_for("avhmm+")
    no_gv = replace(shipped, gv=False)
    sa, sb = (tiny_bank.synthesizer(n, no_gv) for n in (a, b))
    XA, XB = sa.synthesize_frames(A).markers, sb.synthesize_frames(A).markers
    assert rms_mm(XA, XB) > 0.1                                 # two different faces
    mixed = combine_frames([sa, sb], A, [0.3, 0.7]).markers
    np.testing.assert_allclose(mixed, 0.3 * XA + 0.7 * XB, atol=1e-9)

    ga, gb = (tiny_bank.synthesizer(n, shipped) for n in (a, b))
    YA, YB = ga.synthesize_frames(A).markers, gb.synthesize_frames(A).markers
    to_a = [rms_mm(combine_frames([ga, gb], A, [w, 1 - w]).markers, YA) for w in (1e-6, 0.25, 0.5, 0.75)]
    print("RMS to A's face as A's weight grows", np.round(to_a, 3), "A-B", round(rms_mm(YA, YB), 3))
    assert np.all(np.diff(to_a) < 0)
    tie, _, used = synthesize_event(tiny_bank, A, _choice([(a, -20.0), (b, -20.0)]), DEFAULT_BLEND)
    assert [m["weight"] for m in used["models"]] == [0.5, 0.5]
    d = rms_mm(YA, YB)
    assert rms_mm(tie.markers, YA) < d and rms_mm(tie.markers, YB) < d


def test_replay_json_lists_the_models_blended(tiny_bank, corpus_clips) -> None:
    sig = np.concatenate([np.zeros(24000), corpus_clips["laugh"], np.zeros(24000)])
    _, info = synthesize_clip(tiny_bank, sig)
    assert info["blend"] == {"temperature": DEFAULT_BLEND.temperature, "top_k": DEFAULT_BLEND.top_k,
                             "min_weight": DEFAULT_BLEND.min_weight}
    animated = [e for e in info["events"] if e["animated"]]
    assert animated and info["models"] == animated[0]["models"]
    for ev in info["events"]:
        if not ev["animated"]:
            assert ev["models"] == [] and ev["model"] is None
            continue
        models = ev["models"]
        assert models[0]["name"] == ev["model"] and 1 <= len(models) <= DEFAULT_BLEND.top_k
        assert abs(sum(m["weight"] for m in models) - 1) < 1e-12
        assert all(tiny_bank.entries[m["name"]].action == ev["action"] for m in models)


def test_replay_command_blend_option(tiny_bank_dir, corpus_clips, tmp_path) -> None:
    """``nsa replay --blend 1`` animates every event with one model (the path before the blend),
    the default with up to ``DEFAULT_BLEND.top_k``; ``--blend 0`` is a usage error in one line."""
    import json
    import subprocess
    import sys

    from nsa.cli import build_parser
    from nsa.io.audio import save_audio

    clip = save_audio(tmp_path / "laugh.wav", np.concatenate([np.zeros(24000), corpus_clips["laugh"]]), 48000)

    def run(*extra: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "nsa.cli", "replay", str(clip), "--backend", "mock",
                               "--fast", "--model", str(tiny_bank_dir), "--out", str(tmp_path / "out"),
                               "--json", *extra], capture_output=True, text=True, timeout=180)

    one = run("--blend", "1")
    assert one.returncode == 0, one.stderr
    s = json.loads(one.stdout)
    assert s["blend"]["top_k"] == 1 and s["events"]
    assert all(len(e["models"]) == 1 for e in s["events"] if e["animated"])
    bad = run("--blend", "0")
    assert bad.returncode == 2 and "--blend" in bad.stderr and "Traceback" not in bad.stderr
    replay_help = build_parser()._subparsers._group_actions[0].choices["replay"].format_help()
    assert f"default {DEFAULT_BLEND.top_k};" in " ".join(replay_help.split())
