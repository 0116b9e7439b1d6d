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
