"""Issue 11's offline speed-ups change no result: the batched forward recursion, the bank's
batched scoring, the stored (not deflated) bank file and the marker CSV writer give exactly what
the code before them gave (the reference implementations below are that code)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.hmm import viterbi
from nsa.hmm.bank import Bank
from nsa.io.mocap import Motion, write_motion
from nsa.markers import MARKER_NAMES


def _forward_before(ls: np.ndarray, lt: np.ndarray, lf: np.ndarray) -> float:
    """forward_logprob as it was before the batched recursion (one model, one vector product)."""
    T = lf.shape[0]
    if T == 0:
        return 0.0
    trans = np.exp(lt)
    shift = lf.max(axis=1)
    frame = np.exp(lf - shift[:, None])
    total = float(shift.sum())
    alpha = np.exp(ls) * frame[0]
    with np.errstate(divide="ignore"):
        for t in range(T):
            if t:
                prev, alpha = alpha, (alpha @ trans) * frame[t]
            c = alpha.sum()
            if c <= 0.0:
                rel = lf[t] - shift[t]
                la = (ls if t == 0 else viterbi._logsumexp0(np.log(prev)[:, None] + lt)) + rel
                m = la.max()
                if not np.isfinite(m):
                    return float("-inf")
                alpha = np.exp(la - m)
                c = alpha.sum()
                total += float(m)
            total += float(np.log(c))
            alpha = alpha / c
    return total


@settings(derandomize=True, max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), M=st.integers(1, 6), K=st.integers(1, 10), T=st.integers(0, 60),
       far=st.booleans(), forbid=st.booleans())
def test_batched_forward_equals_the_one_model_recursion_bit_for_bit(seed, M, K, T, far, forbid):
    rng = np.random.default_rng(seed)
    ls = np.log(rng.dirichlet(np.ones(K), size=M))
    P = rng.dirichlet(np.ones(K), size=(M, K))
    if forbid and K > 1:
        P[:, :, -1] = 0.0             # nothing reaches the last state
        P /= P.sum(2, keepdims=True)
    with np.errstate(divide="ignore"):
        lt = np.log(P)
    lf = rng.normal(size=(M, T, K)) * 5.0
    if far and T > 2:
        # frames where the scaled recursion underflows (the log-domain branch), and, with the
        # last state unreachable, frames only it can emit (the score is -inf)
        lf[:, T // 2, :-1] -= 2000.0
    got = viterbi.forward_logprobs(ls, lt, lf)
    want = [_forward_before(ls[i], lt[i], lf[i]) for i in range(M)]
    assert got.tolist() == want
    assert [viterbi.forward_logprob(ls[i], lt[i], lf[i]) for i in range(M)] == want


def test_bank_scores_equal_each_models_own_score(small_bank, small_corpus):
    from nsa.dataset import Dataset

    take = Dataset.load(small_corpus).load_takes()[0]
    A = small_bank.audio_features(take.audio)
    scores = small_bank.score(A)
    assert list(scores) == small_bank.names
    assert scores == {n: small_bank.model(n).score(A) for n in small_bank.names}
    two = small_bank.names[::-2]
    assert small_bank.score(A, two) == {n: scores[n] for n in two}


def test_bank_file_is_stored_and_round_trips_exactly(tmp_path, small_bank):
    import zipfile

    file = small_bank.save(tmp_path / "bank")
    with zipfile.ZipFile(file) as z:
        assert {i.compress_type for i in z.infolist()} == {zipfile.ZIP_STORED}
    loaded = Bank.load(file)
    for n in small_bank.names:
        a, b = small_bank.model(n).to_arrays(), loaded.model(n).to_arrays()
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{n}.{k}")


def _csv_before(motion: Motion) -> str:
    t = np.arange(motion.n_frames) / motion.fps
    flat = motion.points.reshape(motion.n_frames, -1)
    header = ["time_s"] + [f"{n}_{a}" for n in motion.names for a in "XYZ"]
    lines = ["# units: mm", f"# fps: {motion.fps:g}", f"# frames: {motion.n_frames}", ",".join(header)]
    for i in range(motion.n_frames):
        vals = ["" if np.isnan(v) else f"{v:.4f}" for v in flat[i]]
        lines.append(f"{t[i]:.6f}," + ",".join(vals))
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_marker_csv_is_byte_identical_to_the_writer_before(tmp_path, rng, dtype):
    X = (rng.normal(size=(50, 30, 3)) * 10.0 ** rng.integers(-6, 4, size=(50, 30, 3))).astype(dtype)
    X[3, 4, 1] = np.nan
    X[5, :, :] = -0.0
    X[6, 0, 0] = -0.00004            # rounds to -0.0000
    motion = Motion(MARKER_NAMES, X, 59.94)
    write_motion(tmp_path / "m.csv", motion)
    assert (tmp_path / "m.csv").read_text() == _csv_before(motion)


def _full_step(acc, vis_prev, unary, vis_t, w):
    S = acc[None, :] + w * ((vis_t[:, None, :] - vis_prev[None, :, :]) ** 2).sum(2)
    return S.min(1) + unary, S


@settings(derandomize=True, max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), P=st.integers(1, 400), Q=st.integers(1, 400),
       d=st.integers(1, 6), w=st.sampled_from([0.0, 0.2, 1.0, 5.0]),
       spread=st.sampled_from([0.0, 1e-3, 1.0, 100.0]), dup=st.booleans())
def test_bounded_step_is_the_exact_minimum(seed, P, Q, d, w, spread, dup):
    """The bounded low-level step (large partitions) finds the full product's minimum for every
    candidate, and a predecessor that attains it, whatever the spread of the accumulated costs
    (0: no candidate can be pruned) and with duplicated frames (exact ties)."""
    rng = np.random.default_rng(seed)
    acc = rng.random(P) * spread + rng.normal() * 50
    vis_prev = rng.normal(size=(P, d)) * rng.choice([1e-3, 1.0, 10.0])
    if dup and P > 3:
        vis_prev[: P // 2] = vis_prev[0]
        acc[: P // 2] = acc[0]
    vis_t = np.concatenate([vis_prev[: Q // 2], rng.normal(size=(Q - Q // 2, d))])[:Q] \
        if Q // 2 <= P else rng.normal(size=(Q, d))
    unary = rng.random(len(vis_t))
    got, back = viterbi._bounded_step(acc, vis_prev, unary, vis_t, w)
    want, S = _full_step(acc, vis_prev, unary, vis_t, w)
    scale = 1e-9 * (1 + np.abs(acc).max() + w * (vis_prev ** 2).sum(1).max() + w * (vis_t ** 2).sum(1).max())
    np.testing.assert_allclose(got, want, rtol=0, atol=scale)
    np.testing.assert_allclose(S[np.arange(len(vis_t)), back] + unary, want, rtol=0, atol=scale)


def test_candidate_steps_over_the_block_size_are_bounded_and_exact(monkeypatch, rng):
    """A whole low-level search through large partitions (forced with a small block) has the
    brute-force path cost and the same cost as the full product."""
    T, d = 6, 3
    unary = [rng.random(p) * 4 for p in rng.integers(30, 60, size=T)]
    visual = [rng.normal(size=(len(u), d)) for u in unary]
    full_cost, full_path = viterbi.candidate_viterbi(unary, visual, 0.7)
    monkeypatch.setattr(viterbi, "_BLOCK", 64)
    cost, path = viterbi.candidate_viterbi(unary, visual, 0.7)
    def path_cost(p):
        c = sum(unary[t][i] for t, i in enumerate(p))
        return c + 0.7 * sum(((visual[t][p[t]] - visual[t + 1][p[t + 1]]) ** 2).sum() for t in range(T - 1))
    assert cost == pytest.approx(full_cost, abs=1e-9)
    assert path_cost(path) == pytest.approx(full_cost, abs=1e-9)


def test_nsa_synth_imports_no_scipy_signal(tmp_path, small_bank, small_corpus):
    """scipy.signal and scipy.stats cost ~0.5 s each of `nsa synth`; only resampling imports
    scipy.signal, and nothing on the way from a bank-rate clip to the motion file imports either
    (a whole `nsa synth` run per event, the classifier and the out-of-distribution check
    included). The bank's default classifier is built first: its one-time training on the voice
    world (cached) synthesises voices, which needs scipy.signal; every later run only loads it."""
    import subprocess
    import sys

    from nsa.hmm.bank import Bank
    from nsa.hmm.bank_classifier import default_classifier

    bank = small_bank.save(tmp_path / "bank")
    default_classifier(Bank.load(bank))  # what a first `nsa synth` with this bank caches
    clip = sorted((small_corpus / "audio").glob("*.wav"))[0]
    code = ("import sys; from nsa.cli import main; "
            f"main(['-q', 'synth', {str(bank)!r}, {str(clip)!r}, '-o', {str(tmp_path / 'm.csv')!r}]); "
            "print(sorted(m for m in sys.modules if m.startswith(('scipy.signal', 'scipy.stats'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout + out.stderr
    assert (tmp_path / "m.csv").is_file() and "event(s)" in out.stdout  # the per-event path ran


@settings(derandomize=True, max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), K=st.integers(1, 6), d=st.integers(1, 6), N=st.integers(1, 80),
       singular=st.booleans())
def test_full_log_density_is_hmmlearns_bit_for_bit(seed, K, d, N, singular):
    from hmmlearn import stats

    from nsa.hmm.avhmm import full_log_density

    rng = np.random.default_rng(seed)
    L = rng.normal(size=(K, d, d))
    covars = L @ np.swapaxes(L, 1, 2) + 1e-3 * np.eye(d)
    if singular:
        covars[0] = 0.0       # not PD: hmmlearn's own repair path (min_covar added)
    means, X = rng.normal(size=(K, d)), rng.normal(size=(N, d)) * 3
    np.testing.assert_array_equal(full_log_density(X, means, covars),
                                  stats._log_multivariate_normal_density_full(X, means, covars))


def test_avhmm_fit_is_unchanged_by_the_fast_density(chain_data, monkeypatch):
    from hmmlearn.hmm import GaussianHMM

    from nsa.hmm import avhmm

    _, train, _ = chain_data
    V, A = [t[0] for t in train], [t[1] for t in train]
    fast = avhmm.AVHMM(n_states=4, n_restarts=2, random_state=0).fit(V, A).to_arrays()
    monkeypatch.setattr(avhmm, "_gaussian_hmm_class", lambda: GaussianHMM)
    plain = avhmm.AVHMM(n_states=4, n_restarts=2, random_state=0).fit(V, A).to_arrays()
    assert fast.keys() == plain.keys()
    for k in fast:
        np.testing.assert_array_equal(fast[k], plain[k], err_msg=k)
