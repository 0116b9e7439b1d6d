"""Audio sources for the live path: microphone, file, and a fake for tests.

All three put samples into a ``RingBuffer`` through the same entry point (``_on_block``, which is
the PortAudio callback for the microphone) and are read the same way (``read_into``), so
everything after the ring buffer is one code path. ``sounddevice`` is imported only when a
microphone is opened.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from nsa.errors import DependencyError, InputError, NsaError
from nsa.live.ring import RingBuffer
from nsa.live.timing import CycleTimer

PORTAUDIO_HINT = ("PortAudio library not found: install it (Debian/Ubuntu: sudo apt install "
                  "libportaudio2; macOS: brew install portaudio), or use --input-file")


class SourceLostError(NsaError, ConnectionError):
    """The audio source stopped delivering (device unplugged, stream aborted)."""


class Source(Protocol):
    sample_rate: int
    blocksize: int          # samples per producer block (a PortAudio callback)
    ring: RingBuffer
    info: dict[str, Any] | None   # the device as opened (a microphone; live stats' ``input``)

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def read_into(self, out: np.ndarray) -> int: ...

    @property
    def finished(self) -> bool: ...

    def check(self) -> None: ...


class _RingSource:
    """Shared part: the ring, its producer entry point, the consumer read."""

    def __init__(self, sample_rate: int, blocksize: int, ring_seconds: float):
        self.sample_rate = int(sample_rate)
        self.blocksize = int(blocksize)
        self.ring = RingBuffer(max(int(ring_seconds * sample_rate), 2 * blocksize))
        self.info: dict[str, Any] | None = None

    def _on_block(self, block: np.ndarray) -> None:
        self.ring.write(block)

    def read_into(self, out: np.ndarray) -> int:
        return self.ring.read_into(out)


class ArraySource(_RingSource):
    """Feeds a mono signal through the ring, paced at real time or as fast as it is read.

    ``realtime=True``: a feeder thread paced by a ``CycleTimer`` calls the producer entry point
    once per block, like PortAudio would. ``realtime=False``: each ``read_into`` first feeds
    whole blocks until the request can be met (the consumer sets the pace; nothing overflows).
    ``lose_after_s`` simulates a device that disappears after that much audio.
    """

    def __init__(self, signal: np.ndarray, sample_rate: int, *, realtime: bool = False,
                 blocksize: int = 256, ring_seconds: float = 2.0, lose_after_s: float | None = None):
        super().__init__(sample_rate, blocksize, ring_seconds)
        sig = np.asarray(signal, dtype=np.float32)
        if sig.ndim != 1:
            raise InputError(f"expected a mono 1-D signal, got shape {sig.shape}", field="signal")
        self._signal = sig
        self._limit = len(sig) if lose_after_s is None else min(len(sig), int(lose_after_s * sample_rate))
        self._lost = lose_after_s is not None and self._limit < len(sig)
        self._pos = 0
        self.realtime = realtime
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def start(self) -> None:
        if self.realtime and self._thread is None:
            self._thread = threading.Thread(target=self._feed_paced, name="nsa-file-source", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def _next_block(self) -> bool:
        if self._pos >= self._limit:
            return False
        end = min(self._pos + self.blocksize, self._limit)
        self._on_block(self._signal[self._pos:end])
        self._pos = end
        return True

    def _feed_paced(self) -> None:
        timer = CycleTimer(self.blocksize / self.sample_rate)
        timer.start()
        while not self._stop.is_set() and self._next_block():
            timer.wait()

    def read_into(self, out: np.ndarray) -> int:
        if not self.realtime:
            while self.ring.available < out.shape[0] and self._pos < self._limit \
                    and self.ring.capacity - self.ring.available >= self.blocksize:
                self._next_block()
        return self.ring.read_into(out)

    @property
    def finished(self) -> bool:
        return not self._lost and self._pos >= self._limit and self.ring.available == 0

    @property
    def position_s(self) -> float:
        return self._pos / self.sample_rate

    def check(self) -> None:
        if self._lost and self._pos >= self._limit and self.ring.available == 0:
            raise SourceLostError(f"audio source lost after {self._limit / self.sample_rate:.2f} s")


def file_source(path: str | Path, sample_rate: int = 48000, *, realtime: bool = False,
                blocksize: int = 256) -> ArraySource:
    """A WAV/FLAC/OGG/MP3 clip as a source, resampled to ``sample_rate`` and mixed to mono."""
    from nsa.io.audio import load_audio

    audio = load_audio(path, sr=sample_rate)
    return ArraySource(audio.samples, audio.sr, realtime=realtime, blocksize=blocksize)


class MicSource(_RingSource):
    """A microphone through ``sounddevice.InputStream``; the callback only copies.

    ``device`` is an index, a (sub)string of a device name, or None for the default input.
    """

    def __init__(self, device: int | str | None = None, sample_rate: int = 48000, *,
                 blocksize: int = 256, ring_seconds: float = 2.0):
        super().__init__(sample_rate, blocksize, ring_seconds)
        self.device = device
        self._stream: Any = None
        self._aborted = False

    def _callback(self, indata: np.ndarray, frames: int, time: Any, status: Any) -> None:
        self.ring.note_status(status)
        self.ring.write(indata)

    def _finished_callback(self) -> None:
        self._aborted = True

    @property
    def label(self) -> str:
        """The device as the user named it, for messages."""
        if self.info is not None:
            return f"{self.info['index']}: {self.info['name']}"
        return "the default input" if self.device is None else repr(self.device)

    def start(self) -> None:
        sd = import_sounddevice()
        device = resolve_input_device(sd, self.device)
        try:
            dev = sd.query_devices(device, "input")
            self._stream = sd.InputStream(device=device, channels=1, samplerate=self.sample_rate,
                                          blocksize=self.blocksize, dtype="float32",
                                          callback=self._callback,
                                          finished_callback=self._finished_callback)
        except (sd.PortAudioError, ValueError) as e:
            raise InputError(f"cannot open input device {self.label} at {self.sample_rate} Hz ({e}); "
                             "list inputs with `nsa devices`", field="--device") from e
        self.info = {"index": int(dev["index"]), "name": str(dev["name"]),
                     "hostapi": str(sd.query_hostapis(dev["hostapi"])["name"]),
                     "samplerate": float(self._stream.samplerate),
                     "default_samplerate": float(dev["default_samplerate"]),
                     "channels": 1, "max_input_channels": int(dev["max_input_channels"]),
                     "blocksize": self.blocksize, "latency_s": float(self._stream.latency)}
        # The models' features assume this rate: audio at any other (PortAudio may settle on a
        # nearby rate) would be pitch-shifted and animated as the wrong sound.
        if abs(self.info["samplerate"] - self.sample_rate) > 0.5:
            self._stream.close()
            self._stream = None
            raise InputError(f"input device {self.label} runs at {self.info['samplerate']:g} Hz, not the "
                             f"{self.sample_rate} Hz asked for; pick a device that converts (e.g. `default` "
                             "or `pulse`), see `nsa devices`", field="--device")
        try:
            self._stream.start()
        except sd.PortAudioError as e:
            self._stream.close()
            self._stream = None
            raise InputError(f"cannot start input device {self.label} ({e})", field="--device") from e

    def stop(self) -> None:
        if self._stream is not None:
            self._aborted = False
            try:
                self._stream.stop()
                self._stream.close()
            finally:
                self._stream = None

    @property
    def finished(self) -> bool:
        return False

    def check(self) -> None:
        if self._aborted or (self._stream is not None and not self._stream.active):
            raise SourceLostError(f"audio input {self.label} stopped delivering (unplugged, or its sound "
                                  "server stopped?)")


def import_sounddevice() -> Any:
    """``sounddevice`` or a one-line DependencyError saying what to install."""
    try:
        import sounddevice as sd
    except OSError as e:  # the wheel is installed but the PortAudio shared library is not
        raise DependencyError(PORTAUDIO_HINT) from e
    except ImportError as e:
        raise DependencyError("python package sounddevice missing: pip install sounddevice") from e
    return sd


def resolve_input_device(sd: Any, device: int | str | None) -> int | None:
    """An input device index from an index, a name fragment or None (the default input)."""
    devices = list(sd.query_devices())
    inputs = [(i, d) for i, d in enumerate(devices) if d.get("max_input_channels", 0) > 0]
    if not inputs:
        raise InputError("no audio input device found (no sound card, or no sound server running): plug in "
                         "a microphone, or use --input-file", field="--device")
    if device is None:
        return None
    if isinstance(device, str) and device.isdigit():
        device = int(device)
    if isinstance(device, int):
        if any(i == device for i, _ in inputs):
            return device
        raise InputError(f"no input device with index {device}; inputs are "
                         + ", ".join(f"{i}: {d['name']}" for i, d in inputs), field="--device")
    matches = [i for i, d in inputs if device.lower() in d["name"].lower()]
    if len(matches) == 1:
        return matches[0]
    names = ", ".join(f"{i}: {d['name']}" for i, d in inputs)
    what = "several" if matches else "no"
    raise InputError(f"{what} input devices match {device!r}; inputs are {names}", field="--device")
