"""A long replay's memory past the synthesis (session 30, C): the clip's samples are not held
through the writes and the playback unless they are played (`--play-audio`): 115 MB for ten
minutes at 48 kHz, where the motion itself is a fraction of that."""

from __future__ import annotations

import gc
import tracemalloc
from typing import Any

import numpy as np

from nsa.io.audio import save_audio
from nsa.live.replay import replay


class _AtPlay:
    """The gate, noting the memory in use when playback starts (its ``with``)."""

    def __init__(self, gate: Any):
        self._gate = gate
        self.in_use: int | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._gate, name)

    def __enter__(self) -> "_AtPlay":
        self._gate.__enter__()
        gc.collect()  # what is garbage already (ezc3d's writer leaves a cycle) is not held
        self.in_use = tracemalloc.get_traced_memory()[0]
        return self

    def __exit__(self, *exc: object) -> None:
        self._gate.__exit__(*exc)


def test_an_unplayed_clips_samples_are_let_go_before_playback(tiny_bank, tiny_retarget, rig, tmp_path) -> None:
    from nsa.cli import build_gate

    print("seed 8")
    seconds = 10
    x = 3e-4 * np.random.default_rng(8).normal(size=seconds * tiny_bank.sr)  # a quiet room: nothing to animate
    clip = save_audio(tmp_path / "room.wav", x, tiny_bank.sr)
    samples_bytes = seconds * tiny_bank.sr * 4  # float32, as load_audio gives them
    in_use, heard = {}, []
    for played in (False, True):
        gate, clock = build_gate("mock", rig)
        probe = _AtPlay(gate)
        tracemalloc.start()
        try:
            s = replay(clip, tiny_bank, tiny_retarget, probe, tmp_path / f"out{played}", paced=False,
                       frame_clock=clock, play_audio=(lambda x, sr: heard.append((x, sr))) if played else None)
        finally:
            tracemalloc.stop()
        assert s["stop_reason"] == "end of clip" and s["frames_played"] == seconds * 60
        assert probe.in_use is not None
        in_use[played] = probe.in_use
    print({k: f"{v / 1e6:.1f} MB" for k, v in in_use.items()}, f"samples {samples_bytes / 1e6:.1f} MB")
    # the player got the clip, once, at the model's rate
    assert len(heard) == 1 and heard[0][1] == tiny_bank.sr
    np.testing.assert_allclose(heard[0][0], x, atol=1 / 32768)  # as the 16-bit file holds it
    # what is played is held; what is not, is not
    assert in_use[True] - in_use[False] > 0.9 * samples_bytes, in_use
