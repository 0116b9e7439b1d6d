"""Pure dynamic-programming kernels: HMM Viterbi and forward, and the low-level candidate Viterbi.

Everything here is a function of arrays (hmmlearn's ``_hmmc`` style): no classes, no I/O. Each
recursion is also exposed as a single ``*_step`` so the fixed-lag synthesiser runs exactly the
same arithmetic one frame at a time as the offline one does over a whole clip.
"""

from __future__ import annotations

import numpy as np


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
    """``log p(X)`` by the forward algorithm (sum over all state paths); see ``forward_logprobs``."""
    return float(forward_logprobs(log_startprob[None], log_transmat[None], log_frameprob[None])[0])


def forward_logprobs(log_startprob: np.ndarray, log_transmat: np.ndarray,
                     log_frameprob: np.ndarray) -> np.ndarray:
    """``log p(X)`` under each of M HMMs with K states each, ``(M,)``: log start ``(M, K)``,
    log transitions ``(M, K, K)``, log frame likelihoods ``(M, T, K)``.

    Scaled in the probability domain: each frame's likelihoods are divided by their maximum and
    alpha is renormalised, the logs of both scales accumulating; one batched product per frame
    for all M models (a bank scores its models together: one Python step per frame, not M).
    A model's frame where that underflows (the states alpha can reach are all > ~700 nats less
    likely than the frame's best state, e.g. audio far from a model) is done in the log domain,
    so a result is -inf only when no path is possible.
    """
    M, T = log_frameprob.shape[:2]
    total = np.zeros(M)
    if T == 0:
        return total
    trans = np.exp(log_transmat)
    shift = log_frameprob.max(axis=2)
    frame = np.exp(log_frameprob - shift[:, :, None])
    total += shift.sum(axis=1)
    alpha = np.exp(log_startprob) * frame[:, 0]
    dead = np.zeros(M, dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for t in range(T):
            if t:
                prev = alpha
                alpha = np.matmul(alpha[:, None, :], trans)[:, 0, :] * frame[:, t]
            c = alpha.sum(axis=1)
            for i in np.flatnonzero((c <= 0.0) & ~dead):
                rel = log_frameprob[i, t] - shift[i, t]
                la = (log_startprob[i] if t == 0 else
                      _logsumexp0(np.log(prev[i])[:, None] + log_transmat[i])) + rel
                m = la.max()
                if not np.isfinite(m):  # every path is impossible
                    dead[i] = True
                    continue
                alpha[i] = np.exp(la - m)
                c[i] = alpha[i].sum()
                total[i] += float(m)
            c[dead] = 1.0
            total += np.log(c)
            alpha = alpha / c[:, None]
    total[dead] = -np.inf
    return total


def _logsumexp0(x: np.ndarray) -> np.ndarray:
    """``log(sum(exp(x), axis=0))`` with -inf columns left at -inf."""
    m = x.max(axis=0)
    safe = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        return np.log(np.exp(x - safe).sum(axis=0)) + safe


def sq_dists(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared Euclidean distances ``(len(a), len(b))`` by the BLAS expansion, clipped at 0."""
    d = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * (a @ b.T)
    return np.maximum(d, 0.0, out=d)


_BLOCK = 1 << 22  # score entries per block: bounds memory at 32 MiB for any partition size
_FIRST_WIDTH = 32  # predecessors (the cheapest) that give every candidate its first bound


def candidate_step(acc_prev: np.ndarray, vis_prev: np.ndarray, unary_t: np.ndarray,
                   vis_t: np.ndarray, weight: float) -> tuple[np.ndarray, np.ndarray]:
    """One min-sum step over candidates: ``(acc_t (P_t,), backpointer_t (P_t,))``.

    ``vis_*`` are whitened visual vectors, so ``weight * ||v_i - v_j||²`` is the (weighted,
    squared) Mahalanobis transition cost; ``unary_t`` is each candidate's audio cost. The term
    ``||v_j||²`` of the current candidate does not change which predecessor is best, so the
    search is one matrix product and a row-wise argmin (in row blocks for large partitions);
    it is added back afterwards.
    """
    if len(vis_prev) * len(vis_t) > _BLOCK:
        return _bounded_step(acc_prev, vis_prev, unary_t, vis_t, weight)
    base = acc_prev + weight * np.einsum("ij,ij->i", vis_prev, vis_prev)
    n = len(vis_t)
    back = np.empty(n, dtype=np.intp)
    best = np.empty(n)
    step = max(1, _BLOCK // max(1, len(vis_prev)))
    for lo in range(0, n, step):
        S = base[None, :] - (2.0 * weight) * (vis_t[lo:lo + step] @ vis_prev.T)
        b = np.argmin(S, axis=1)
        back[lo:lo + step] = b
        best[lo:lo + step] = S[np.arange(len(b)), b]
    return best + weight * np.einsum("ij,ij->i", vis_t, vis_t) + unary_t, back


def _bounded_step(acc_prev: np.ndarray, vis_prev: np.ndarray, unary_t: np.ndarray,
                  vis_t: np.ndarray, weight: float) -> tuple[np.ndarray, np.ndarray]:
    """``candidate_step`` for partitions too large for the full product (a state holding half
    of a capture's frames is P ~ 24 000: P² ~ 6·10⁸ scores a frame), exact by a bound.

    A transition costs ``weight ||v_i - v_j||² >= 0``, so predecessor i can only be best for
    candidate j when ``acc_i`` is below the cost of some path into j already found. The
    predecessors are visited in increasing ``acc`` in blocks (the first block: the cheapest
    ones, which give every j a good bound), and each block only for the j whose bound it can
    still beat. The minimum is the full product's (up to rounding, allowed for by ``tol``; a
    tie may pick another predecessor of equal cost); in the worst case (every predecessor's
    cost within one transition of the cheapest) it does the full product's work.
    """
    n, P = len(vis_t), len(acc_prev)
    sq_prev = weight * np.einsum("ij,ij->i", vis_prev, vis_prev)
    vis_sq = weight * np.einsum("ij,ij->i", vis_t, vis_t)
    # the expansion ||a||² + ||b||² - 2ab can fall below 0 by rounding: never prune on that
    tol = 1e-9 * (1.0 + float(sq_prev.max()) + float(vis_sq.max(initial=0.0)) +
                  float(np.abs(acc_prev).max()))
    best = np.full(n, np.inf)
    back = np.zeros(n, dtype=np.intp)

    def visit(cols: np.ndarray, rows: np.ndarray | None) -> None:
        """Predecessors ``cols`` against candidates ``rows`` (None: all), keeping improvements."""
        S = (vis_t if rows is None else vis_t[rows]) @ vis_prev[cols].T
        S *= -2.0 * weight      # the same numbers as base - 2w(v_j . v_i), fewer temporaries
        S += (acc_prev[cols] + sq_prev[cols])[None, :]
        b = np.argmin(S, axis=1)
        v = S[np.arange(len(b)), b]
        r = np.arange(n) if rows is None else rows
        better = v < best[r]
        best[r[better]], back[r[better]] = v[better], cols[b[better]]

    # The cheapest predecessors give every candidate a first bound ...
    k = min(P, _FIRST_WIDTH)
    first = np.argpartition(acc_prev, k - 1)[:k] if k < P else np.arange(P)
    for lo in range(0, n, max(1, _BLOCK // k)):
        rows = np.arange(lo, min(n, lo + max(1, _BLOCK // k)))
        visit(first, rows if len(rows) < n else None)
    # ... and only the predecessors cheaper than some candidate's bound remain, in cost order.
    bound = best + vis_sq + tol
    rest = np.setdiff1d(np.flatnonzero(acc_prev <= bound.max()), first, assume_unique=True)
    rest = rest[np.argsort(acc_prev[rest], kind="stable")]
    acc_rest = acc_prev[rest]
    need = np.searchsorted(acc_rest, bound, side="right")   # how many of them j may still want
    lo, width = 0, _FIRST_WIDTH
    while lo < len(rest):
        rows = np.flatnonzero(need > lo)
        if rows.size == 0:
            break
        hi = min(len(rest), lo + width)
        step = max(1, _BLOCK // (hi - lo))
        for r0 in range(0, rows.size, step):
            visit(rest[lo:hi], rows[r0:r0 + step])
        need[rows] = np.minimum(need[rows], np.searchsorted(acc_rest, best[rows] + vis_sq[rows] + tol,
                                                            side="right"))
        lo, width = hi, 2 * width
    return best + vis_sq + unary_t, back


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


def candidate_min_marginals(unary: list[np.ndarray], visual: list[np.ndarray],
                            weight: float = 1.0) -> list[np.ndarray]:
    """For every frame and candidate, the cost of the cheapest whole path through it.

    A forward and a backward min-sum pass of ``candidate_step`` (its costs only: no backpointers
    are needed, and each frame's squared norms are computed once for both passes); the minimum of
    every frame's marginals is the Viterbi cost, attained at the Viterbi path's candidate.
    """
    T = len(unary)
    if T == 0:
        return []
    sq = [weight * np.einsum("ij,ij->i", v, v) for v in visual]
    fwd = [np.asarray(unary[0], dtype=float)]
    for t in range(1, T):
        fwd.append(_min_step(fwd[-1], visual[t - 1], sq[t - 1], visual[t], sq[t], weight) + unary[t])
    out = [None] * T
    beta = np.zeros(len(unary[-1]))
    out[-1] = fwd[-1]
    for t in range(T - 2, -1, -1):
        beta = _min_step(unary[t + 1] + beta, visual[t + 1], sq[t + 1], visual[t], sq[t], weight)
        out[t] = fwd[t] + beta
    return out


def _min_step(acc_prev: np.ndarray, vis_prev: np.ndarray, sq_prev: np.ndarray, vis_t: np.ndarray,
              sq_t: np.ndarray, weight: float) -> np.ndarray:
    """``candidate_step``'s costs before the unary term, ``sq_*`` being ``weight`` times the
    squared norms of ``vis_*``: the same numbers, bit for bit."""
    if len(vis_prev) * len(vis_t) > _BLOCK:
        return candidate_step(acc_prev, vis_prev, np.zeros(len(vis_t)), vis_t, weight)[0]
    S = (acc_prev + sq_prev)[None, :] - (2.0 * weight) * (vis_t @ vis_prev.T)
    return S.min(axis=1) + sq_t
