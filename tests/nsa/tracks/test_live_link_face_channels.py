"""docs/CORPUS.md's `channels` patterns for a Live Link Face take keep the 52 blendshape weights
and none of the head/eye rotations (which would otherwise enter the PCA in radians)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from nsa.arkit import ARKIT_NAMES, LIVE_LINK_POSE_NAMES
from nsa.io.mocap import Tracks, read_tracks, write_live_link

CORPUS_MD = Path(__file__).resolve().parents[3] / "docs" / "CORPUS.md"


def test_the_documented_channels_keep_the_face_and_drop_the_rotations(tmp_path: Path, rng) -> None:
    text = " ".join(CORPUS_MD.read_text(encoding="utf-8").split())
    found = re.search(r"to model the face only, give the manifest's `channels` column `([^`]+)`", text)
    assert found, "docs/CORPUS.md's Live Link Face line on the channels column"
    names = (*ARKIT_NAMES, *LIVE_LINK_POSE_NAMES)
    path = write_live_link(tmp_path / "take.csv", Tracks(names, rng.uniform(0, 1, (90, len(names))), 60.0))
    assert set(read_tracks(path).names) >= set(LIVE_LINK_POSE_NAMES)  # the rotations are in the file
    kept = read_tracks(path, found.group(1).split())
    assert len(kept.names) == 52 and not set(kept.names) & set(LIVE_LINK_POSE_NAMES), kept.names
    assert {n.lower() for n in kept.names} == {n.lower() for n in ARKIT_NAMES}
    assert np.isfinite(kept.values).all()
