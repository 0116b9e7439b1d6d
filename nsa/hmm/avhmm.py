"""The audio-visual HMM (PAPER_NOTES steps 5–7).

A visual HMM (hmmlearn ``GaussianHMM``, full covariance) is trained by EM on the PCA parameters of
several takes; its state posteriors on those takes give every state an audio Gaussian (eqs. 3–4);
the audio HMM shares the visual HMM's transitions and initial distribution. Every training frame
is assigned to its nearest state by Mahalanobis distance (the partitions the low-level Viterbi
searches) and keeps its paired audio vector.
"""

from __future__ import annotations

import contextlib
import logging
import warnings
from collections.abc import Sequence

import numpy as np

from nsa.errors import InputError
from nsa.hmm import gauss, viterbi

log = logging.getLogger(__name__)

_TINY = 1e-300


def audio_remap(gamma: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. 3–4: posterior-weighted audio mean and covariance of every state.

    ``gamma`` (N, K) are the visual HMM's state posteriors on the training frames and ``A`` (N, D)
    the paired audio vectors. A state with no posterior mass gets the global mean and covariance
    (the equations are 0/0 there).
    """
    occ = gamma.sum(0)
    glob_mean = A.mean(0)
    glob_cov = np.cov(A, rowvar=False, bias=True).reshape(A.shape[1], A.shape[1])
    K, D = gamma.shape[1], A.shape[1]
    means = np.empty((K, D))
    covars = np.empty((K, D, D))
    for j in range(K):
        if occ[j] <= _TINY:
            means[j], covars[j] = glob_mean, glob_cov
            continue
        means[j] = gamma[:, j] @ A / occ[j]
        Z = A - means[j]
        covars[j] = (gamma[:, j, None] * Z).T @ Z / occ[j]
    return means, covars


def nearest_state(V: np.ndarray, means: np.ndarray, chols: np.ndarray) -> np.ndarray:
    """Step 7: index of the state whose visual Gaussian is nearest (Mahalanobis) to each frame."""
    return np.argmin(gauss.mahalanobis_sq(V, means, chols), axis=1)


def full_log_density(X: np.ndarray, means: np.ndarray, covars: np.ndarray) -> np.ndarray:
    """hmmlearn's full-covariance log density (``hmmlearn.stats``), bit for bit: the same LAPACK
    calls (potrf, then trtrs) on the same arrays in the same order, without scipy's per-call
    validation, which was most of EM's time (K Cholesky factorisations and solves per iteration
    of every restart). Anything unusual (non-float64 or non-finite input, a covariance that is
    not positive definite) takes hmmlearn's own path, so its repairs and errors are unchanged."""
    from hmmlearn import stats
    from scipy.linalg import get_lapack_funcs

    if (X.dtype != np.float64 or covars.dtype != np.float64 or means.dtype != np.float64
            or not (np.isfinite(covars).all() and np.isfinite(means).all())):
        return stats._log_multivariate_normal_density_full(X, means, covars)
    nf = means.shape[1]
    potrf, trtrs = get_lapack_funcs(("potrf", "trtrs"), (covars[0],))
    log_prob = []
    for mu, cv in zip(means, covars):
        chol, info = potrf(cv, lower=True, overwrite_a=False, clean=True)
        if info != 0 or not chol.flags.f_contiguous:
            return stats._log_multivariate_normal_density_full(X, means, covars)
        cv_log_det = 2 * np.sum(np.log(np.diagonal(chol)))
        sol, info = trtrs(chol, (X - mu).T, overwrite_b=False, lower=True, trans=0, unitdiag=False)
        if info != 0:
            return stats._log_multivariate_normal_density_full(X, means, covars)
        cv_sol = sol.T
        log_prob.append(-.5 * (nf * np.log(2 * np.pi) + (cv_sol ** 2).sum(axis=1) + cv_log_det))
    return np.transpose(log_prob)


def _gaussian_hmm_class() -> type:
    """hmmlearn's ``GaussianHMM`` with ``full_log_density`` for the full-covariance E-step."""
    from hmmlearn.hmm import GaussianHMM

    class FastGaussianHMM(GaussianHMM):
        def _compute_log_likelihood(self, X):
            if self.covariance_type != "full":
                return super()._compute_log_likelihood(X)
            return full_log_density(X, self.means_, self._covars_)

    return FastGaussianHMM


