"""A speech gate: a binary "is this event a person talking?" test before the action classifier.

The default classifier knows four actions and no ``other``; with it, a person talking near the
microphone makes the head sneeze. Speech as a fifth class of the same LDA takes whatever real
audio is unlike the synthetic targets (docs/results/classifier_open_set.md, "Speech and the
shipped open set"), so this gate is separate and specific: it reads how speech is built (syllables,
changing vowels, movement), not what a voice sounds like.

* **Many syllables over a second or more.** Read and conversational speech runs at 3-7
  syllables/s in phrases of 1-4 s (Jacewicz, Fox & Wei 2010; Goldman-Eisler 1968): many energy
  nuclei (envelope peaks 3 and 6 dB prominent), irregularly spaced, with short pauses. A sneeze
  or a yawn has one or two nuclei, a cry a few long ones with breaths between. Events shorter
  than ``MIN_SPAN_S`` or with fewer than ``MIN_NUCLEI`` nuclei are never gated (``eligible``).
* **Changing vowels.** A laugh's calls also come at 4-5 /s, but (in the voice world) they
  repeat one vowel; speech's nuclei each have their own. So the cepstra (c1..) at the nuclei are
  compared: the change between successive nuclei, their pairwise diversity and spread, and the
  change across each nucleus (formant transitions), all relative to the frame-to-frame change.
* **Modulation.** The share of the cepstral (c1-c6) and energy modulation power at the syllabic
  3-7 Hz and below 2 Hz, their periodicity at 2.5-10 Hz (a laugh's or a cry's calls repeat).
* **How the sound moves** (``dynamic_clip_stats``): the action classifier's statistics of
  spread, change, envelope and flux, not those of the spectrum itself (a voice's, a synthesiser's).

Every feature is invariant to a constant offset of the energy column (a gain, whenever the
front end's floor sits at its minimum): energy enters only as differences (peak prominence, the
modulation spectrum of the mean-removed envelope, the active set and pauses relative to the
peak), and the cepstra from c1 on do not carry level.

The gate is a logistic regression on these features, trained on the voice world's speech against
the world's targets and the bank's takes (``nsa.hmm.bank_classifier.train_speech_gate``); its
threshold is split-conformal (``nsa.conformal.conformal_limit``) on out-of-fold, speaker-grouped
scores of the training targets, so a new target is gated with probability at most ``alpha``.
An ``ActionClassifier`` that carries one (``speech_gate_``) calls a gated event ``other``.

The default classifier carries one (``nsa.hmm.bank_classifier.SPEECH_GATE_ALPHA``, 0.005). Its
non-speech must include laughs whose calls change: trained against the shipped world's laughs,
which repeat one vowel, the "changing vowels" and movement statistics called 7 of 13 real laughs
speech (session 21). Against the targets of worlds 4, 7 and 8 as well (laugh calls that vary in
vowel and pitch, Bachorowski et al. 2001) it gates 80 % of held-out world speech and 0.4 % of the
targets of worlds it never saw; on the real clips it stopped both read sentences and one of 80
targets (a laugh the classifier called a sneeze) (docs/results/classifier_open_set.md, "Session 22: O").

Live, that gate can decide only once an event is ``MIN_SPAN_S`` long with ``MIN_NUCLEI`` nuclei,
so a talker's first ~1.2 s animates. ``PrefixGate`` asks the same question of the onset's first
0.4 / 0.6 / 0.8 s, one gate per prefix length, each conformal over the same prefixes of the
non-speech. It is opt-in (config/live.toml ``[select] speech_prefix_gate``): on held-out world
speakers it gates half of the speech by 0.8 s at 0.4 % of unseen worlds' targets, but it gated
neither real read sentence (docs/results/classifier_open_set.md, "Session 22: O, round 2").
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Self

import numpy as np

from nsa.classify_features import clip_features, moving_mean
from nsa.conformal import conformal_limit
from nsa.errors import InputError, ModelFileError

# bump whenever speech_features or the gate's decision changes (3: clip features v5's envelope
# smoother repeats the edge frames instead of padding with the event's floor)
SPEECH_GATE_VERSION = 3
FEATURE_NAMES = ("log_span_s", "nuclei_rate", "interval_variation", "adjacent_change", "nuclei_spread",
                 "nuclei_diversity", "vowel_transition", "adjacent_change_6db", "cepstral_syllabic_share",
                 "cepstral_slow_share", "envelope_syllabic_share", "envelope_slow_share", "envelope_maxima_rate",
                 "envelope_periodicity", "cepstral_periodicity", "pause_fraction")
MIN_SPAN_S = 0.8        # shorter events are never speech to this gate (speech needs several syllables)
MIN_NUCLEI = 5          # nor events of fewer nuclei (half a second of speech at the slowest rate has 2)
ACTIVE_DB = 30.0        # active frames: within this of the event's peak
PROMINENCE_DB = 6.0     # an envelope peak this far (and half as far) above the dips either side: a nucleus
PAUSE_DB = 20.0         # frames this far below the peak: a pause (speech runs on between phrases)
MIN_GAP_S = 0.1         # nuclei at least this far apart (7 /s is ~0.14 s)
SYLLABIC_HZ = (3.0, 7.0)
MODULATION_HZ = (0.5, 20.0)
FOLDS = 5
_DB = 10.0 / np.log(10.0)
# A fit's features of events already seen in this process, by content (``SpeechGate.fit_features``):
# every bank's default classifier fits its gates on the same ~1550 voice-world events, and their
# features were ~20 s of a 29 s gate fit. Cleared when it reaches ``_MEMO_MAX`` entries (~0.5 KB each).
_FEATURE_MEMO: dict[tuple[Any, ...], np.ndarray] = {}
_MEMO_MAX = 100_000


def find_peaks(x: np.ndarray, prominence: float, distance: int) -> np.ndarray:
    """``scipy.signal.find_peaks(x, prominence=prominence, distance=distance)[0]``, the same
    algorithm step for step (a plateau's middle frame; the higher peak first when two lie closer
    than ``distance``; then the prominence over the whole signal). The default classifier runs
    the gate on every event, and importing scipy.signal costs ~0.5 s of each ``nsa synth``."""
    x = np.asarray(x, dtype=float)
    peaks = []
    i, last = 1, len(x) - 1
    while i < last:
        if x[i - 1] < x[i]:
            ahead = i + 1
            while ahead < last and x[ahead] == x[i]:
                ahead += 1
            if x[ahead] < x[i]:
                peaks.append((i + ahead - 1) // 2)
                i = ahead
        i += 1
    pk = np.array(peaks, dtype=np.intp)
    keep = np.ones(len(pk), dtype=bool)
    for j in np.argsort(x[pk])[::-1]:  # scipy's _select_by_peak_distance
        if not keep[j]:
            continue
        k = j - 1
        while k >= 0 and pk[j] - pk[k] < distance:
            keep[k], k = False, k - 1
        k = j + 1
        while k < len(pk) and pk[k] - pk[j] < distance:
            keep[k], k = False, k + 1
    pk = pk[keep]
    prom = np.empty(len(pk))
    for n, p in enumerate(pk):  # scipy's _peak_prominences over the whole signal
        left = right = x[p]
        i = p
        while i >= 0 and x[i] <= x[p]:
            left, i = min(left, x[i]), i - 1
        i = p
        while i < len(x) and x[i] <= x[p]:
            right, i = min(right, x[i]), i + 1
        prom[n] = x[p] - max(left, right)
    return pk[prom >= prominence]


def nuclei(e_db: np.ndarray, fps: float, prominence_db: float = PROMINENCE_DB,
           min_gap_s: float = MIN_GAP_S) -> np.ndarray:
    """Frame indices of the syllable nuclei of an energy envelope in dB: local maxima of the
    envelope smoothed over ~50 ms that rise ``prominence_db`` above the lowest point between
    them and their neighbouring higher-or-equal peaks (scipy's prominence), ``min_gap_s`` apart."""
    s = moving_mean(e_db, max(1, int(round(0.05 * fps))))
    return find_peaks(s, prominence_db, max(1, int(round(min_gap_s * fps))))


def _modulation_shares(x: np.ndarray, fps: float) -> tuple[float, float]:
    """The shares of the trajectories ``x`` (T, k)'s summed modulation power (``MODULATION_HZ``)
    in ``SYLLABIC_HZ`` and below 2 Hz (a phrase's slow change)."""
    x = x - x.mean(0)
    n_fft = max(256, 1 << int(np.ceil(np.log2(len(x)))))
    p = (np.abs(np.fft.rfft(x * np.hanning(len(x))[:, None], n=n_fft, axis=0)) ** 2).sum(1)
    f = np.fft.rfftfreq(n_fft, 1.0 / fps)
    tot = p[(f >= MODULATION_HZ[0]) & (f < MODULATION_HZ[1])].sum()
    if tot <= 0:
        return 0.0, 0.0
    return (float(p[(f >= SYLLABIC_HZ[0]) & (f < SYLLABIC_HZ[1])].sum() / tot),
            float(p[(f >= MODULATION_HZ[0]) & (f < 2.0)].sum() / tot))


def _periodicity(x: np.ndarray, fps: float) -> float:
    """The largest normalised autocorrelation of the trajectories ``x`` (T, k) at lags of
    2.5-10 Hz: high for a laugh's or a cry's repeated calls, lower for speech's changing syllables."""
    x = x - x.mean(0)
    lo, hi = int(fps / 10), int(fps / 2.5)
    if len(x) <= hi + 1 or not x.any():
        return 0.0
    ac = np.sum([np.correlate(x[:, j], x[:, j], "full")[len(x) - 1:] for j in range(x.shape[1])], axis=0)
    return float(ac[lo:hi + 1].max() / ac[0])


def _nuclei_stats(es: np.ndarray, C: np.ndarray, fps: float,
                  prominence_db: float) -> tuple[float, float, float, float, float, float]:
    """(rate /s, interval variation, adjacent change, spread, diversity, transition) of the
    nuclei at ``prominence_db``: the change between successive nuclei's cepstra relative to the
    median frame-to-frame change (a new vowel per syllable against one vowel repeated), the
    nuclei cepstra's spread relative to all frames', their median pairwise distance, and the
    cepstral change across each nucleus (formant transitions into and out of a short vowel
    against a held one), both relative to the frame-to-frame change."""
    nk = nuclei(es, fps, prominence_db)
    rate = len(nk) / (len(es) / fps)
    iv = np.diff(nk) / fps
    ivcv = float(iv.std() / iv.mean()) if len(iv) >= 2 else 0.0
    if len(nk) < 3:
        return rate, ivcv, 0.0, 0.0, 0.0, 0.0
    Cn = C[nk]
    step = float(np.median(np.linalg.norm(np.diff(C, axis=0), axis=1))) + 1e-9
    adjacent = float(np.median(np.linalg.norm(np.diff(Cn, axis=0), axis=1))) / step
    spread = float(np.linalg.norm(Cn.std(0)) / (np.linalg.norm(C.std(0)) + 1e-9))
    pair = np.linalg.norm(Cn[:, None, :] - Cn[None, :, :], axis=2)[np.triu_indices(len(nk), 1)]
    w = max(1, int(round(0.03 * fps)))  # the vowel's own motion: cepstral change within +-30 ms of its nucleus
    moving = [np.linalg.norm(C[min(k + w, len(C) - 1)] - C[max(k - w, 0)]) for k in nk]
    return rate, ivcv, adjacent, spread, float(np.median(pair)) / step, float(np.median(moving)) / step


def dynamic_clip_stats(A: np.ndarray, fps: float) -> np.ndarray:
    """The action classifier's event statistics (``nsa.classify_features.clip_features``) that
    say how the sound moves, not what its spectrum is: the cepstra's spread and mean |change|,
    the envelope, its modulation spectrum, the deltas' spread and the spectral flux. The
    cepstral means, quantiles, slopes and peak spectrum are left out: they describe a voice
    and a synthesiser (the world's vowels), not speech."""
    f = clip_features(A, fps)  # level-independent (clip features v5: nsa.classify_features)
    d = A.shape[1]
    # clip_features' layout: mean d, spread d, |delta| d, envelope 10, modulation 5, slope d,
    # peak d-1, quantiles 15, delta spread d, flux 4
    spread_to_modulation = f[d:3 * d + 15]
    delta_spread_and_flux = f[len(f) - d - 4:]
    return np.concatenate([spread_to_modulation, delta_spread_and_flux])


def speech_features(A: np.ndarray, fps: float) -> np.ndarray:
    """``FEATURE_NAMES`` of one event's front-end frames ``A`` (T >= 3, D >= 7; column 0 the
    floor-relative log energy, then the cepstra), then its ``dynamic_clip_stats``: see the
    module docstring."""
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] < 3 or A.shape[1] < 7 or not np.isfinite(A).all():
        raise InputError(f"expected finite front-end frames (T >= 3, D >= 7), got shape {A.shape}", field="frames")
    e = A[:, 0] * _DB
    act = np.flatnonzero(e > e.max() - ACTIVE_DB)
    seg = A[act[0]:act[-1] + 1]
    es = seg[:, 0] * _DB
    C = seg[:, 1:]
    low = _nuclei_stats(es, C, fps, PROMINENCE_DB / 2)
    high = _nuclei_stats(es, C, fps, PROMINENCE_DB)
    syllabic, slow = _modulation_shares(C[:, :6], fps)
    maxima = np.count_nonzero((es[1:-1] > es[:-2]) & (es[1:-1] >= es[2:])) / (len(es) / fps)
    env_syllabic, env_slow = _modulation_shares(es[:, None], fps)
    own = [np.log(len(seg) / fps), *low, high[2], syllabic, slow, env_syllabic, env_slow, maxima,
           _periodicity(es[:, None], fps), _periodicity(C[:, :6], fps), float(np.mean(es < es.max() - PAUSE_DB))]
    return np.concatenate([own, dynamic_clip_stats(A, fps)])


