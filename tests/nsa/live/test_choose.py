"""Fusing the classifier with the bank (nsa.live.choose): weight 0 is the classifier alone, the
bank can overrule at weight 1, and the model chosen is the best-scoring one of the chosen action."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nsa.live.choose import bank_action_loglik, choose_model, fuse


def test_fuse_weight_zero_is_classifier_and_bank_can_overrule() -> None:
    classes = ["laugh", "sneeze", "other"]
    lp = np.log(np.array([0.6, 0.3, 0.1]))
    np.testing.assert_allclose(fuse(classes, lp, {"laugh": -100.0, "sneeze": -10.0}, 10, weight=0.0), lp)
    f = fuse(classes, lp, {"laugh": -100.0, "sneeze": -10.0}, 10, weight=1.0)
    assert np.argmax(f) == 1 and np.isclose(np.exp(f).sum(), 1.0)


@dataclass
class _Entry:
    action: str | None


class _Bank:
    """Only what choose_model reads: fixed scores per model, and each model's action."""

    def __init__(self, scores: dict[str, float], actions: dict[str, str | None]):
        self.scores, self.entries = scores, {n: _Entry(a) for n, a in actions.items()}

    def score(self, A: np.ndarray) -> dict[str, float]:
        return dict(self.scores)


def test_choose_model_takes_the_best_model_of_the_best_action() -> None:
    A = np.zeros((30, 13))
    bank = _Bank({"P1_laugh": -900.0, "P2_laugh": -880.0, "P1_yawn": -950.0, "P2_yawn": -700.0},
                 {"P1_laugh": "laugh", "P2_laugh": "laugh", "P1_yawn": "yawn", "P2_yawn": "yawn"})
    assert bank_action_loglik(bank, A) == {"laugh": -880.0, "yawn": -700.0}
    c = choose_model(bank, A)
    assert (c.action, c.model) == ("yawn", "P2_yawn")
    # per frame the yawn is 6 nats better: its posterior is the softmax of (-880, -700) / 30
    assert np.isclose(c.confidence, 1 / (1 + np.exp(-180 / 30)))
    assert np.isclose(sum(c.probs.values()), 1.0)


def test_a_per_person_bank_gives_its_best_model() -> None:
    bank = _Bank({"P1": -10.0, "P2": -5.0}, {"P1": None, "P2": None})
    c = choose_model(bank, np.zeros((5, 13)))
    assert (c.action, c.model, c.probs) == ("unknown", "P2", {})


def test_learned_fusion_is_never_below_the_better_expert(rng) -> None:
    """Two complementary experts on synthetic clips: the classifier tells laugh from cry but not
    sneeze from yawn, the bank the other way round. The bank temperature and weight learned on one
    half (``fit_fusion``) make the fused choice on the other half better than either alone; with a
    bank of pure noise the fused choice stays within 2 points of the classifier alone."""
    from nsa.live.choose import fit_fusion

    labels = ["laugh", "cry", "sneeze", "yawn"]
    n, frames = 400, 100
    y = rng.integers(0, 4, n)
    pair = y // 2                                        # 0: laugh/cry, 1: sneeze/yawn
    clf = rng.normal(0, 1.0, (n, 4))
    clf[np.arange(n), y] += np.where(pair == 0, 3.0, 0.0)
    clf[:, 2:] += np.where(pair == 1, 1.5, 0.0)[:, None]   # it knows the pair, not which of the two
    clf_lp = np.stack([np.log(np.exp(r - r.max()) / np.exp(r - r.max()).sum()) for r in clf])
    bank = rng.normal(0, 1.0, (n, 4)) * frames
    bank[np.arange(n), y] += np.where(pair == 1, 3.0, 0.0) * frames
    ll = [dict(zip(labels, row)) for row in bank]
    yl = np.array(labels)[y]
    fit, held = np.arange(n // 2), np.arange(n // 2, n)

    def acc(w: float, t: float, ll_: list) -> float:
        return float(np.mean([labels[int(np.argmax(fuse(labels, clf_lp[i], ll_[i], frames, w, t)))] == yl[i]
                              for i in held]))

    t, w = fit_fusion(clf_lp[fit], [ll[i] for i in fit], [frames] * len(fit), yl[fit], labels)
    alone = acc(0.0, t, ll)
    bank_alone = float(np.mean([max(labels, key=ll[i].__getitem__) == yl[i] for i in held]))
    fused = acc(w, t, ll)
    print(f"[fusion] T={t:.2f} w={w}: classifier {alone:.3f}, bank {bank_alone:.3f}, fused {fused:.3f}")
    assert w > 0 and fused >= max(alone, bank_alone) + 0.05
    noise = [dict(zip(labels, row)) for row in rng.normal(0, 1.0, (n, 4)) * frames]
    t0, w0 = fit_fusion(clf_lp[fit], [noise[i] for i in fit], [frames] * len(fit), yl[fit], labels)
    print(f"[fusion, noise bank] T={t0:.2f} w={w0}: fused {acc(w0, t0, noise):.3f}")
    assert acc(w0, t0, noise) >= alone - 0.02


def test_ranking_on_active_frames_ignores_what_fills_the_pauses(tiny_bank, corpus_clips, rng) -> None:
    """rank="active" (missing-data scoring): the pauses of an event, the frames under the front
    end's active threshold, do not vote for a performer. Whatever cepstra fill them (a noise's, a
    room tail's) the action's models rank exactly as before and the action is the one chosen on
    every frame; ranked on every frame, the same fill moves the scores. All frames active, the
    masked likelihood is the forward likelihood itself."""
    import pytest

    from nsa.live.choose import active_frames, masked_loglik

    A = tiny_bank.audio_features(corpus_clips["laugh"])
    mask = active_frames(A, tiny_bank)
    assert mask is not None and 3 <= mask.sum() < len(A)
    name = tiny_bank.names[0]
    assert np.isclose(masked_loglik(tiny_bank, name, A, np.ones(len(A), bool)),
                      tiny_bank.score(A, [name])[name], rtol=1e-12)
    base_active = choose_model(tiny_bank, A, rank="active")
    base_all = choose_model(tiny_bank, A, rank="all")
    assert base_active.action == base_all.action
    same_action = 0
    for _ in range(5):
        B = A.copy()
        B[~mask, 1:] = rng.normal(0, 3 * A[:, 1:].std(0), (int((~mask).sum()), A.shape[1] - 1))
        assert np.array_equal(active_frames(B, tiny_bank), mask)
        c = choose_model(tiny_bank, B, rank="active")
        if c.action != base_active.action:  # the action is chosen on every frame, the fill included
            continue
        same_action += 1
        assert c.ranked == base_active.ranked
        moved = choose_model(tiny_bank, B, rank="all")
        assert any(abs(a[1] - b[1]) > 1e-6 for a, b in zip(sorted(moved.ranked), sorted(base_all.ranked)))
    assert same_action >= 1
    with pytest.raises(ValueError, match="rank must be one of"):
        choose_model(tiny_bank, A, rank="loud")
