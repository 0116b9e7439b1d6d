"""Discovery for ``nsa devices``: serial ports (pyserial's port listing, with the USB latency
timer where there is one) and audio inputs (sounddevice, where PortAudio is present)."""

from __future__ import annotations

from typing import Any

from robot.dynamixel.checks import usb_latency_timer_ms


def serial_ports(sysfs_root: str = "/sys") -> list[dict[str, Any]]:
    from serial.tools import list_ports

    out = []
    for p in sorted(list_ports.comports(), key=lambda p: p.device):
        out.append({"device": p.device, "description": p.description, "hwid": p.hwid,
                    "vid": p.vid, "pid": p.pid, "serial_number": p.serial_number,
                    "latency_timer_ms": usb_latency_timer_ms(p.device, sysfs_root)})
    return out


def audio_inputs() -> tuple[list[dict[str, Any]], str | None]:
    """(inputs, note): the note says why there are none when PortAudio is missing."""
    try:
        import sounddevice as sd
    except (ImportError, OSError) as e:
        return [], (f"audio inputs: not listed, PortAudio is not available ({e}); install it with: "
                    f"sudo apt-get install libportaudio2")
    inputs = []
    default = sd.default.device[0]   # what `nsa live` without --device opens
    for i, d in enumerate(sd.query_devices()):
        if d["max_input_channels"] > 0:
            inputs.append({"index": i, "name": d["name"], "channels": d["max_input_channels"],
                           "default_samplerate": d["default_samplerate"],
                           "hostapi": sd.query_hostapis(d["hostapi"])["name"], "default": i == default})
    return inputs, None if inputs else ("audio inputs: PortAudio found no input device (no sound card, "
                                        "or no sound server running)")


def list_devices() -> dict[str, Any]:
    inputs, note = audio_inputs()
    return {"serial_ports": serial_ports(), "audio_inputs": inputs, "audio_note": note}


def format_devices(info: dict[str, Any]) -> str:
    lines = ["serial ports:"]
    for p in info["serial_ports"]:
        lat = "" if p["latency_timer_ms"] is None else f"  latency timer {p['latency_timer_ms']:g} ms"
        lines.append(f"  {p['device']}  {p['description']}{lat}")
    if not info["serial_ports"]:
        lines.append("  (none)")
    if info["audio_note"]:
        lines.append(info["audio_note"])
    if info["audio_inputs"]:
        lines.append("audio inputs (nsa live --device INDEX or a part of the name; * = the default, "
                     "used without --device):")
        lines += [f"{'*' if d.get('default') else ' '} [{d['index']}] {d['name']}  ({d['channels']} ch, "
                  f"{d['default_samplerate']:g} Hz, {d['hostapi']})" for d in info["audio_inputs"]]
    return "\n".join(lines)
