"""What a live session keeps: one record per event, the session's result, and (``--record``) the
audio it heard and the servo angles it sent, saved as audio.wav + servos.csv + session.json.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nsa import __version__
from nsa.io.atomic import write_text
from nsa.io.audio import save_audio
from nsa.io.jsonable import finite, json_default
from nsa.io.servocsv import write_servo_csv


@dataclass
class EventRecord:
    """One event: where it started and ended (frames), what animated it, every choice made."""
    onset_frame: int
    offset_frame: int | None = None
    action: str | None = None
    model: str | None = None
    confidence: float = 0.0
    revisions: int = 0
    choices: list[dict[str, Any]] = field(default_factory=list)
    # of the frames so far outside the animating model's audio, at its last choice (None: not animated)
    ood_fraction: float | None = None
    synthesis: str | None = None   # "avhmm+", or "fallback:state_means" far outside the model's audio
    # the onset prefix (s) on which the speech prefix gate took the event for a person talking
    # (None: it did not, or no prefix gate ran)
    speech_prefix_s: float | None = None

    def to_dict(self, fps: float) -> dict[str, Any]:
        onset = self.onset_frame / fps
        offset = None if self.offset_frame is None else self.offset_frame / fps
        # start_s / end_s: the same span under replay's and synth's names, so one reader takes
        # every command's events (onset_s / offset_s stay: keys are only added)
        return {"onset_s": onset, "offset_s": offset, "start_s": onset, "end_s": offset,
                "action": self.action, "model": self.model, "confidence": self.confidence,
                "revisions": self.revisions, "choices": self.choices,
                "ood_fraction": self.ood_fraction, "synthesis": self.synthesis,
                "speech_prefix_s": self.speech_prefix_s}


@dataclass
class LiveResult:
    """How a session ended; ``to_json()`` is the ``nsa live --json`` / ``--stats`` document."""
    stop_reason: str
    frames: int
    seconds: float
    events: list[dict[str, Any]]
    stats: dict[str, Any]
    recording: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {"stop_reason": self.stop_reason, "frames": self.frames, "seconds": self.seconds,
                "events": self.events, "stats": self.stats, "recording": self.recording,
                "nsa_version": __version__}  # the --stats file too: which nsa wrote it


class Recording:
    """The audio a session heard and, per frame, the servo angles the gate wrote (NaN: not sent)."""

    def __init__(self, servo_names: tuple[str, ...], sr: int, fps: float):
        self.servo_names = servo_names
        self.sr, self.fps = sr, fps
        self._audio: list[np.ndarray] = []
        self._servos: list[np.ndarray] = []

    def add_audio(self, block: np.ndarray) -> None:
        if len(block):
            self._audio.append(block.copy())

    def add_frame(self, sent: np.ndarray) -> None:
        self._servos.append(sent.copy())

    def servos(self) -> np.ndarray:
        """(T, n) rad in ``servo_names`` order."""
        return np.asarray(self._servos, dtype=float).reshape(-1, len(self.servo_names))

    def save(self, folder: str | Path, events: list[dict[str, Any]], stats: Mapping[str, Any]) -> Path:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        audio = np.concatenate(self._audio) if self._audio else np.zeros(0, np.float32)
        save_audio(folder / "audio.wav", audio, self.sr)
        write_servo_csv(folder / "servos.csv", self.servo_names, self.servos(), self.fps)
        write_text(folder / "session.json", json.dumps(finite({"events": events, "stats": stats, "nsa_version": __version__}), indent=2,
                                                       default=json_default, allow_nan=False))
        return folder
