"""config/live.toml: the live path's settings (detection, selection, blending, idle motion),
read through the one strict loader (``nsa.config``): an unknown key or a bad value is an
InputError naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nsa.config import SYNTH_METHODS, Field, ListOf, MapOf, Table, load
from nsa.errors import InputError
from nsa.hmm.synth import SynthOptions, options_for
from nsa.live.events import EventDetector
from nsa.paths import CONFIG_DIR

log = logging.getLogger(__name__)

LIVE_CONFIG = CONFIG_DIR / "live.toml"

_SECONDS = Field(float, min=0.0)
# Keys without a default stay absent, so LiveConfig and EventDetector keep the one copy of each.
LIVE_SCHEMA = Table({
    "audio": Table({"blocksize": Field(int, min=1), "ring_seconds": Field(float, gt=0.0)}),
    "synth": Table({"lag": Field(int, min=0), "method": Field(str, choices=SYNTH_METHODS)}),
    "detect": Table({"on_db": Field(float, min=0.0), "off_db": Field(float, min=0.0),
                     "attack_s": _SECONDS, "hangover_s": _SECONDS, "min_event_s": _SECONDS,
                     "max_event_s": Field(float, gt=0.0), "floor_window_s": Field(float, gt=0.0),
                     "floor_percentile": Field(float, min=0.0, max=100.0),
                     "mute_s": _SECONDS, "gate_hold_s": _SECONDS, "mute_settle_s": _SECONDS,
                     "level_s": Field(float, min=0.0, max=1.0), "floor_dip_s": _SECONDS}),
    "select": Table({"provisional_s": _SECONDS, "first_s": _SECONDS, "revise_s": _SECONDS, "settle_s": _SECONDS,
                     "bank_weight": Field(float, min=0.0),
                     "min_confidence": Field(float, min=0.0, max=1.0), "speech_prefix_gate": Field(bool),
                     "background_gate": Field(bool)}),
    "blend": Table({"in_s": _SECONDS, "out_s": _SECONDS, "switch_s": _SECONDS, "gesture_s": _SECONDS}),
    "output": Table({"rate_hz": Field(float, min=0.0, max=1000.0), "delay_s": Field(float, min=0.0, max=0.1),
                     "realtime_priority": Field(bool)}),
    "idle": Table({"enabled": Field(bool), "breath_period_s": Field(float, gt=0.0),
                   "breath": MapOf(Field(float)), "blink_every_s": ListOf(_SECONDS, min_len=2, max_len=2),
                   "blink_s": Field(float, gt=0.0), "blink": MapOf(Field(float)), "seed": Field(int, min=0),
                   "stream_rest": Field(str, choices=("idle", "zero", "omit")),
                   "stream_breath": MapOf(Field(float, min=0.0, max=1.0)),
                   "stream_blink": MapOf(Field(float, min=0.0, max=1.0))}),
})
# config/live.toml [section] key -> LiveConfig field, where the names differ.
_FIELD_OF = {("blend", "in_s"): "blend_in_s", ("blend", "out_s"): "blend_out_s",
             ("blend", "switch_s"): "blend_switch_s", ("blend", "gesture_s"): "blend_gesture_s",
             ("idle", "enabled"): "idle", ("output", "rate_hz"): "output_hz",
             ("output", "delay_s"): "output_delay_s", ("output", "realtime_priority"): "output_realtime"}


@dataclass(frozen=True)
class LiveConfig:
    """config/live.toml; see the comments there."""
    blocksize: int = 256
    ring_seconds: float = 2.0
    lag: int = 8
    method: str = "avhmm+"
    detect: dict[str, float] = field(default_factory=dict)
    provisional_s: float = 0.0
    first_s: float = 0.15
    revise_s: float = 0.25
    settle_s: float = 1.0
    bank_weight: float = 0.0
    min_confidence: float = 0.35
    speech_prefix_gate: bool = False
    background_gate: bool = False
    blend_in_s: float = 0.12
    blend_out_s: float = 0.35
    blend_switch_s: float = 0.2
    blend_gesture_s: float = 0.06
    idle: bool = True
    breath_period_s: float = 4.0
    breath: dict[str, float] = field(default_factory=dict)
    blink_every_s: tuple[float, float] = (2.5, 6.0)
    blink_s: float = 0.5
    blink: dict[str, float] = field(default_factory=dict)
    seed: int = 0
    stream_rest: str = "idle"
    stream_breath: dict[str, float] = field(default_factory=dict)
    stream_blink: dict[str, float] = field(default_factory=dict)
    output_hz: float = 0.0
    output_delay_s: float = 0.0
    output_realtime: bool = True

    def __post_init__(self) -> None:  # overrides (``load(lag=...)``) are checked like the file
        if self.lag < 0:
            raise InputError(f"expected lag >= 0 frames, got {self.lag}", field="synth.lag")
        if self.method not in SYNTH_METHODS:
            raise InputError(f"expected one of {', '.join(SYNTH_METHODS)}, got {self.method!r}",
                             field="synth.method")

    @classmethod
    def load(cls, path: str | Path | None = None, **overrides: Any) -> LiveConfig:
        """config/live.toml (or ``path``), then ``overrides`` by field name."""
        path = Path(path or LIVE_CONFIG)
        doc = load(path, LIVE_SCHEMA)
        kwargs: dict[str, Any] = {"detect": doc["detect"]}
        for section in ("audio", "synth", "select", "blend", "idle", "output"):
            for key, value in doc[section].items():
                kwargs[_FIELD_OF.get((section, key), key)] = value
        if "blink_every_s" in kwargs:
            kwargs["blink_every_s"] = tuple(kwargs["blink_every_s"])
        try:
            EventDetector(**doc["detect"])  # cross-field checks (on_db > off_db)
        except InputError as e:
            raise InputError(str(e), path=path) from e
        return dataclasses.replace(cls(**kwargs), **overrides)

    def synth_options(self) -> SynthOptions:
        """avhmm+ (the measured better method) when the lag covers its look-ahead, else the paper's."""
        options = options_for(self.method)
        if self.method == "avhmm+" and self.lag < options.context + options.smooth:
            log.warning("lag %d frames is shorter than avhmm+'s look-ahead (%d frames): using the "
                        "paper's avhmm", self.lag, options.context + options.smooth)
            return options_for("avhmm")
        return options
