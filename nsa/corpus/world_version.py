"""The voice world's version numbers (``nsa.corpus.voice_world``), kept apart from its generator:
the caches of the default classifier and the world-adapted bank key on them, and naming them must
not import the synthesiser (scipy.signal and scipy.stats: ~1 s of every `nsa replay`, `nsa live`
and `nsa synth` start)."""

WORLD_VERSION = 4  # bump whenever the generated world would change (3: drafts of 4, never shipped)
WORLD_VERSIONS = (4, 5, 6)  # what world_take can generate (5: ``_spectral_motion`` on top of 4; 6: 5 with
# a normal voice source, ``sample_speaker``; neither shipped)
SPEECH_VERSION = 1  # bump whenever world_speech would change (the action takes have WORLD_VERSION)
