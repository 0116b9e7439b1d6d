"""What avhmm+ is for, on a small real (synthetic-performer) corpus: held-out takes synthesised
from audio alone beat the baselines fitted on the same takes (error ordering), move as much as the
data do (GV ratio per marker group within 0.8-1.2), and the top-n combination keeps that motion."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.hmm import gv
from nsa.hmm.synth import Synthesizer, combine_frames, plus_options
from nsa.markers import EXPRESSIVE_GROUPS


@pytest.fixture(scope="module")
def t1(small_corpus):
    """T1 on the small corpus: person x action models (K = 4) on the first take of each cell,
    the other takes held out."""
    from nsa.dataset import Dataset
    from nsa.hmm.takes import features_config, prepare_takes
    from nsa.hmm.train import fit_models, fit_preprocessor, hmm_params
    from nsa.research.evaluate import half_split

    raw = Dataset.load(small_corpus).load_takes()
    ids = {t.take_id for t in half_split(raw, {t.take_id: t.record.take for t in raw})[0]}
    prep = fit_preprocessor([t for t in raw if t.take_id in ids])
    takes = prepare_takes(raw, prep, features_config())
    train = [t for t in takes if t.take_id in ids]
    test = [t for t in takes if t.take_id not in ids]
    print("[seed] T1 models: random_state 0")
    entries = fit_models(train, "person-action",
                         hmm_params({"random_state": 0, "n_states": 4, "n_restarts": 1, "n_iter": 15}), 1)
    return prep, train, test, {(e.person, e.action): e.model for e in entries}


def test_avhmm_plus_beats_knn_ridge_and_the_mean_face(t1) -> None:
    from nsa.research.baselines import KnnRegressor, MeanFace, RidgeRegressor
    from nsa.research.evaluate import rms_mm

    prep, train, test, models = t1
    err: dict[str, list[float]] = {}
    for t in test:
        cell = [u for u in train if (u.performer, u.action) == (t.performer, t.action)]
        V, A = [u.V for u in cell], [u.A for u in cell]
        for name, b in (("knn", KnnRegressor()), ("ridge", RidgeRegressor()), ("mean_face", MeanFace())):
            err.setdefault(name, []).append(rms_mm(prep.inverse(b.fit(V, A).predict(t.A)), t.X))
        X = Synthesizer(models[(t.performer, t.action)], prep, plus_options()).synthesize_frames(t.A).markers
        err.setdefault("avhmm+", []).append(rms_mm(X, t.X))
    mean = {k: float(np.mean(v)) for k, v in err.items()}
    print("[T1 small corpus] mean RMS mm", {k: round(v, 3) for k, v in mean.items()})
    for base in ("knn", "ridge", "mean_face"):
        assert mean["avhmm+"] < mean[base], (base, mean)


def test_avhmm_plus_moves_as_much_as_the_data_per_marker_group(t1) -> None:
    """GV ratio (synthesised / true variance over the take), mean over the held-out takes."""
    prep, _, test, models = t1
    ratios = []
    for t in test:
        X = Synthesizer(models[(t.performer, t.action)], prep, plus_options()).synthesize_frames(t.A).markers
        got, truth = gv.group_variance(X), gv.group_variance(t.X)
        ratios.append([got[g] / truth[g] for g in EXPRESSIVE_GROUPS])
    mean = dict(zip(EXPRESSIVE_GROUPS, np.mean(ratios, 0).round(3)))
    print("[T1 small corpus] GV ratio per group", mean)
    assert all(0.8 <= r <= 1.2 for r in mean.values()), mean


def test_top_n_combination_applies_gv_once_to_the_average(t1) -> None:
    """Both performers' models of one action on a held-out take: GV on the average keeps more
    motion in every group than averaging each model's GV-compensated output (which shrinks it
    again), and one model alone is its own synthesis."""
    prep, _, test, models = t1
    take = test[0]
    synths = [Synthesizer(m, prep, plus_options()) for (p, a), m in sorted(models.items())
              if a == take.action]
    assert len(synths) == 2
    out = combine_frames(synths, take.A)
    assert out.markers.shape == take.X.shape and out.head is not None and out.head.shape == (len(take.A), 6)
    naive = np.mean([s.synthesize_frames(take.A).markers for s in synths], 0)
    got, shrunk = gv.group_variance(out.markers), gv.group_variance(naive)
    assert all(got[g] > shrunk[g] for g in EXPRESSIVE_GROUPS), (got, shrunk)
    single = combine_frames(synths[:1], take.A)
    assert np.allclose(single.markers, synths[0].synthesize_frames(take.A).markers)


def test_reduced_audio_context_generalises_to_a_voice_it_was_not_trained_on(t1) -> None:
    """Unknown voices (T3's question, on the small corpus): each held-out take synthesised by the
    other performer's model of its action. The shipped reduced audio context (the leading
    principal directions of the neighbourhoods, docs/results/avhmm_plus_t3.md) does better than
    the full 221-number one, and than ridge fitted on that performer's takes. (kNN and even the
    mean face win here: one training take of one other voice per cell says little about a new
    voice; the 8-performer corpus's T3 is where avhmm+ is measured against them.)"""
    from dataclasses import replace

    from nsa.research.baselines import RidgeRegressor
    from nsa.research.evaluate import rms_mm

    prep, train, test, models = t1
    shipped = plus_options()
    assert shipped.context_dims > 0
    err: dict[str, list[float]] = {}
    for t in test:
        other = [(p, a) for (p, a) in models if a == t.action and p != t.performer]
        cell = [u for u in train if (u.performer, u.action) in other]
        V, A = [u.V for u in cell], [u.A for u in cell]
        err.setdefault("ridge", []).append(rms_mm(prep.inverse(RidgeRegressor().fit(V, A).predict(t.A)), t.X))
        for name, o in (("avhmm+", shipped), ("full context", replace(shipped, context_dims=0))):
            X = combine_frames([Synthesizer(models[k], prep, o) for k in other], t.A).markers
            err.setdefault(name, []).append(rms_mm(X, t.X))
    mean = {k: float(np.mean(v)) for k, v in err.items()}
    print("[unknown voice, small corpus] mean RMS mm", {k: round(v, 3) for k, v in mean.items()})
    assert mean["avhmm+"] < min(mean["full context"], mean["ridge"]), mean
