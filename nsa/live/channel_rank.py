"""Channel-normalised scores for ranking an action's models (issue 9, channel invariance).

Under a room or a noise the action holds, but which of the action's models scores best moves:
each person-action model covers the channels its own training takes happened to get in the
corpus channel, so a model trained on noisier (or more reverberant) takes gains under noise (or
a room), and the recording's channel, not its voice, picks the performer. That is the
handset-dependent score bias of speaker recognition, and its answer is H-norm (Reynolds 1997):
per model, how its score depends on the channel, measured on impostor data, taken out before
the decision. Here the channel is a continuous descriptor of the whole recording, ``phi`` =
(its level over the tracked floor, dB; its blind RT60, s: ``nsa.hmm.compensate.snr_db`` and
``blind_rt60``), and each model's dependence on it is a slope ``b_m`` fitted on paired takes:
the per-frame log-likelihood of a training take of *another* performer of the model's action
through the corpus channel minus that of the same take dry (the default corpus without its
channel model), regressed on the descriptors' change. A model's ranking score is then its
per-frame log-likelihood minus ``b_m . (phi(recording) - phi0(action))``, ``phi0`` the median
descriptors of the action's dry training takes: the ranking the models would give the
recording were it dry. The action itself is chosen as before (``nsa.live.choose``).

Only a bank whose training takes have dry twins (the default bank, world-adapted or not) has
these slopes; another bank is refused in one line.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from nsa.errors import InputError
from nsa.hmm.compensate import blind_rt60, snr_db
from nsa.io.arrayfile import array_sha256, held_array_sha256
from nsa.live.ports import ModelBank

# rank kind -> the descriptors it normalises for (indices into ``descriptors``' output), and the
# frames its scores are on ("active": the pauses marginalised, as nsa.live.choose's rank="active")
CHANNEL_RANKS: dict[str, tuple[tuple[int, ...], str]] = {
    "channel": ((0, 1), "all"), "channel-snr": ((0,), "all"), "channel-active": ((0, 1), "active")}
PerFrame = Callable[[str, np.ndarray], float]  # (model, features) -> the ranking's per-frame score


def descriptors(A: np.ndarray, bank: ModelBank) -> np.ndarray:
    """A recording's channel descriptors from its features: (SNR over the floor dB, blind RT60 s;
    NaN where it has no free decay)."""
    return np.array([snr_db(A), blind_rt60(A, bank.features, bank.fps)])


@dataclass(frozen=True)
class ChannelNorm:
    """Per model its slopes on the descriptors ``dims`` (nats per frame per unit), per action the
    dry reference descriptors."""
    dims: tuple[int, ...]
    slopes: Mapping[str, np.ndarray]
    reference: Mapping[str, np.ndarray]

    def correction(self, name: str, action: str, phi: np.ndarray) -> float:
        """What the recording's channel adds to model ``name``'s per-frame score, against dry."""
        d = np.asarray(phi, dtype=float) - self.reference[action]
        d[~np.isfinite(d)] = 0.0  # no free decay (here or in every dry take): no room evidence
        return float(self.slopes[name] @ d[list(self.dims)])


@dataclass(frozen=True)
class _Pairs:
    """Per action, its training takes' owners, descriptor changes (wet - dry, NaN where either
    has no free decay) and per model the per-frame score changes; its dry reference."""
    owners: Mapping[str, list[str]]
    dphi: Mapping[str, np.ndarray]
    shifts: Mapping[str, dict[str, np.ndarray]]
    reference: Mapping[str, np.ndarray]


def _pairs(bank: ModelBank, dry: Mapping[str, Sequence[np.ndarray]], per_frame: PerFrame) -> _Pairs:
    takes: dict[str, list[tuple[str, np.ndarray, np.ndarray]]] = {}  # action -> (owner, wet, dry)
    for n in bank.names:
        m, e = bank.model(n), bank.entries[n]
        bounds = np.cumsum([0, *np.asarray(m.lengths_, dtype=np.int64)])
        wet = [m.train_audio_[a:b] for a, b in zip(bounds[:-1], bounds[1:])]
        if e.action is None or n not in dry or [len(a) for a in dry[n]] != [len(a) for a in wet]:
            raise InputError(f"model {n!r} has no dry twin of each training take (a channel ranking "
                             "needs the default bank's corpus)", field="rank")
        takes.setdefault(e.action, []).extend((n, w, d) for w, d in zip(wet, dry[n]))
    owners, dphi, shifts, reference = {}, {}, {}, {}
    for action, tk in takes.items():
        names = [n for n in bank.names if bank.entries[n].action == action]
        phi_w = np.array([descriptors(w, bank) for _, w, _ in tk])
        phi_d = np.array([descriptors(d, bank) for _, _, d in tk])
        owners[action] = [o for o, _, _ in tk]
        dphi[action] = phi_w - phi_d
        reference[action] = np.array([np.median(c[np.isfinite(c)]) if np.isfinite(c).any() else np.nan
                                      for c in phi_d.T])
        shifts[action] = {n: np.array([per_frame(n, w) - per_frame(n, d) for _, w, d in tk]) for n in names}
    return _Pairs(owners, dphi, shifts, reference)


def fit_channel_norm(bank: ModelBank, dry: Mapping[str, Sequence[np.ndarray]], kind: str,
                     per_frame: PerFrame | None = None) -> ChannelNorm:
    """The slopes and references from ``dry``: per model, its training takes' features without
    the corpus channel, in the order of its training takes (``AVHMM.lengths_``); ``per_frame``:
    the score the ranking uses (default: the forward log-likelihood per frame)."""
    dims = _dims(kind)
    return _fit(bank, _pairs(bank, dry, per_frame or _all_frames(bank)), dims)


def _all_frames(bank: ModelBank) -> PerFrame:
    return lambda n, A: bank.model(n).score(A) / max(len(A), 1)


def _dims(kind: str) -> tuple[int, ...]:
    if kind not in CHANNEL_RANKS:
        raise InputError(f"expected a channel rank {tuple(CHANNEL_RANKS)}, got {kind!r}", field="rank")
    return CHANNEL_RANKS[kind][0]


def _fit(bank: ModelBank, pairs: _Pairs, dims: tuple[int, ...]) -> ChannelNorm:
    slopes: dict[str, np.ndarray] = {}
    for action, by_model in pairs.shifts.items():
        # a take without a free decay dry or wet: no change of RT60 known, none assumed
        dphi = np.nan_to_num(pairs.dphi[action])[:, list(dims)]
        for n, y in by_model.items():
            # impostor takes only (H-norm): another performer's voice through the channel
            other = [i for i, o in enumerate(pairs.owners[action]) if bank.entries[o].person != bank.entries[n].person]
            X = np.column_stack([np.ones(len(other)), dphi[other]])
            slopes[n] = np.linalg.lstsq(X, y[other], rcond=None)[0][1:]
    return ChannelNorm(dims, slopes, pairs.reference)


_PAIRS: dict[tuple[str, str], _Pairs] = {}
# the audio HMM a model's scores come from (``AVHMM.score``): small, hashed on every call
_EMISSIONS = ("startprob_", "transmat_", "audio_means_", "audio_covars_")


def norm_key(bank: ModelBank) -> str:
    """What ``channel_norm``'s fit reads of ``bank``, by content: its rate, frame rate and front
    end (the dry twins' features), per model its name, person and action, its training takes
    (the wet side) and its audio emissions (its scores), so another bank, or one adapted in
    place, gets another key and the same bank loaded twice the same one."""
    h = hashlib.sha256(f"{bank.sr} {bank.fps} {bank.features}".encode())
    for n in bank.names:
        m, e = bank.model(n), bank.entries[n]
        h.update(f"{n}:{e.person}:{e.action}:{held_array_sha256(m.train_audio_)}:{array_sha256(np.asarray(m.lengths_))}".encode())
        for k in _EMISSIONS:
            if hasattr(m, k):
                h.update(f"{k}:{array_sha256(np.asarray(getattr(m, k)))};".encode())
    return h.hexdigest()


def channel_norm(bank: ModelBank, kind: str, per_frame: PerFrame | None = None) -> ChannelNorm:
    """``fit_channel_norm`` on the default corpus's dry takes, once per process per bank content
    (``norm_key``) and frames (``per_frame``: the score on the kind's frames; default all of them)."""
    dims, key = _dims(kind), (norm_key(bank), CHANNEL_RANKS[kind][1])
    if key not in _PAIRS:
        _PAIRS[key] = _pairs(bank, dry_twins(bank), per_frame or _all_frames(bank))
    return _fit(bank, _PAIRS[key], dims)


_DRY: dict[tuple[int, float, str], list[tuple[tuple[str, str, int], np.ndarray]]] = {}


def dry_takes(bank: ModelBank) -> list[tuple[tuple[str, str, int], np.ndarray]]:
    """The default corpus's takes without its channel model, ((performer, action, take), features
    as replay computes them), in the corpus's order; once per process."""
    from nsa.corpus.default import default_corpus
    from nsa.dataset import Dataset
    from nsa.io.audio import resample

    key = (int(bank.sr), float(bank.fps), repr(bank.features))
    if key not in _DRY:
        ds = Dataset.load(default_corpus(channel="none"))
        out = []
        for rec in ds.takes:
            tk = ds.load_take(rec)
            x = np.asarray(tk.audio, dtype=np.float64) if tk.sr == bank.sr else resample(tk.audio, tk.sr, bank.sr)
            out.append(((rec.performer, rec.action, rec.take), bank.audio_features(x)))
        _DRY[key] = out
    return _DRY[key]


def dry_twins(bank: ModelBank) -> dict[str, list[np.ndarray]]:
    """Per model of ``bank`` the dry takes of its person and action, in take order (the order
    the bank was trained in)."""
    by: dict[tuple[str, str], list[tuple[int, np.ndarray]]] = {}
    for (person, action, take), A in dry_takes(bank):
        by.setdefault((person, action), []).append((take, A))
    out = {}
    for n in bank.names:
        e = bank.entries[n]
        if e.person is not None and e.action is not None and (e.person, e.action) in by:
            out[n] = [A for _, A in sorted(by[(e.person, e.action)], key=lambda t: t[0])]
    return out
