"""Training takes as the HMMs see them: PCA parameters ``V``, MFCCs ``A``, the normalised
ground-truth markers and the head pose alignment removed, frame for frame, with the take's
performer, sex and action."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from nsa.config import load_model_config
from nsa.errors import InputError
from nsa.features import MfccConfig, mfcc
from nsa.markers import MARKER_NAMES
from nsa.prep.headpose import head_pose
from nsa.prep.pipeline import check_markers_match


@dataclass(frozen=True)
class PreparedTake:
    take_id: str
    performer: str
    sex: str
    action: str
    V: np.ndarray  # (T, d) PCA parameters
    A: np.ndarray  # (T, D) MFCCs
    X: np.ndarray  # (T, M, 3) aligned, identity-normalised markers (mm), or (T, C, 1) tracks: the ground truth
    head: np.ndarray | None = None  # (T, 6) head pose relative to the take's neutral head

    @property
    def n_frames(self) -> int:
        return len(self.V)


def features_config(config: MfccConfig | Mapping[str, Any] | None = None) -> MfccConfig:
    """The ``[features]`` section of config/model.toml (or ``config``) as an MfccConfig."""
    if isinstance(config, MfccConfig):
        return config
    if config is None:
        config = load_model_config()["features"]
    return MfccConfig.from_mapping(config)


def audio_features(samples: np.ndarray, sr: int, fps: float, config: MfccConfig,
                   n_frames: int | None = None) -> np.ndarray:
    """The one way the core turns audio into the HMMs' features (``nsa.features.mfcc``)."""
    return mfcc(samples, sr, fps, n_frames=n_frames, config=config)


def prepare_takes(takes: Sequence[Any], preprocessor: Any, config: MfccConfig,
                  offsets: Mapping[str, np.ndarray] | None = None) -> list[PreparedTake]:
    """``TakeData`` → ``PreparedTake`` through a fitted preprocessor.

    A performer the preprocessor was not fitted on needs an identity shift: pass it in
    ``offsets`` (see :func:`unseen_offsets`), else the take's own mean would be used.
    """
    out = []
    model_markers = getattr(preprocessor, "markers_", None)  # a tracks preprocessor has channels instead
    model_align = getattr(preprocessor, "align_", None)
    for tk in takes:
        if model_markers is not None:
            check_markers_match(getattr(tk, "marker_names", MARKER_NAMES), model_markers, f"take {tk.take_id}")
        if model_align is not None and getattr(tk, "align", "skull") != model_align:
            raise InputError(f"take {tk.take_id} has align = {getattr(tk, 'align', 'skull')!r} but the model was "
                             f"trained on takes with align = {model_align!r} (the capture mapping's align)",
                             field="align")
        aligned, pose = preprocessor.align(tk.markers)
        if offsets is not None and tk.performer in offsets:
            X = aligned + offsets[tk.performer][None]
        else:
            X = aligned + preprocessor.offset_for(tk.performer, aligned)[None]
        V = preprocessor.pca_.transform(X.reshape(len(X), -1))
        A = audio_features(tk.audio, tk.sr, tk.fps, config, n_frames=len(X))
        if len(A) != len(V):
            raise InputError(f"audio gives {len(A)} frames but motion {len(V)}", field=tk.take_id)
        # A tracks take has no head pose (nsa.prep.tracks: align is the identity).
        out.append(PreparedTake(tk.take_id, tk.performer, tk.record.sex, tk.action, V, A, X,
                                None if pose is None else head_pose(pose.R, pose.t, tk.fps)))
    return out


def unseen_offsets(takes: Sequence[Any], preprocessor: Any) -> dict[str, np.ndarray]:
    """Identity shifts of performers the preprocessor has not seen, from all their takes' frames."""
    frames: dict[str, list[np.ndarray]] = {}
    for tk in takes:
        if tk.performer not in preprocessor.performers_:
            frames.setdefault(tk.performer, []).append(preprocessor.align(tk.markers)[0])
    return {p: preprocessor.offset_for(p, np.concatenate(fs)) for p, fs in frames.items()}
