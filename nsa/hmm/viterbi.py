"""Pure dynamic-programming kernels: HMM Viterbi and forward, and the low-level candidate Viterbi.

Everything here is a function of arrays (hmmlearn's ``_hmmc`` style): no classes, no I/O. Each
recursion is also exposed as a single ``*_step`` so the fixed-lag synthesiser runs exactly the
same arithmetic one frame at a time as the offline one does over a whole clip.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp


def viterbi_step(delta_prev: np.ndarray, log_transmat: np.ndarray,
                 log_frameprob_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One max-product step: ``(delta_t (K,), backpointer_t (K,))`` from ``delta_{t-1}``."""
    scores = delta_prev[:, None] + log_transmat
    back = np.argmax(scores, axis=0)
    return scores[back, np.arange(scores.shape[1])] + log_frameprob_t, back


def backtrack(last: int, backpointers: list[np.ndarray] | np.ndarray) -> np.ndarray:
    """Follow ``backpointers[t]`` (pointing from frame t+1 to t) back from ``last`` at the end."""
    n = len(backpointers) + 1
    path = np.empty(n, dtype=np.intp)
    path[-1] = last
    for t in range(n - 2, -1, -1):
        path[t] = backpointers[t][path[t + 1]]
    return path


def viterbi(log_startprob: np.ndarray, log_transmat: np.ndarray,
            log_frameprob: np.ndarray) -> tuple[float, np.ndarray]:
    """Most likely state path: ``(log p(path, X), path (T,))``; an empty clip gives ``(0.0, [])``."""
    T = log_frameprob.shape[0]
    if T == 0:
        return 0.0, np.empty(0, dtype=np.intp)
    delta = log_startprob + log_frameprob[0]
    backs = []
    for t in range(1, T):
        delta, back = viterbi_step(delta, log_transmat, log_frameprob[t])
        backs.append(back)
    last = int(np.argmax(delta))
    return float(delta[last]), backtrack(last, backs)


def forward_logprob(log_startprob: np.ndarray, log_transmat: np.ndarray,
                    log_frameprob: np.ndarray) -> float:
    """``log p(X)`` by the forward algorithm in log space (sum over all state paths)."""
    T = log_frameprob.shape[0]
    if T == 0:
        return 0.0
    alpha = log_startprob + log_frameprob[0]
    for t in range(1, T):
        alpha = logsumexp(alpha[:, None] + log_transmat, axis=0) + log_frameprob[t]
    return float(logsumexp(alpha))


def sq_dists(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared Euclidean distances ``(len(a), len(b))`` by the BLAS expansion, clipped at 0."""
    d = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * (a @ b.T)
    return np.maximum(d, 0.0, out=d)


def candidate_step(acc_prev: np.ndarray, vis_prev: np.ndarray, unary_t: np.ndarray,
                   vis_t: np.ndarray, weight: float) -> tuple[np.ndarray, np.ndarray]:
    """One min-sum step over candidates: ``(acc_t (P_t,), backpointer_t (P_t,))``.

    ``vis_*`` are whitened visual vectors, so ``weight * ||v_i - v_j||²`` is the (weighted,
    squared) Mahalanobis transition cost; ``unary_t`` is each candidate's audio cost.
    """
    scores = acc_prev[:, None] + weight * sq_dists(vis_prev, vis_t)
    back = np.argmin(scores, axis=0)
    return scores[back, np.arange(scores.shape[1])] + unary_t, back


def candidate_viterbi(unary: list[np.ndarray], visual: list[np.ndarray],
                      weight: float = 1.0) -> tuple[float, np.ndarray]:
    """Minimum-cost path through per-frame candidate sets (the paper's low-level Viterbi).

    ``unary[t]`` (P_t,) are the candidates' costs at frame t and ``visual[t]`` (P_t, D) their
    whitened visual vectors; the path cost is ``Σ unary[t][i_t] + weight Σ ||v_{i_t} - v_{i_{t+1}}||²``.
    Returns ``(cost, index into each frame's candidate set (T,))``.
    """
    T = len(unary)
    if T == 0:
        return 0.0, np.empty(0, dtype=np.intp)
    acc = np.asarray(unary[0], dtype=float)
    backs = []
    for t in range(1, T):
        acc, back = candidate_step(acc, visual[t - 1], unary[t], visual[t], weight)
        backs.append(back)
    last = int(np.argmin(acc))
    return float(acc[last]), backtrack(last, backs)