@contextlib.contextmanager
def _quiet(logger_name: str):
    """Hold a library's log records below ERROR: its "not converging" lines (a likelihood drop
    that min_covar causes) are judged from ``monitor_.history`` and logged here instead."""
    lib = logging.getLogger(logger_name)
    level = lib.level
    lib.setLevel(logging.ERROR)
    try:
        yield
    finally:
        lib.setLevel(level)


def _as_list(name: str, X: Sequence[np.ndarray]) -> list[np.ndarray]:
    out = []
    for i, x in enumerate(X):
        x = np.asarray(x, dtype=float)
        if x.ndim != 2:
            raise InputError(f"expected a 2-D (frames, features) array, got shape {x.shape}",
                             field=f"{name}[{i}]")
        if not np.isfinite(x).all():
            raise InputError("contains NaN or infinite values", field=f"{name}[{i}]")
        out.append(x)
    return out


class AVHMM:
    """Audio-visual HMM: visual HMM by EM, audio Gaussians by remap, Mahalanobis partitions.

    Hyper-parameters: ``n_states`` K; ``n_iter`` EM iterations at most; ``tol`` the convergence
    threshold on the log-likelihood gain *per training frame* (hmmlearn's own tol is absolute,
    so it is scaled by the frame count); ``min_covar`` added to every visual covariance diagonal
    and ``audio_min_covar`` (relative to each audio dimension's variance) to the audio ones;
    ``n_restarts`` EM runs from different seeds, keeping the best likelihood; ``random_state``.
    """

    def __init__(self, n_states: int = 10, n_iter: int = 30, tol: float = 1e-4,
                 min_covar: float = 1e-3, audio_min_covar: float = 1e-3, n_restarts: int = 3,
                 random_state: int = 0):
        self.n_states = n_states
        self.n_iter = n_iter
        self.tol = tol
        self.min_covar = min_covar
        self.audio_min_covar = audio_min_covar
        self.n_restarts = n_restarts
        self.random_state = random_state

    # -- training ----------------------------------------------------------------------------
    def _check(self, V_list: list[np.ndarray], A_list: list[np.ndarray]) -> None:
        if not V_list:
            raise InputError("no training takes", field="V_list")
        if len(V_list) != len(A_list):
            raise InputError(f"{len(V_list)} visual takes but {len(A_list)} audio takes",
                             field="A_list")
        for i, (v, a) in enumerate(zip(V_list, A_list)):
            if len(v) != len(a):
                raise InputError(f"visual has {len(v)} frames but audio has {len(a)}",
                                 field=f"take {i}")
        dims = {v.shape[1] for v in V_list}, {a.shape[1] for a in A_list}
        if len(dims[0]) > 1 or len(dims[1]) > 1:
            raise InputError(f"feature sizes differ between takes: visual {sorted(dims[0])}, "
                             f"audio {sorted(dims[1])}", field="V_list/A_list")
        n = sum(len(v) for v in V_list)
        if not isinstance(self.n_states, (int, np.integer)) or self.n_states < 1:
            raise InputError(f"expected a positive integer, got {self.n_states!r}", field="n_states")
        if n < 2 * self.n_states:
            raise InputError(f"{n} training frames is too few for {self.n_states} states "
                             f"(need at least {2 * self.n_states})", field="V_list")

    def _fit_visual(self, V: np.ndarray, lengths: list[int]):
        from threadpoolctl import threadpool_limits

        GaussianHMM = _gaussian_hmm_class()

        best, best_ll, fails = None, -np.inf, []
        for r in range(self.n_restarts):
            seed = int(self.random_state) + r
            # "scaling" runs twice as fast as "log" here; takes are a few hundred frames long.
            hmm = GaussianHMM(n_components=self.n_states, covariance_type="full",
                              min_covar=self.min_covar, n_iter=self.n_iter,
                              tol=self.tol * len(V), random_state=seed,
                              init_params="stmc", params="stmc", implementation="scaling")
            # One BLAS/OpenMP thread: hmmlearn's k-means init oversubscribes a shared 2-core
            # machine by 50x otherwise, and the bank trains models in parallel processes anyway.
            with warnings.catch_warnings(record=True) as caught, threadpool_limits(1), \
                    _quiet("hmmlearn"):
                warnings.simplefilter("always")
                try:
                    hmm.fit(V, lengths)
                    ll = float(hmm.score(V, lengths))
                except (ValueError, np.linalg.LinAlgError) as e:
                    # Full covariances can go non-PD on small data for some seeds.
                    fails.append(f"seed {seed}: {e}")
                    log.info("EM restart with seed %d failed: %s", seed, e)
                    continue
            for w in caught:
                log.info("hmmlearn (seed %d): %s", seed, w.message)
            if np.isfinite(ll) and ll > best_ll:
                best, best_ll = hmm, ll
        if best is None:
            raise InputError(f"EM failed for every restart ({'; '.join(fails)}); try fewer states "
                             "or more data", field="n_states")
        return best, best_ll

    def fit(self, V_list: Sequence[np.ndarray], A_list: Sequence[np.ndarray], *,
            head: Sequence[np.ndarray] | None = None,
            markers: Sequence[np.ndarray] | None = None) -> AVHMM:
        """EM on ``V_list``, then the audio remap and partitions (PAPER_NOTES steps 5-7).

        ``head`` ((T, 6) head pose per take, ``nsa.prep.headpose``) and ``markers`` ((T, 3M)
        normalised markers per take: 90 for the canonical 30) are passenger streams: not modelled, kept frame for frame
        beside the training frames (``train_head_``, ``train_markers_``) so that synthesis,
        which picks or averages training frames, returns the head motion and the full-resolution
        face of the frames it chose."""
        V_list, A_list = _as_list("V_list", V_list), _as_list("A_list", A_list)
        self._check(V_list, A_list)
        streams = {}
        marker_width = 3 * (np.shape(markers[0])[-1] // 3) if markers is not None and len(markers) else 90
        for name, value, width in (("train_head_", head, 6), ("train_markers_", markers, marker_width)):
            if value is None:
                continue
            lst = _as_list(name.strip("_").replace("train_", ""), value)
            if len(lst) != len(V_list) or any(x.shape != (len(v), width) for x, v in zip(lst, V_list)):
                raise InputError(f"expected one (frames, {width}) array per take, frame for frame "
                                 "with the visual parameters", field=name.rstrip("_"))
            streams[name] = np.concatenate(lst)
        lengths = [len(v) for v in V_list]
        V, A = np.concatenate(V_list), np.concatenate(A_list)
        hmm, ll = self._fit_visual(V, lengths)

        hist = np.asarray(hmm.monitor_.history, dtype=float)
        gains = np.diff(hist)
        # hmmlearn calls a likelihood drop "converged"; judge from the history instead.
        if (gains < -1e-6 * np.abs(hist[1:])).any():
            # Expected now and then: hmmlearn adds min_covar after each M-step.
            log.info("EM log-likelihood decreased during training (min gain %.3g)", gains.min())
        self.converged_ = bool(len(gains) and 0.0 <= gains[-1] < self.tol * len(V))
        if not self.converged_:
            log.info("EM stopped after %d iterations without converging", len(hist))
        self.history_ = hist
        self.log_likelihood_ = ll

        self.startprob_ = np.asarray(hmm.startprob_, dtype=float)
        self.transmat_ = np.asarray(hmm.transmat_, dtype=float)
        self.means_ = np.asarray(hmm.means_, dtype=float)
        # hmmlearn can return a singular covariance (duplicated frames) despite min_covar.
        self.covars_ = gauss.floor_eigenvalues(np.asarray(hmm.covars_, dtype=float), self.min_covar)

        gamma = hmm.predict_proba(V, lengths)
        a_means, a_covars = audio_remap(gamma, A)
        floor = self.audio_min_covar * np.maximum(A.var(0), 1e-12)
        a_covars[:, np.arange(A.shape[1]), np.arange(A.shape[1])] += floor
        a_covars = gauss.floor_eigenvalues(a_covars, float(floor.min()))
        self.audio_means_, self.audio_covars_ = a_means, a_covars

        self.train_visual_, self.train_audio_ = V, A
        for name in self._STREAMS:
            if name in streams:
                setattr(self, name, streams[name])
            elif hasattr(self, name):
                delattr(self, name)  # a refit without the stream must not keep an old one
        self.lengths_ = np.asarray(lengths, dtype=np.int64)
        self.labels_ = self._partition(V)
        return self

    def _partition(self, V: np.ndarray) -> np.ndarray:
        chols = gauss.cholesky(self.covars_)
        labels = nearest_state(V, self.means_, chols)
        counts = np.bincount(labels, minlength=self.n_states)
        for k in np.flatnonzero(counts == 0):
            # An empty partition would leave the low-level search nothing to pick at a frame in
            # state k: lend it the training frame nearest to its Gaussian.
            d = gauss.mahalanobis_sq(V, self.means_[k:k + 1], chols[k:k + 1])[:, 0]
            log.warning("state %d has an empty partition; it borrows training frame %d", k,
                        int(np.argmin(d)))
            labels = labels.copy()
            labels[int(np.argmin(d))] = k
        return labels

    # -- using the audio HMM ------------------------------------------------------------------
    def _fitted(self) -> None:
        if not hasattr(self, "audio_means_"):
            raise InputError("this AVHMM is not fitted yet; call fit() or load a model file",
                             field="model")

    @property
    def n_audio_features_(self) -> int:
        return int(self.audio_means_.shape[1])

    @property
    def n_visual_features_(self) -> int:
        return int(self.means_.shape[1])

    def check_audio(self, A: np.ndarray) -> np.ndarray:
        """``A`` as a finite float (T, D_audio) array, or an InputError naming what is wrong."""
        self._fitted()
        A = np.asarray(A, dtype=float)
        if A.ndim != 2 or A.shape[1] != self.n_audio_features_:
            raise InputError(f"expected audio features of shape (frames, {self.n_audio_features_}),"
                             f" got {A.shape}", field="A")
        if not np.isfinite(A).all():
            raise InputError("audio features contain NaN or infinite values", field="A")
        return A

    def audio_chols(self) -> np.ndarray:
        if not hasattr(self, "_audio_chols"):
            self._audio_chols = gauss.cholesky(self.audio_covars_)
        return self._audio_chols

    def audio_log_frameprob(self, A: np.ndarray) -> np.ndarray:
        """``log N(a_t; μₐʲ, Σₐʲ)`` for every frame and state: ``(T, K)``."""
        return gauss.log_gaussian(self.check_audio(A), self.audio_means_, self.audio_chols())

    def log_params(self) -> tuple[np.ndarray, np.ndarray]:
        with np.errstate(divide="ignore"):
            return np.log(self.startprob_), np.log(self.transmat_)

    def score(self, A: np.ndarray) -> float:
        """Audio forward log-likelihood ``log p(A | λ_audio)``."""
        self._fitted()
        ls, lt = self.log_params()
        return viterbi.forward_logprob(ls, lt, self.audio_log_frameprob(A))

    def decode(self, A: np.ndarray) -> np.ndarray:
        """Step 8: the Viterbi state path of the audio under the audio HMM, ``(T,)``."""
        self._fitted()
        ls, lt = self.log_params()
        return viterbi.viterbi(ls, lt, self.audio_log_frameprob(A))[1]

    def partition(self, k: int) -> np.ndarray:
        """Indices of the training frames in state ``k``'s partition."""
        return np.flatnonzero(self.labels_ == k)

    # -- arrays for the model file ------------------------------------------------------------
    _ARRAYS = ("startprob_", "transmat_", "means_", "covars_", "audio_means_", "audio_covars_",
               "train_visual_", "train_audio_", "lengths_", "labels_", "history_")
    # Optional passenger streams (see ``fit``): absent from models trained without them.
    _STREAMS = ("train_head_", "train_markers_")
    _PARAMS = ("n_states", "n_iter", "tol", "min_covar", "audio_min_covar", "n_restarts",
               "random_state")

    def get_params(self) -> dict:
        return {k: getattr(self, k) for k in self._PARAMS}

    def to_arrays(self) -> dict[str, np.ndarray]:
        self._fitted()
        out = {k: np.asarray(getattr(self, k)) for k in self._ARRAYS + self._STREAMS if hasattr(self, k)}
        out["log_likelihood_"] = np.asarray(self.log_likelihood_)
        out["converged_"] = np.asarray(self.converged_)
        return out

    @classmethod
    def from_arrays(cls, params: dict, arrays: dict[str, np.ndarray]) -> AVHMM:
        model = cls(**params)
        for k in cls._ARRAYS:
            setattr(model, k, np.asarray(arrays[k]))
        for k in cls._STREAMS:
            if k in arrays:
                setattr(model, k, np.asarray(arrays[k]))
        for k in ("log_likelihood_", "converged_"):
            if np.asarray(arrays[k]).size != 1:
                raise InputError(f"expected one value, got shape {np.asarray(arrays[k]).shape}", field=k)
        model.log_likelihood_ = float(np.asarray(arrays["log_likelihood_"]).reshape(-1)[0])
        model.converged_ = bool(np.asarray(arrays["converged_"]).reshape(-1)[0])
        return model

    def validate(self) -> None:
        """Shapes and values consistent with one another; an InputError names the field."""
        K = self.n_states
        if not isinstance(K, (int, np.integer)) or isinstance(K, bool) or K < 1:
            raise InputError(f"expected a positive number of states, got {K!r}", field="n_states")
        for k, ndim in (("means_", 2), ("audio_means_", 2), ("train_visual_", 2), ("lengths_", 1)):
            if getattr(self, k).ndim != ndim:
                raise InputError(f"expected a {ndim}-D array, got shape {getattr(self, k).shape}", field=k)
        for k in ("lengths_", "labels_"):
            if not np.issubdtype(getattr(self, k).dtype, np.integer):
                raise InputError(f"expected integers, got {getattr(self, k).dtype}", field=k)
        Dv, Da = self.means_.shape[-1], self.audio_means_.shape[-1]
        N = len(self.train_visual_)
        expect = {"startprob_": (K,), "transmat_": (K, K), "means_": (K, Dv),
                  "covars_": (K, Dv, Dv), "audio_means_": (K, Da), "audio_covars_": (K, Da, Da),
                  "train_visual_": (N, Dv), "train_audio_": (N, Da), "labels_": (N,)}
        # the markers' stream: 3 columns per marker, as many markers as the preprocessor's
        width = 3 * max(1, getattr(self, "train_markers_", np.empty((0, 90))).shape[-1] // 3)
        expect.update({k: (N, w) for k, w in zip(self._STREAMS, (6, width)) if hasattr(self, k)})
        for k, shape in expect.items():
            got = getattr(self, k).shape
            if got != shape:
                raise InputError(f"expected shape {shape}, got {got}", field=k)
            if not np.isfinite(getattr(self, k)).all():
                raise InputError("contains NaN or infinite values", field=k)
        if N < 1 or (self.lengths_ < 0).any():
            raise InputError(f"{N} training frames, take lengths {self.lengths_.tolist()[:5]}",
                             field="lengths_")
        if int(self.lengths_.sum()) != N:
            raise InputError(f"take lengths sum to {int(self.lengths_.sum())}, not {N}",
                             field="lengths_")
        if not np.allclose(self.transmat_.sum(1), 1.0, atol=1e-6) or (self.transmat_ < 0).any():
            raise InputError("rows are not probability distributions", field="transmat_")
        if not np.isclose(self.startprob_.sum(), 1.0, atol=1e-6) or (self.startprob_ < 0).any():
            raise InputError("is not a probability distribution", field="startprob_")
        if self.labels_.min() < 0 or self.labels_.max() >= K:
            raise InputError(f"labels outside 0..{K - 1}", field="labels_")
        if (np.bincount(self.labels_, minlength=K) == 0).any():
            raise InputError("a state has an empty partition", field="labels_")
