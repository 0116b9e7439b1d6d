"""Synthetic audio-visual performers: source-filter voice, marker kinematics, actions.

``make_corpus(out, performers=8, takes=8, seed=0)`` writes a data set folder (WAV + C3D +
manifest.csv) that :class:`nsa.dataset.Dataset` reads like any user's capture;
``default_corpus()`` builds it once into the cache. See docs/CORPUS.md.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from nsa.corpus.default import default_corpus
from nsa.corpus.versions import GENERATOR_VERSION

if TYPE_CHECKING:
    from nsa.corpus.make import generate_take, make_corpus

__all__ = ["GENERATOR_VERSION", "default_corpus", "generate_take", "make_corpus"]


def __getattr__(name: str) -> Any:
    # The generator is loaded on first use (PEP 562): finding the cached default corpus and naming
    # the generators' versions (nsa.corpus.versions) must not load it and scipy.signal.
    if name in ("generate_take", "make_corpus"):
        from nsa.corpus import make

        return getattr(make, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
