"""Figures of the foundation: a take's spectrogram above its first PCA parameters (the paper's
Figure 3) and a marker view. matplotlib is imported lazily with the Agg backend."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from nsa.io.atomic import atomic_path
from nsa.markers import MARKER_GROUPS

if TYPE_CHECKING:
    from nsa.dataset import TakeData
    from nsa.prep.pipeline import Preprocessor


def show_take(take: TakeData, prep: Preprocessor, out: str | Path, n_params: int = 3) -> dict:
    """Write a PNG of ``take``: spectrogram, first ``n_params`` PCA parameters, markers (front
    and side views of the normalised face, each marker's path over the take). Returns a summary."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.signal import spectrogram

    X = prep.normalise_markers(take.markers, take.performer)
    V = prep.pca_.transform(X.reshape(len(X), -1))
    k = min(n_params, V.shape[1])
    t_motion = np.arange(take.n_frames) / take.fps
    f, ts, S = spectrogram(take.audio, fs=take.sr, nperseg=1024, noverlap=1024 - take.sr // 200)

    fig = plt.figure(figsize=(12, 7.5), layout="constrained")
    grid = fig.add_gridspec(k + 2, 3, width_ratios=[2.2, 1, 1])
    ax = fig.add_subplot(grid[:2, 0])
    mesh = ax.pcolormesh(ts, f / 1000, 10 * np.log10(S + 1e-12), shading="auto", cmap="magma",
                         vmin=-110, vmax=-20)
    fig.colorbar(mesh, ax=ax, label="power (dB re 1/Hz)", pad=0.01)
    ax.set_ylim(0, 10)
    ax.set_ylabel("frequency (kHz)")
    ax.set_title("spectrogram of the audio")
    tracks = bool(getattr(take, "channels", ()))
    fig.suptitle(f"Take {take.take_id}: {take.action} by {take.performer} ({take.record.sex or 'sex unknown'}), "
                 f"{take.n_frames / take.fps:.2f} s at {take.fps:g} fps — audio, first {k} PCA parameters of "
                 + ("the normalised tracks, every channel over the take" if tracks else
                    "the normalised markers, marker paths over the take (dots: the mean face)"), fontsize=10)
    ax.set_xlim(0, t_motion[-1])
    for i in range(k):
        a = fig.add_subplot(grid[2 + i, 0], sharex=ax)
        a.plot(t_motion, V[:, i], lw=1.2)
        ratio = prep.pca_.explained_variance_ratio_[i]
        a.set_ylabel(f"PC{i + 1} ({'scaled' if tracks else 'mm'})\n{100 * ratio:.0f}% of var.")
        if i == k - 1:
            a.set_xlabel("time (s)")
    if tracks:  # no geometry to draw: the channels as an image over time
        a = fig.add_subplot(grid[:, 1:])
        C = len(take.channels)
        im = a.imshow(X[:, :, 0].T, aspect="auto", origin="lower", cmap="viridis", interpolation="nearest",
                      extent=(0, t_motion[-1], -0.5, C - 0.5))
        a.set_yticks(range(C), take.channels, fontsize=6)
        a.set_xlabel("time (s)")
        a.set_title("channels, identity-normalised", fontsize=9)
        fig.colorbar(im, ax=a, label="value (the channels' own units)", pad=0.01)
    for col, (ax_i, name) in enumerate(() if tracks else ((0, "front (x, y)"), (2, "side (z, y)")), start=1):
        a = fig.add_subplot(grid[:, col])
        for g, (group, names) in enumerate(MARKER_GROUPS.items()):
            idx = [take.marker_names.index(n) for n in names if n in take.marker_names]  # a reduced set's own
            if not idx:
                continue
            color = f"C{g}"
            for j in idx:
                a.plot(X[:, j, ax_i], X[:, j, 1], lw=0.6, alpha=0.6, color=color)
            a.scatter(prep.mean_face_[idx, ax_i], prep.mean_face_[idx, 1], s=12, label=group, color=color)
        a.set_aspect("equal")
        a.set_title(f"markers, {name}", fontsize=9)
        a.set_xlabel("x, the performer's left (mm)" if ax_i == 0 else "z, out of the face (mm)")
        a.set_ylabel("y, up (mm)")
        if col == 1:
            a.invert_xaxis()  # the performer's left on the viewer's right, as facing them
            a.legend(fontsize=7, loc="lower left")
    with atomic_path(out, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return {"take": take.take_id, "output": str(out), "frames": take.n_frames,
            "pca_components": int(V.shape[1]), "duration_s": take.n_frames / take.fps}


def corpus_show(take: str | Path, output: str | Path, data: str | Path | None = None) -> dict:
    """``nsa corpus show``: resolve the take, fit the preprocessor on its performer's takes, plot."""
    from nsa.dataset import resolve_take
    from nsa.prep.pipeline import Preprocessor
    from nsa.prep.tracks import TracksPreprocessor, take_channels

    ds, rec = resolve_take(take, data)
    takes = ds.load_takes(ds.select(performers=[rec.performer]))
    prep = TracksPreprocessor().fit(takes) if take_channels(takes) else Preprocessor().fit(takes)
    return show_take(next(t for t in takes if t.take_id == rec.take_id), prep, output)
