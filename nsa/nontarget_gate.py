"""A cough-and-sigh gate: "is this event a cough or a sigh?" after the action classifier.

Coughs and sighs are what a new user tries after speech, and the default classifier, which
knows four actions, animates them as sneezes, laughs and yawns (docs/results/classifier_open_set.md).
The speech gate (``nsa.speech_gate``) cannot take them: it asks for many syllables over 0.8 s.
This gate is built as the speech gate is, a logistic regression with a split-conformal limit on
the targets' speaker-disjoint out-of-fold scores, once per kind of sound (``KINDS``): the voice
world's coughs, and its sighs (``nsa.corpus.nontarget``: the same speakers, synthesiser and
channel as the world's actions, their phases from the physiology), each against the world's
action takes and the bank's. A cough is built like a sneeze without its build-up and a sigh like
a yawn, so one regression for both (or one limit for every action) would be set by the closest
pair: each kind's limit is **label-conditional** (Mondrian conformal; Vovk et al. 2005): an event
the classifier calls action ``a`` is gated when a kind's score passes what that kind's
regression gives the world's ``a`` takes at ``alpha`` (``limits_``). So on the synthetic targets
an action is gated with probability at most ``alpha`` per kind, whatever the other actions look like.

Features (``FEATURE_SETS``): ``clip``, the action classifier's event statistics
(``nsa.classify_features.clip_features``: level-independent; the cepstral summary, envelope,
modulation and flux); ``clip+speech`` adds the speech gate's own (nuclei, their rate and vowel
change, modulation shares, periodicity, pauses), which read a cough bout's rhythm against a
laugh's calls. Every event is eligible: a cough is short.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Self

import numpy as np

from nsa.classify_features import clip_features
from nsa.errors import InputError, ModelFileError
from nsa.speech_gate import FEATURE_NAMES, SpeechGate, speech_features

NONTARGET_GATE_VERSION = 1  # bump whenever the features or the decision change
FEATURE_SETS: tuple[str, ...] = ("clip", "clip+speech")
KINDS: tuple[str, ...] = ("cough", "sigh")


def nontarget_features(A: np.ndarray, fps: float, feature_set: str = "clip") -> np.ndarray:
    """The gate's features of event ``A`` (front-end frames, T >= 3) in ``feature_set``."""
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] < 3 or A.shape[1] < 7 or not np.isfinite(A).all():
        raise InputError(f"expected finite front-end frames (T >= 3, D >= 7), got shape {A.shape}", field="frames")
    f = clip_features(A, fps)
    if feature_set == "clip+speech":
        f = np.concatenate([f, speech_features(A, fps)[:len(FEATURE_NAMES)]])
    return f


class KindGate(SpeechGate):
    """One kind's regression: ``SpeechGate``'s fit and limit on ``nontarget_features``, every
    event eligible; fitted with ``strata`` (the negatives' actions) it has one limit per action."""

    VERSION = NONTARGET_GATE_VERSION
    PREFIX = "ntgate_"
    WHAT = "cough-and-sigh gate"
    SIDES = "cough-or-sigh and target"
    N_OWN = 0

    def __init__(self, fps: float = 60.0, alpha: float = 0.005, feature_set: str = "clip", c: float = 0.1):
        if feature_set not in FEATURE_SETS:
            raise InputError(f"unknown gate features {feature_set!r}; expected one of {FEATURE_SETS}",
                             field="feature_set")
        super().__init__(fps, alpha, min_span_s=0.0, min_nuclei=0, c=c)
        self.feature_set = feature_set

    def features(self, A: np.ndarray) -> np.ndarray:
        return nontarget_features(A, self.fps, self.feature_set)

    def feature_key(self) -> tuple[Any, ...]:
        return (*super().feature_key(), self.feature_set)

    def eligible(self, f: np.ndarray) -> bool:
        return True

    @classmethod
    def _from_meta(cls, meta: Mapping[str, Any]) -> Self:
        return cls(fps=float(meta["fps"]), alpha=float(meta["alpha"]), feature_set=str(meta["feature_set"]),
                   c=float(meta["c"]))