def eligible(f: np.ndarray, min_span_s: float = MIN_SPAN_S, min_nuclei: int = MIN_NUCLEI) -> bool:
    """Whether an event of features ``f`` (``speech_features``) can be speech at all: at least
    ``min_span_s`` long with at least ``min_nuclei`` nuclei (at half ``PROMINENCE_DB``).
    Whatever the regression says, a sneeze's one burst or a yawn's one vowel is never gated."""
    span = float(np.exp(f[0]))
    return span >= min_span_s and int(round(f[1] * span)) >= min_nuclei


class SpeechGate:
    """Logistic regression on ``speech_features`` with a split-conformal threshold (module
    docstring). ``alpha``: the budget of targets gated; events not ``eligible`` (``min_span_s``,
    ``min_nuclei``) pass; ``c``: the regression's inverse L2 strength. A gate for another kind of
    sound (``nsa.nontarget_gate``) overrides ``features`` and ``eligible`` and its record's
    ``VERSION``, ``PREFIX`` (array names) and ``WHAT``."""

    VERSION = SPEECH_GATE_VERSION
    PREFIX = "gate_"
    WHAT = "speech gate"
    SIDES = "speech and non-speech"
    N_OWN = len(FEATURE_NAMES)  # a record holds more features than the gate's own (the clip statistics)

    def __init__(self, fps: float = 60.0, alpha: float = 0.02, min_span_s: float = MIN_SPAN_S,
                 min_nuclei: int = MIN_NUCLEI, c: float = 0.1):
        if not 0.0 < alpha < 1.0:
            raise InputError(f"speech gate alpha must be in (0, 1), got {alpha}", field="alpha")
        self.fps, self.alpha, self.min_span_s, self.c = float(fps), float(alpha), float(min_span_s), float(c)
        self.min_nuclei = int(min_nuclei)

    def features(self, A: np.ndarray) -> np.ndarray:
        """The gate's features of event ``A``."""
        return speech_features(A, self.fps)

    def eligible(self, f: np.ndarray) -> bool:
        """Whether an event of features ``f`` can be gated at all."""
        return eligible(f, self.min_span_s, self.min_nuclei)

    def feature_key(self) -> tuple[Any, ...]:
        """What ``features`` depends on besides the event's frames (a subclass that changes
        ``features`` extends it): the memo of ``fit_features`` is keyed by it."""
        return (type(self).__qualname__, self.VERSION, self.fps)

    def fit_features(self, X: Sequence[np.ndarray]) -> np.ndarray:
        """``features`` of each event of ``X`` stacked, each computed once per process per
        ``feature_key`` and event content (its float64 frames, as ``features`` reads them):
        the same numbers, bit for bit, as computing them afresh."""
        fk = self.feature_key()
        out = []
        for A in X:
            a = np.ascontiguousarray(A, dtype=float)
            key = (fk, a.shape, hashlib.sha256(a.data).digest())
            f = _FEATURE_MEMO.get(key)
            if f is None:
                if len(_FEATURE_MEMO) >= _MEMO_MAX:
                    _FEATURE_MEMO.clear()
                f = _FEATURE_MEMO[key] = self.features(a)
                f.flags.writeable = False  # shared by every fit that meets this event
            out.append(f)
        return np.stack(out)

    def _fit_lr(self, F: np.ndarray, is_speech: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        from sklearn.linear_model import LogisticRegression

        mean, sd = F.mean(0), F.std(0)
        sd = np.where(sd < 1e-9, 1.0, sd)
        lr = LogisticRegression(C=self.c, class_weight="balanced", max_iter=3000).fit((F - mean) / sd, is_speech)
        return mean, sd, lr.coef_[0], float(lr.intercept_[0])

    def fit(self, X: Sequence[np.ndarray], is_speech: Sequence[bool], groups: Sequence[str],
            usable: Sequence[bool] | None = None, strata: Sequence[str] | None = None) -> Self:
        """``X``: events' frames; ``is_speech``: whether each is a person talking; ``groups``:
        its speaker (the calibration's folds are speaker-disjoint). The regression learns from
        the ``eligible`` events; the limit is conformal over every non-speech event's
        out-of-fold score (an ineligible one scores -inf: it cannot be gated). ``usable``
        (default all): events the gate is never asked about count as ineligible (a prefix
        gate's events shorter than its prefix). ``strata`` (default none): a label per event (its
        action); each stratum's non-speech then gets its own limit (``limits_``, label-conditional
        conformal), and ``limit_`` is the largest of them, so no one action is gated beyond ``alpha``."""
        if not (len(X) == len(is_speech) == len(groups)) or any(v is not None and len(v) != len(X)
                                                                 for v in (usable, strata)):
            raise InputError(f"{len(X)} events, {len(is_speech)} labels, {len(groups)} speakers", field="labels")
        ys = np.asarray(is_speech, dtype=bool)
        F = self.fit_features(X)
        ok = np.array([self.eligible(f) for f in F])
        if usable is not None:
            ok &= np.asarray(usable, dtype=bool)
        if not (ys & ok).any() or not (~ys & ok).any():
            raise InputError(f"the {self.WHAT} needs eligible {self.SIDES} events "
                             f"(>= {self.min_span_s} s, >= {self.min_nuclei} nuclei)", field="labels")
        g = np.asarray(groups)
        uniq = np.unique(g)
        if len(uniq) < FOLDS:
            raise InputError(f"the {self.WHAT}'s calibration needs >= {FOLDS} speakers, got {len(uniq)}",
                             field="groups")
        fold_of = dict(zip(uniq, np.random.default_rng(0).permutation(len(uniq)) % FOLDS))
        fold = np.array([fold_of[v] for v in g])
        oof = np.full(len(F), -np.inf)
        for k in range(FOLDS):
            tr, te = (fold != k) & ok, (fold == k) & ok
            if len(set(ys[tr])) < 2:
                raise InputError("a calibration fold lacks speech or non-speech: too few speakers", field="groups")
            mean, sd, w, b = self._fit_lr(F[tr], ys[tr])
            oof[te] = ((F[te] - mean) / sd) @ w + b
        if strata is None:
            self.limit_ = conformal_limit(oof[~ys], self.alpha)
        else:
            st = np.asarray(strata)
            self.limits_ = {str(v): conformal_limit(oof[~ys & (st == v)], self.alpha) for v in np.unique(st[~ys])}
            self.limit_ = max(self.limits_.values())
        self.mean_, self.scale_, self.coef_, self.intercept_ = self._fit_lr(F[ok], ys[ok])
        self.n_train_ = int(len(F))
        return self

    def score(self, A: np.ndarray) -> float:
        """The gate's log-odds that event ``A`` is speech (-inf when it is not ``eligible``)."""
        self._check()
        f = self.features(A)
        if len(f) != len(self.mean_):
            raise InputError(f"event of {A.shape[1]} front-end columns gives {len(f)} gate features, the gate "
                             f"was trained on {len(self.mean_)}", field="frames")
        if not self.eligible(f):
            return float("-inf")
        return float(((f - self.mean_) / self.scale_) @ self.coef_ + self.intercept_)

    def is_speech(self, A: np.ndarray) -> bool:
        """Whether event ``A`` is gated as speech (its score beyond the conformal limit)."""
        return self.score(A) > self.limit_

    def _check(self) -> None:
        if not hasattr(self, "coef_"):
            raise InputError(f"{self.WHAT} is not fitted: call fit()", field="speech_gate")

    # -- records (an ActionClassifier file embeds one) --------------------------------------------
    def to_record(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """(arrays, metadata) of the fitted gate."""
        self._check()
        p = self.PREFIX
        return ({f"{p}mean": self.mean_, f"{p}scale": self.scale_, f"{p}coef": self.coef_},
                {"version": self.VERSION, "fps": self.fps, "alpha": self.alpha, "min_span_s": self.min_span_s,
                 "min_nuclei": self.min_nuclei, "c": self.c, "limit": self.limit_, "intercept": self.intercept_,
                 "n_train": self.n_train_})

    @classmethod
    def _from_meta(cls, meta: Mapping[str, Any]) -> Self:
        """An unfitted gate of a record's settings."""
        return cls(fps=float(meta["fps"]), alpha=float(meta["alpha"]), min_span_s=float(meta["min_span_s"]),
                   min_nuclei=int(meta["min_nuclei"]), c=float(meta["c"]))

    @classmethod
    def from_record(cls, meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray], path: Any = None) -> Self:
        """The inverse of ``to_record``; a malformed or other-version record is a ModelFileError."""
        if meta.get("version") != cls.VERSION:
            raise ModelFileError(f"{cls.WHAT} of version {meta.get('version')}, this nsa computes "
                                 f"{cls.VERSION}: retrain the classifier", path=path, field="speech_gate")
        try:
            gate = cls._from_meta(meta)
            gate.limit_, gate.intercept_ = float(meta["limit"]), float(meta["intercept"])
            gate.n_train_ = int(meta["n_train"])
            gate.mean_, gate.scale_, gate.coef_ = (np.asarray(arrays[f"{cls.PREFIX}{k}"], dtype=float)
                                                   for k in ("mean", "scale", "coef"))
        except (KeyError, TypeError, ValueError, InputError) as e:
            raise ModelFileError(f"malformed {cls.WHAT} record: {e}", path=path, field="speech_gate") from e
        n = gate.mean_.shape[0] if gate.mean_.ndim == 1 else -1
        ok = n > cls.N_OWN and all(a.shape == (n,) and np.isfinite(a).all()
                                            for a in (gate.mean_, gate.scale_, gate.coef_))
        if not ok or not (gate.scale_ > 0).all() or np.isnan(gate.limit_) or not np.isfinite(gate.intercept_):
            raise ModelFileError(f"{cls.WHAT} arrays must be {cls.N_OWN}+ finite numbers of one length "
                                 "(scale > 0) and the limit a number",
                                 path=path, field="speech_gate")
        return gate


PREFIX_GATE_VERSION = 1
SPEECH_PREFIX_S = (0.4, 0.6, 0.8)  # onset prefixes the live path asks about (its revisions come every 0.25 s)
PREFIX_MIN_NUCLEI = 3       # the vowel-change statistics need three nuclei (``_nuclei_stats``)
PREFIX_FORMAT = "nsa-speech-prefix-gate"


class PrefixGate:
    """A speech gate on an event's onset prefixes, for the live path: one ``SpeechGate`` per
    prefix length in ``prefixes_s``, each trained on the first that-many seconds of the training
    events and conformal at ``alpha`` over the same prefixes of the non-speech (events shorter
    than a prefix are never asked about it, so they count as not gated). Live, an event grows:
    ``gated_at`` asks each prefix length once its prefix exists, and the event's first frames do
    not change as it grows, so a prefix that gated still gates at every later revision."""

    def __init__(self, fps: float = 60.0, alpha: float = 0.005, prefixes_s: Sequence[float] = SPEECH_PREFIX_S,
                 min_nuclei: int = PREFIX_MIN_NUCLEI, c: float = 0.1):
        if not prefixes_s or any(p <= 0 for p in prefixes_s) or list(prefixes_s) != sorted(set(prefixes_s)):
            raise InputError(f"prefix lengths must be increasing and positive, got {list(prefixes_s)}",
                             field="prefixes_s")
        self.fps, self.alpha, self.c = float(fps), float(alpha), float(c)
        self.prefixes_s, self.min_nuclei = tuple(float(p) for p in prefixes_s), int(min_nuclei)
        self._new_gate()  # checks alpha

    def _new_gate(self) -> SpeechGate:
        return SpeechGate(self.fps, self.alpha, min_span_s=0.0, min_nuclei=self.min_nuclei, c=self.c)

    def frames(self, prefix_s: float) -> int:
        """Event frames in a prefix of ``prefix_s`` seconds."""
        return max(3, int(round(prefix_s * self.fps)))

    def fit(self, X: Sequence[np.ndarray], is_speech: Sequence[bool], groups: Sequence[str]) -> PrefixGate:
        """As ``SpeechGate.fit``, once per prefix length on the events' first frames."""
        self.gates_ = []
        for p in self.prefixes_s:
            n = self.frames(p)
            self.gates_.append(self._new_gate().fit([A[:n] for A in X], is_speech, groups,
                                                    usable=[len(A) >= n for A in X]))
        return self

    def gated_at(self, A: np.ndarray) -> float | None:
        """The shortest prefix (s) of event ``A`` gated as speech, None when none is (nor
        any prefix longer than ``A``)."""
        if not hasattr(self, "gates_"):
            raise InputError("prefix gate is not fitted: call fit()", field="speech_gate")
        for p, gate in zip(self.prefixes_s, self.gates_):
            n = self.frames(p)
            if len(A) >= n and gate.is_speech(A[:n]):
                return p
        return None

    def save(self, path: str | Path) -> Path:
        """One artefact file (``nsa.io.arrayfile``), atomic."""
        from nsa.io.arrayfile import save_arrays

        arrays: dict[str, np.ndarray] = {}
        metas = []
        for i, gate in enumerate(self.gates_):
            a, m = gate.to_record()
            arrays.update({f"p{i}_{k}": v for k, v in a.items()})
            metas.append(m)
        return save_arrays(Path(path).with_suffix(".npz"), PREFIX_FORMAT, PREFIX_GATE_VERSION, arrays,
                           {"prefixes_s": list(self.prefixes_s), "alpha": self.alpha, "fps": self.fps,
                            "min_nuclei": self.min_nuclei, "c": self.c, "gates": metas})

    @classmethod
    def load(cls, path: str | Path) -> PrefixGate:
        """The inverse of ``save``; a malformed file is a ModelFileError naming it."""
        from nsa.io.arrayfile import load_arrays

        path = Path(path).with_suffix(".npz")
        if not path.is_file():
            raise ModelFileError("no such speech prefix gate file", path=path)
        meta, arrays = load_arrays(path, PREFIX_FORMAT, PREFIX_GATE_VERSION, what="speech prefix gate file")
        try:
            gate = cls(float(meta["fps"]), float(meta["alpha"]), tuple(meta["prefixes_s"]),
                       int(meta["min_nuclei"]), float(meta["c"]))
            metas = list(meta["gates"])
        except (KeyError, TypeError, ValueError, InputError) as e:
            raise ModelFileError(f"malformed speech prefix gate record: {e}", path=path, field="speech_gate") from e
        if len(metas) != len(gate.prefixes_s):
            raise ModelFileError(f"{len(metas)} gates for {len(gate.prefixes_s)} prefix lengths", path=path,
                                 field="gates")
        gate.gates_ = [SpeechGate.from_record(m, {k[len(f"p{i}_"):]: v for k, v in arrays.items()
                                                  if k.startswith(f"p{i}_")}, path)
                       for i, m in enumerate(metas)]
        return gate
