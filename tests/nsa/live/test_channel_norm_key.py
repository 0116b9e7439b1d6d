"""The channel rank's per-process cache key (``nsa.live.channel_rank.norm_key``) is the bank's
content: the same bank loaded again shares it, a bank adapted in place or trained on other takes
does not, and a call after the first does not hash the training frames again."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from nsa.io import arrayfile
from nsa.live import channel_rank
from nsa.live.channel_rank import norm_key


def test_the_same_bank_loaded_again_has_the_same_key(tiny_bank, tmp_path) -> None:
    from nsa.hmm.bank import Bank

    tiny_bank.save(tmp_path / "b")
    again = Bank.load(tmp_path / "b")
    assert again.model(again.names[0]) is not tiny_bank.model(tiny_bank.names[0])
    assert norm_key(again) == norm_key(tiny_bank)
    assert norm_key(copy.deepcopy(tiny_bank)) == norm_key(tiny_bank)


def test_a_bank_with_other_content_gets_another_key(tiny_bank) -> None:
    key = norm_key(tiny_bank)
    name = tiny_bank.names[0]

    in_place = copy.deepcopy(tiny_bank)  # an adaptation that edits the means where they are
    in_place.model(name).audio_means_[0, 1] += 0.25
    assert norm_key(in_place) != key
    covars = copy.deepcopy(tiny_bank)
    covars.model(name).audio_covars_[0] *= 1.1
    assert norm_key(covars) != key
    moves = copy.deepcopy(tiny_bank)
    moves.model(name).transmat_ = moves.model(name).transmat_[::-1].copy()
    assert norm_key(moves) != key
    takes = copy.deepcopy(tiny_bank)  # trained on other takes
    takes.model(name).train_audio_ = takes.model(name).train_audio_ + 1e-3
    assert norm_key(takes) != key
    owner = copy.deepcopy(tiny_bank)
    owner.entries[name].person = "P99"
    assert norm_key(owner) != key
    assert norm_key(tiny_bank) == key  # none of that touched the original


def test_a_second_call_does_not_hash_the_training_frames_again(tiny_bank, monkeypatch) -> None:
    sizes: list[int] = []
    real = channel_rank.array_sha256

    def counted(a: np.ndarray) -> str:
        sizes.append(np.asarray(a).size)
        return real(a)

    monkeypatch.setattr(channel_rank, "array_sha256", counted)
    monkeypatch.setattr(arrayfile, "array_sha256", counted)  # held_array_sha256's
    bank = copy.deepcopy(tiny_bank)  # arrays no earlier test has hashed
    frames = {bank.model(n).train_audio_.size for n in bank.names}
    first = norm_key(bank)
    assert frames <= set(sizes)
    sizes.clear()
    assert norm_key(bank) == first
    assert not frames & set(sizes), "the training frames were hashed again"
    assert sizes, "the emissions are hashed on every call"


def test_a_freed_arrays_digest_is_not_given_to_a_new_one() -> None:
    rng = np.random.default_rng(5)
    for _ in range(50):  # a new array often takes a freed one's id
        a = rng.normal(size=(40, 13))
        assert arrayfile.held_array_sha256(a) == arrayfile.array_sha256(a)
        del a
    assert all(ref() is not None for ref, _ in arrayfile._HELD_DIGESTS.values())  # freed: gone


@pytest.mark.parametrize("field", ["sr", "fps"])
def test_the_rates_are_in_the_key(tiny_bank, field) -> None:
    other = copy.deepcopy(tiny_bank)
    setattr(other, field, getattr(other, field) * 2)
    assert norm_key(other) != norm_key(tiny_bank)