class NontargetGate:
    """One ``KindGate`` per kind of ``KINDS`` (module docstring). ``alpha``: each kind's budget of
    an action's targets gated; ``c``: the regressions' inverse L2 strength."""

    def __init__(self, fps: float = 60.0, alpha: float = 0.005, feature_set: str = "clip", c: float = 0.1):
        KindGate(fps, alpha, feature_set, c)  # checks the settings
        self.fps, self.alpha, self.feature_set, self.c = float(fps), float(alpha), feature_set, float(c)

    def fit(self, X: Sequence[np.ndarray], labels: Sequence[str], groups: Sequence[str],
            sources: Sequence[str] | None = None) -> NontargetGate:
        """``X``: events' frames; ``labels``: each one's action (a negative) or kind (``KINDS``: a
        positive); ``groups``: its speaker (speaker-disjoint calibration folds); ``sources``
        (default one): where each came from (a world version): an action's limit is then the
        largest of its sources' own, so a source whose takes lie far from a kind does not pull
        the limit into another's tail. Each kind's regression learns that kind against every
        action event; other kinds are left out of it."""
        lab = np.asarray(labels)
        src = np.asarray(sources if sources is not None else [""] * len(lab))
        if len(lab) != len(X) or len(src) != len(X):
            raise InputError(f"{len(X)} events, {len(lab)} labels, {len(src)} sources", field="labels")
        neg = ~np.isin(lab, KINDS)
        self.gates_: dict[str, KindGate] = {}
        for kind in KINDS:
            m = np.flatnonzero(neg | (lab == kind)).tolist()
            if not (lab[m] == kind).any():
                continue
            gate = KindGate(self.fps, self.alpha, self.feature_set, self.c).fit(
                [X[i] for i in m], lab[m] == kind, [groups[i] for i in m],
                strata=[f"{s}|{v}" for s, v in zip(src[m], lab[m])])
            per = gate.limits_
            gate.limits_ = {a: max(v for k, v in per.items() if k.split("|")[1] == a)
                            for a in dict.fromkeys(k.split("|")[1] for k in per)}
            self.gates_[kind] = gate
        if not self.gates_:
            raise InputError(f"the cough-and-sigh gate needs events of at least one of {KINDS}", field="labels")
        return self

    def gated(self, A: np.ndarray, label: str) -> str | None:
        """The kind event ``A``, which the classifier calls ``label``, is gated as (the first whose
        score passes that action's limit), None when none is (or ``label`` is no action it knows)."""
        self._check()
        for kind, gate in self.gates_.items():
            if label in gate.limits_ and gate.score(A) > gate.limits_[label]:
                return kind
        return None

    def _check(self) -> None:
        if not hasattr(self, "gates_"):
            raise InputError("cough-and-sigh gate is not fitted: call fit()", field="nontarget_gate")

    # -- records (an ActionClassifier file embeds one) --------------------------------------------
    def to_record(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """(arrays, metadata) of the fitted gate."""
        self._check()
        arrays: dict[str, np.ndarray] = {}
        metas = {}
        for kind, gate in self.gates_.items():
            a, m = gate.to_record()
            arrays.update({f"{kind}_{k}": v for k, v in a.items()})
            metas[kind] = {**m, "feature_set": gate.feature_set, "limits": gate.limits_}
        return arrays, {"version": NONTARGET_GATE_VERSION, "fps": self.fps, "alpha": self.alpha,
                        "feature_set": self.feature_set, "c": self.c, "gates": metas}

    @classmethod
    def from_record(cls, meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray], path: Any = None) -> NontargetGate:
        """The inverse of ``to_record``; a malformed or other-version record is a ModelFileError."""
        if meta.get("version") != NONTARGET_GATE_VERSION:
            raise ModelFileError(f"cough-and-sigh gate of version {meta.get('version')}, this nsa computes "
                                 f"{NONTARGET_GATE_VERSION}: retrain the classifier", path=path, field="nontarget_gate")
        try:
            gate = cls(float(meta["fps"]), float(meta["alpha"]), str(meta["feature_set"]), float(meta["c"]))
            gate.gates_ = {}
            for kind, m in dict(meta["gates"]).items():
                if kind not in KINDS:
                    raise ValueError(f"unknown kind {kind!r}")
                g = KindGate.from_record(m, {k[len(kind) + 1:]: v for k, v in arrays.items()
                                             if k.startswith(f"{kind}_")}, path)
                g.limits_ = {str(a): float(v) for a, v in dict(m["limits"]).items()}
                gate.gates_[kind] = g
        except (KeyError, TypeError, ValueError, InputError) as e:
            raise ModelFileError(f"malformed cough-and-sigh gate record: {e}", path=path, field="nontarget_gate") from e
        if not gate.gates_ or any(np.isnan(v) for g in gate.gates_.values() for v in g.limits_.values()):
            raise ModelFileError("cough-and-sigh gate record without gates, or with a NaN limit", path=path,
                                 field="nontarget_gate")
        return gate
