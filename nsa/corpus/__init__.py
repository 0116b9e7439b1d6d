"""Synthetic audio-visual performers: source-filter voice, marker kinematics, actions.

``make_corpus(out, performers=8, takes=8, seed=0)`` writes a data set folder (WAV + C3D +
manifest.csv) that :class:`nsa.dataset.Dataset` reads like any user's capture;
``default_corpus()`` builds it once into the cache. See docs/CORPUS.md.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from nsa.corpus.make import GENERATOR_VERSION, default_corpus, generate_take, make_corpus

__all__ = ["GENERATOR_VERSION", "default_corpus", "generate_take", "make_corpus"]


def __getattr__(name: str) -> Any:
    # Loaded on first use (PEP 562): importing a light module of the package (the voice world's
    # version numbers, nsa.corpus.world_version) must not load the generator and scipy.signal.
    if name in __all__:
        from nsa.corpus import make

        return getattr(make, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
