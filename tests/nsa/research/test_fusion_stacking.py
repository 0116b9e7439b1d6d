"""The bank as an action expert (performer-normalised scores) and the stacked fusion."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from nsa.classify import log_softmax
from nsa.live.choose import best_per_frame
from nsa.research.fusion_stacking import Stacking, fit_stacking, performer_normalised

ACTS = ["laugh", "cry", "sneeze", "yawn"]


def _entries(performers: list[str], actions: list[str] = ACTS) -> dict[str, SimpleNamespace]:
    return {f"{p}_{a}": SimpleNamespace(person=p, action=a) for p in performers for a in actions}


def test_normalised_scores_pick_the_action_where_the_raw_best_picks_the_voice(rng) -> None:
    """Speaker and action crossed: a clip's score under model (p, a) is how near performer p's
    voice is to the speaker's (large, shared by p's four models), plus a little for the right
    action, plus each model's own fit to voices like this one (larger than the action's
    share). The best model overall is the nearest performer's, and its action is whichever of
    that performer's models fits the voice best: the raw per-action maximum follows the voice.
    Holding the voice fixed (per-performer posteriors, averaged) leaves the action."""
    perfs = [f"P{i}" for i in range(8)]
    ent = _entries(perfs)
    n, frames = 300, 120
    raw_right = norm_right = 0
    for _ in range(n):
        true = int(rng.integers(4))
        voice = rng.normal(0, 5.0, 8)                    # nats/frame: which performer sounds like it
        fit = rng.normal(0, 2.5, (8, 4))                 # a model's own fit to this kind of voice
        cell = voice[:, None] + fit + 2.0 * (np.arange(4) == true)[None, :]
        scores = {f"{p}_{a}": float(cell[i, j] * frames) for i, p in enumerate(perfs) for j, a in enumerate(ACTS)}
        raw, norm = best_per_frame(ent, scores, frames), performer_normalised(ent, scores, frames)
        raw_right += max(raw, key=raw.__getitem__) == ACTS[true]
        norm_right += max(norm, key=norm.__getitem__) == ACTS[true]
    print(f"[crossed] raw best {raw_right / n:.3f}, performer-normalised {norm_right / n:.3f}")
    assert norm_right / n >= 0.8
    assert raw_right / n <= 0.62
    assert norm_right > raw_right + 0.25 * n


def test_normalised_scores_leave_out_a_performer_without_every_action() -> None:
    ent = _entries(["P1", "P2"])
    del ent["P2_yawn"]
    scores = {n: -1.0 for n in ent}
    scores["P1_cry"] = 0.0
    scores["P2_laugh"] = 50.0           # P2 cannot compare its actions with yawn: left out
    out = performer_normalised(ent, scores, 1)
    assert max(out, key=out.__getitem__) == "cry"
    assert np.isclose(sum(np.exp(v) for v in out.values()), 1.0)
    assert performer_normalised(_entries(["P1"], ["laugh"]) | {"x": SimpleNamespace(person=None, action="cry")},
                                {"P1_laugh": 0.0, "x": 0.0}, 1) == {}


def _experts(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, list[dict[str, float]], list[dict[str, float]]]:
    """Complementary experts: the classifier tells laugh from cry but not sneeze from yawn, the
    bank the other way round; and a bank of pure noise."""
    y = rng.integers(0, 4, n)
    pair = y // 2
    z = rng.normal(0, 1.0, (n, 4))
    z[np.arange(n), y] += np.where(pair == 0, 3.0, 0.0)
    z[:, 2:] += np.where(pair == 1, 1.5, 0.0)[:, None]
    b = rng.normal(0, 0.3, (n, 4))
    b[np.arange(n), y] += np.where(pair == 1, 1.0, 0.0)
    noise = rng.normal(0, 0.3, (n, 4))
    return (y, log_softmax(z), [dict(zip(ACTS, r)) for r in b], [dict(zip(ACTS, r)) for r in noise])


@pytest.mark.parametrize("n_fit", [40, 200])
def test_stacking_learns_complementary_experts_and_ignores_a_useless_one(rng, n_fit: int) -> None:
    """Fitted on ``n_fit`` clips (40: one adaptation fold), scored on 400 others: with
    complementary experts the stack beats the better one; with a bank of noise it stays within
    3 points of the classifier alone; never more than 3 points below either expert."""
    y, clf, bank, noise = _experts(rng, n_fit + 400)
    fit, held = np.arange(n_fit), np.arange(n_fit, n_fit + 400)
    yl = np.array(ACTS)[y]

    def acc(st: Stacking, b: list[dict[str, float]]) -> float:
        return float(np.mean([ACTS[int(np.argmax(st.log_proba(clf[i], b[i])))] == yl[i] for i in held]))

    alone = float(np.mean(clf[held].argmax(1) == y[held]))
    bank_alone = float(np.mean([max(bank[i], key=bank[i].__getitem__) == yl[i] for i in held]))
    st = fit_stacking(ACTS, clf[fit], [bank[i] for i in fit], yl[fit])
    st0 = fit_stacking(ACTS, clf[fit], [noise[i] for i in fit], yl[fit])
    print(f"[stacking n={n_fit}] classifier {alone:.3f}, bank {bank_alone:.3f}, stacked {acc(st, bank):.3f} "
          f"(alpha {st.alpha:.2f} w {st.weight:.2f}); noise bank: stacked {acc(st0, noise):.3f} (w {st0.weight:.2f})")
    assert acc(st, bank) >= max(alone, bank_alone) + 0.05
    assert st.weight > 0
    assert acc(st0, noise) >= alone - 0.03
    assert abs(st0.weight) < abs(st.weight)


def test_the_default_stacking_is_the_classifier_alone(rng) -> None:
    st = Stacking(tuple(ACTS))
    for _ in range(50):
        lp = log_softmax(rng.normal(0, 3, 4))
        bank = dict(zip(ACTS, rng.normal(0, 10, 4)))
        assert np.allclose(st.log_proba(lp, bank), lp)
    # "other" has no bank model: it gets the bank's mean, so the bank neither argues for nor against it
    st = Stacking(("other", *ACTS), weight=1.0)
    out = st.log_proba(np.log(np.full(5, 0.2)), {"laugh": 1.0, "cry": -1.0, "sneeze": 0.0, "yawn": 0.0})
    assert np.argmax(out) == 1 and np.isclose(out[0], out[3])


def test_a_mixed_classifier_keeps_its_scale_and_lets_a_good_bank_fix_its_confident_errors(rng) -> None:
    """An over-confident classifier (right on 85 % at ~30 nats of margin, wrong on 15 % with the
    truth at the -50 clamp) beside a bank that is sure where it is right: unmixed, the few
    confident errors pull alpha toward 0 and the bank gets no say; mixed with the uniform
    posterior (mix 0.1) an error costs at most log(C / 0.1), alpha stays near 1 and the bank
    corrects held-out errors."""
    from nsa.research.fusion_stacking import mixed

    def draw(n: int) -> tuple[np.ndarray, np.ndarray, list[dict[str, float]]]:
        y = rng.integers(0, 4, n)
        pick = np.where(rng.random(n) < 0.85, y, (y + rng.integers(1, 4, n)) % 4)
        lp = np.full((n, 4), -30.0)
        lp[np.arange(n), pick] = 0.0
        lp[(pick != y), y[pick != y]] = -60.0
        sure = rng.random(n) < 0.7
        b = rng.normal(0, 0.5, (n, 4))
        b[np.arange(n), np.where(sure, y, rng.integers(0, 4, n))] += np.where(sure, 3.0, 0.5)
        return y, lp, [dict(zip(ACTS, r)) for r in b]

    y, lp, bank = draw(60)
    yt, lpt, bankt = draw(400)
    plain = fit_stacking(ACTS, lp, bank, np.array(ACTS)[y])
    mix = fit_stacking(ACTS, lp, bank, np.array(ACTS)[y], mix=0.1)
    acc = lambda st: np.mean([np.argmax(st.log_proba(lpt[i], bankt[i])) == yt[i] for i in range(400)])  # noqa: E731
    print(f"[mix] plain alpha {plain.alpha:.2f} w {plain.weight:.2f} acc {acc(plain):.3f}; "
          f"mixed alpha {mix.alpha:.2f} w {mix.weight:.2f} acc {acc(mix):.3f}; classifier {np.mean(lpt.argmax(1) == yt):.3f}")
    assert plain.alpha < 0.2 and mix.alpha > 0.5
    assert acc(mix) >= np.mean(lpt.argmax(1) == yt) + 0.05 and acc(mix) > acc(plain) + 0.03
    assert mixed(lp, 0.1).min() >= np.log(0.1 / 4) - 1e-9
    assert np.allclose(mixed(lp, 0.0), np.maximum(lp, -50.0))
    with pytest.raises(ValueError, match="mix"):
        mixed(lp, 1.0)
