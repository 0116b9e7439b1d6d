"""Start-up checks of the bus and the servos, each with advice a builder can act on."""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Advice:
    servo: str | None   # None: the bus
    field: str
    message: str


def usb_latency_timer_ms(port: str, sysfs_root: str | Path = "/sys") -> float | None:
    """The FTDI-style USB serial latency timer of ``port`` in ms, or None if the port has none
    (a native UART, a pty) or it cannot be read."""
    tty = os.path.basename(os.path.realpath(port))
    path = Path(sysfs_root) / "bus" / "usb-serial" / "devices" / tty / "latency_timer"
    try:
        return float(path.read_text().strip())
    except (OSError, ValueError):
        return None


def latency_advice(port: str, latency_ms: float | None, sysfs_root: str | Path = "/sys") -> Advice | None:
    if latency_ms is None or latency_ms <= 1.0:
        return None
    tty = os.path.basename(os.path.realpath(port))
    path = Path(sysfs_root) / "bus" / "usb-serial" / "devices" / tty / "latency_timer"
    return Advice(None, "latency_timer",
                  f"USB latency timer of {tty} is {latency_ms:g} ms: every read waits up to that long "
                  f"for its replies (a missing reply costs {2 * latency_ms + 2:g} ms); set it to 1 ms: "
                  f"echo 1 | sudo tee {path}  (or a udev rule: ATTR{{latency_timer}}=\"1\")")
