"""Synthetic audio-visual performers: source-filter voice, marker kinematics, actions.

``make_corpus(out, performers=8, takes=8, seed=0)`` writes a data set folder (WAV + C3D +
manifest.csv) that :class:`nsa.dataset.Dataset` reads like any user's capture;
``default_corpus()`` builds it once into the cache. See docs/CORPUS.md.
"""

from nsa.corpus.make import GENERATOR_VERSION, default_corpus, generate_take, make_corpus

__all__ = ["GENERATOR_VERSION", "default_corpus", "generate_take", "make_corpus"]
