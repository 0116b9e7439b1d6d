"""The microphone source without a microphone: its callback (what PortAudio calls) and device
resolution against a described device list; the missing-PortAudio message."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.errors import DependencyError, InputError
from nsa.live.sources import MicSource, import_sounddevice, resolve_input_device


class FakeSd:
    def __init__(self, devices):
        self._devices = devices

    def query_devices(self):
        return self._devices


DEVICES = [
    {"name": "HDA Intel PCH: ALC3246 Analog", "max_input_channels": 2},
    {"name": "HDMI 0", "max_input_channels": 0},
    {"name": "USB Audio Device: Mic", "max_input_channels": 1},
    {"name": "USB Audio Device: Line", "max_input_channels": 1},
]


def test_device_by_index_name_or_default() -> None:
    sd = FakeSd(DEVICES)
    assert resolve_input_device(sd, None) is None
    assert resolve_input_device(sd, 2) == 2
    assert resolve_input_device(sd, "2") == 2
    assert resolve_input_device(sd, "alc3246") == 0
    assert resolve_input_device(sd, "usb audio device: mic") == 2


def test_bad_device_names_the_inputs() -> None:
    sd = FakeSd(DEVICES)
    with pytest.raises(InputError, match="no input device with index 1; inputs are 0: HDA"):
        resolve_input_device(sd, 1)          # an output-only device
    with pytest.raises(InputError, match="several input devices match 'USB'"):
        resolve_input_device(sd, "USB")
    with pytest.raises(InputError, match="no input devices match 'webcam'"):
        resolve_input_device(sd, "webcam")
    with pytest.raises(InputError, match="plug in a microphone"):
        resolve_input_device(FakeSd([DEVICES[1]]), None)


def test_callback_only_copies_into_the_ring_and_counts_status() -> None:
    mic = MicSource(None, 48000, blocksize=256, ring_seconds=0.02)   # 960-sample ring
    block = np.arange(256, dtype=np.float32).reshape(256, 1)
    for k in range(5):
        mic._callback(block, 256, None, "input overflow" if k == 4 else None)
    assert mic.ring.available == 768 and mic.ring.overflows == 2      # 3 fit, 2 dropped whole
    assert mic.ring.status_flags == 1
    out = np.empty(768, np.float32)
    mic.read_into(out)
    np.testing.assert_array_equal(out[:256], np.arange(256))


def test_missing_portaudio_is_a_dependency_error_with_the_package_name() -> None:
    try:
        import sounddevice  # noqa: F401
    except OSError:
        with pytest.raises(DependencyError, match="libportaudio2"):
            import_sounddevice()
        with pytest.raises(DependencyError, match="libportaudio2"):
            MicSource(0).start()
        return
    pytest.skip("PortAudio is installed here: the missing-library path cannot be exercised")


class _Stream:
    def __init__(self, samplerate, **kw):
        self.samplerate, self.latency, self.active, self.closed = samplerate, 0.0107, False, False
        self.kw = kw

    def start(self):
        self.active = True

    def stop(self):
        self.active = False

    def close(self):
        self.closed = True


class StreamSd(FakeSd):
    """Device list plus an InputStream that settles on ``actual_rate`` (None: the rate asked)."""

    class PortAudioError(Exception):
        pass

    def __init__(self, devices, actual_rate=None):
        super().__init__([dict(d, index=i, hostapi=0, default_samplerate=44100.0) for i, d in enumerate(devices)])
        self.actual_rate = actual_rate
        self.streams = []

    def query_devices(self, device=None, kind=None):
        if kind is None:
            return self._devices
        return self._devices[0 if device is None else device]

    def query_hostapis(self, i):
        return {"name": "ALSA"}

    def InputStream(self, samplerate, **kw):
        self.streams.append(_Stream(self.actual_rate or samplerate, **kw))
        return self.streams[-1]


def test_the_opened_device_is_described_for_the_stats_and_named_when_lost(monkeypatch) -> None:
    sd = StreamSd(DEVICES)
    monkeypatch.setattr("nsa.live.sources.import_sounddevice", lambda: sd)
    mic = MicSource("usb audio device: mic", 48000, blocksize=256)
    assert mic.label == "'usb audio device: mic'"
    mic.start()
    assert mic.info == {"index": 2, "name": "USB Audio Device: Mic", "hostapi": "ALSA", "samplerate": 48000.0,
                        "default_samplerate": 44100.0, "channels": 1, "max_input_channels": 1,
                        "blocksize": 256, "latency_s": 0.0107}
    assert sd.streams[0].kw["channels"] == 1 and sd.streams[0].kw["callback"] == mic._callback
    sd.streams[0].active = False            # the stream died under us
    with pytest.raises(Exception, match=r"audio input 2: USB Audio Device: Mic stopped delivering"):
        mic.check()
    assert MicSource(None).label == "the default input"


def test_a_device_that_settles_on_another_rate_is_refused_not_pitch_shifted(monkeypatch) -> None:
    sd = StreamSd(DEVICES, actual_rate=44100.0)
    monkeypatch.setattr("nsa.live.sources.import_sounddevice", lambda: sd)
    mic = MicSource(0, 48000)
    with pytest.raises(InputError, match=r"input device 0: HDA Intel PCH: ALC3246 Analog runs at 44100 Hz, "
                                         r"not the 48000 Hz asked for"):
        mic.start()
    assert sd.streams[0].closed and not sd.streams[0].active and mic._stream is None


def test_device_input_overflows_are_counted_apart_from_other_flags() -> None:
    class Flags:
        def __init__(self, overflow):
            self.input_overflow = overflow

        def __bool__(self):
            return True

    mic = MicSource(None, 48000, blocksize=256)
    block = np.zeros((256, 1), np.float32)
    for flags in (Flags(True), Flags(False), None, Flags(True)):
        mic._callback(block, 256, None, flags)
    assert mic.ring.stats()["status_flags"] == 3 and mic.ring.stats()["input_overflows"] == 2
