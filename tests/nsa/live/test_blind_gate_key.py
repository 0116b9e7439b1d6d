"""``nsa.hmm.compensate.blind_gate``'s per-process cache (replay asks it once per event): the same
models loaded again get the same gate, other training takes, take lengths, null or front end another,
and a call after the first does not hash the training frames again (``held_array_sha256``)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from nsa.hmm import compensate
from nsa.io import arrayfile


@pytest.fixture
def gates(monkeypatch: pytest.MonkeyPatch) -> list[tuple]:
    """``BlindGate.of_models`` replaced by a record of its calls (its own tests are in
    tests/nsa/hmm/test_compensate.py); the process's gates emptied first."""
    made: list[tuple] = []

    def of_models(models, cfg, fps, null=None):
        made.append((len(models), fps))
        return object()

    monkeypatch.setattr(compensate, "_GATES", {})
    monkeypatch.setattr(compensate.BlindGate, "of_models", staticmethod(of_models))
    return made


def _models(bank):
    return [bank.model(n) for n in bank.names]


def test_same_models_same_gate_other_takes_null_or_rate_another(tiny_bank, tmp_path, gates) -> None:
    from nsa.hmm.bank import Bank

    first = compensate.blind_gate(_models(tiny_bank), tiny_bank.features, tiny_bank.fps)
    tiny_bank.save(tmp_path / "b")
    again = Bank.load(tmp_path / "b")
    assert compensate.blind_gate(_models(again), again.features, again.fps) is first
    assert len(gates) == 1
    takes = copy.deepcopy(tiny_bank)
    m = takes.model(takes.names[0])
    m.train_audio_ = m.train_audio_ + 1e-3
    split = copy.deepcopy(tiny_bank)
    s = split.model(split.names[0])
    s.lengths_ = np.concatenate([[1], np.asarray(s.lengths_)[:-1], [np.asarray(s.lengths_)[-1] - 1]])
    others = [compensate.blind_gate(_models(takes), takes.features, takes.fps),
              compensate.blind_gate(_models(split), split.features, split.fps),
              compensate.blind_gate(_models(tiny_bank), tiny_bank.features, tiny_bank.fps / 2),
              compensate.blind_gate(_models(tiny_bank), tiny_bank.features, tiny_bank.fps,
                                    [np.zeros((5, 3))])]
    assert len({id(g) for g in [first, *others]}) == 5 and len(gates) == 5


def test_a_second_call_does_not_hash_the_training_frames_again(tiny_bank, gates, monkeypatch) -> None:
    sizes: list[int] = []
    real = arrayfile.array_sha256

    def counted(a: np.ndarray) -> str:
        sizes.append(np.asarray(a).size)
        return real(a)

    monkeypatch.setattr(arrayfile, "array_sha256", counted)
    monkeypatch.setattr(compensate, "array_sha256", counted)
    bank = copy.deepcopy(tiny_bank)  # arrays no earlier test has hashed
    frames = {bank.model(n).train_audio_.size for n in bank.names}
    first = compensate.blind_gate(_models(bank), bank.features, bank.fps)
    assert frames <= set(sizes)
    sizes.clear()
    assert compensate.blind_gate(_models(bank), bank.features, bank.fps) is first
    assert not frames & set(sizes), "the training frames were hashed again"
    assert sizes, "the take lengths are hashed on every call"
