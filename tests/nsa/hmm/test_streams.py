"""Passenger streams: head pose and full-resolution markers ride with the training frames,
survive the model file, and come back out of offline and fixed-lag synthesis."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from nsa.dataset import Dataset
from nsa.errors import InputError
from nsa.hmm.avhmm import AVHMM
from nsa.hmm.bank import Bank
from nsa.hmm.synth import FixedLagSynthesizer, Synthesizer, plus_options
from nsa.hmm.takes import prepare_takes
from nsa.markers import EXPRESSIVE_GROUPS, indices


@pytest.fixture(scope="module")
def prepared(small_corpus, small_bank):
    ds = Dataset.load(small_corpus)
    return prepare_takes(ds.load_takes(), small_bank.preprocessor, small_bank.features)


def test_bank_models_carry_head_and_markers_through_the_file(tmp_path, small_bank, prepared):
    name = small_bank.names[0]
    m = small_bank.model(name)
    assert m.train_head_.shape == (len(m.train_visual_), 6)
    assert m.train_markers_.shape == (len(m.train_visual_), 90)
    loaded = Bank.load(small_bank.save(tmp_path / "b")).model(name)
    np.testing.assert_array_equal(loaded.train_head_, m.train_head_)
    np.testing.assert_array_equal(loaded.train_markers_, m.train_markers_)


def test_stream_shapes_are_checked(prepared):
    t = prepared[0]
    with pytest.raises(InputError, match="frame for frame"):
        AVHMM(n_states=2, n_iter=2, n_restarts=1).fit([t.V], [t.A], head=[t.head[:-1]])


def test_synthesis_returns_the_head_and_the_detail_pca_drops(small_bank, prepared):
    """On a training take (its own frames are candidates) the synthesised head pose follows the
    take's, and rendering the chosen frames' own markers keeps the brows and lids closer than
    their 95 % PCA reconstruction does."""
    t = next(p for p in prepared if p.action == "laugh")
    name = f"{t.performer}_{t.action}"
    opts = dataclasses.replace(plus_options(), gv=False)
    frames = small_bank.synthesizer(name, opts).synthesize_frames(t.A)
    assert frames.head is not None and frames.head.shape == (len(t.A), 6)
    assert np.corrcoef(frames.head[:, 0], t.head[:, 0])[0, 1] > 0.8  # pitch: the laugh's throw back
    pca_only = small_bank.synthesizer(name, dataclasses.replace(opts, detail=False)).synthesize(t.A)
    upper = indices(EXPRESSIVE_GROUPS["brows"] + EXPRESSIVE_GROUPS["lids"])
    err = lambda X: np.sqrt(((X[:, upper] - t.X[:, upper]) ** 2).sum(-1).mean())  # noqa: E731
    assert err(frames.markers) < 0.95 * err(pca_only)
    # fixed lag returns the same head stream frame by frame
    fl = FixedLagSynthesizer(small_bank.model(name), small_bank.preprocessor, lag=len(t.A) + 10,
                             options=opts)
    heads = [f.head[0] for a in t.A if (f := fl.push_frame(a)) is not None]
    online = np.vstack(heads + [fl.flush_frames().head]) if heads else fl.flush_frames().head
    np.testing.assert_allclose(online, frames.head, atol=1e-9)


def test_gv_brings_group_variance_up_to_the_training_takes(small_bank, prepared):
    from nsa.hmm.gv import group_variance

    t = prepared[1]
    name = f"{t.performer}_{t.action}"
    syn = Synthesizer(small_bank.model(name), small_bank.preprocessor, plus_options())
    plain = Synthesizer(small_bank.model(name), small_bank.preprocessor,
                        dataclasses.replace(plus_options(), gv=False))
    target = syn.gv_target()
    with_gv, without = group_variance(syn.synthesize(t.A)), group_variance(plain.synthesize(t.A))
    for g in EXPRESSIVE_GROUPS:
        assert with_gv[g] >= without[g] * 0.98  # low-passed: never much below
        if without[g] < 0.8 * target[g]:
            assert with_gv[g] > without[g]
