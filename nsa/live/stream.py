"""The live path's synthesised blendshape weights into a game engine, as Live Link Face UDP
packets (``nsa live --live-link-udp HOST[:PORT]``): what Epic's Live Link Face app sends, so
Unreal's Live Link Face source (UDP 11111; MetaHuman face blueprints read it) and tools made for
the app (Blender, Unity, VTuber receivers) take nsa as if it were a phone.

One packet per motion frame, sent from the frame loop (never from the audio callback) on a
non-blocking socket: a packet the kernel cannot take at once is dropped, not waited for, and a
send error (an ICMP "port unreachable" from a closed port, no route to the host) is counted and
swallowed, so the stream can never stop or slow the head. Between events a frame is sent every
frame too (an engine marks a subject that stops sending as lost): by default (``[idle] stream_rest =
"idle"`` of config/live.toml, ``--stream-rest``) the rest face (every ARKit weight 0, ARKit's neutral
expression) with the head's own idle motion on it, the blinks at the frames the head blinks
(``ChannelIdle``); ``zero``: the rest face alone. A Live Link Face packet always carries all 61
values and the engine applies each, so nothing can be left to the engine (``omit`` is VMC's only).

Packet layout (the app's, as the open-source PyLiveLinkFace encodes and decodes it):

    uint32 little-endian  version, 6
    37 bytes utf-8        device id: '$' and a 36-character UUID
    int32 big-endian      subject name length, then the name (utf-8)
    uint32 big-endian     frame number; float32 big-endian sub-frame
    int32 big-endian      frame rate (fps), int32 big-endian denominator (1)
    uint8                 value count, 61
    61 x float32 BE       ARKit's 52 weights in ARKit's documented order (``PACKET_NAMES``:
                          JawLeft before JawRight, MouthLeft before MouthRight), then HeadYaw,
                          HeadPitch, HeadRoll, LeftEyeYaw, LeftEyePitch, LeftEyeRoll, RightEyeYaw,
                          RightEyePitch, RightEyeRoll

The app's CSV export orders Jaw/Mouth Right before Left (``nsa.io.mocap.LIVE_LINK_CSV_COLUMNS``);
its packets do not, and each is written in its own order.

Frame time (``TimeOfDay``): as the app does, the local time of day when the packet is sent, at the
packet's frame rate: frame = floor(seconds since midnight x fps), sub-frame = the fraction (0 <= s < 1),
what an engine syncing sources on timecode (Take Recorder, timecode-synced Live Link) lines up with
its own clock. Local, not UTC: the app stamps the phone's local clock and Unreal's default system-time
timecode is local time of day too. Within a session frame times never go backwards: a wall clock
stepped back (NTP, a user) is bridged by the monotonic clock until it catches up, and past midnight
the count runs on (24:00:00:00 = 86400 x fps) instead of wrapping; an engine reading the timecode
modulo 24 h sees the time of day.
"""

from __future__ import annotations

import errno
import logging
import math
import os
import socket
import struct
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np

from nsa.arkit import ARKIT_NAMES, LIVE_LINK_POSE_NAMES, arkit_name, live_link_pose_name
from nsa.errors import InputError
from nsa.live.config import LiveConfig
from nsa.live.motion import Blend, IdleMotion

log = logging.getLogger(__name__)

LIVE_LINK_PORT = 11111          # Unreal's Live Link Face source listens here
PACKET_VERSION = 6
PACKET_NAMES: tuple[str, ...] = (*(n[0].upper() + n[1:] for n in ARKIT_NAMES), *LIVE_LINK_POSE_NAMES)
_N_WEIGHTS = len(ARKIT_NAMES)
_BODY = struct.Struct(f">Ifii B{len(PACKET_NAMES)}f")
FLAG = "--live-link-udp"
DAY_S = 86400.0
_SUB_MAX = float(np.nextafter(np.float32(1.0), np.float32(0.0)))  # below 1 after float32 rounding too
#: What a stream sends between events (module docstring; ``nsa.live.stream_vmc`` for ``omit``).
REST_MODES = ("idle", "zero", "omit")


def parse_target(text: str, default_port: int = LIVE_LINK_PORT, flag: str = FLAG,
                 receiver: str = "Unreal's Live Link Face source") -> tuple[str, int]:
    """``HOST[:PORT]`` (``[v6addr]:PORT`` for IPv6; port default ``default_port``, where ``receiver``
    listens) -> (host, port), the host resolved once here: a name that does not resolve is a
    one-line error naming ``flag`` before any work."""
    host, port_text = text.strip(), str(default_port)
    if host.startswith("["):
        end = host.find("]")
        host, rest = (host[1:end], host[end + 1:]) if end > 0 else (host, "")
        if rest.startswith(":"):
            port_text = rest[1:]
    elif host.count(":") == 1:
        host, port_text = host.split(":")
    if not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise InputError(f"expected HOST[:PORT] with a port 1-65535 ({receiver}: {default_port}), "
                         f"got {text!r}", field=flag)
    try:
        socket.getaddrinfo(host, int(port_text), type=socket.SOCK_DGRAM)
    except socket.gaierror as e:
        raise InputError(f"host {host!r} does not resolve ({e.strerror})", field=flag) from None
    return host, int(port_text)


def check_face_channels(channels: Sequence[str], protocol: str, flag: str) -> None:
    """Refuse by name a channel that is neither an ARKit weight nor a Live Link Face head/eye
    rotation: what a face stream of ``protocol`` can carry."""
    other = [c for c in channels if arkit_name(c) is None and live_link_pose_name(c) is None]
    if other:
        raise InputError(f"{protocol} carries ARKit blendshapes and head/eye rotations only; the model's "
                         f"channels {other[:5]} are neither", field=flag)


def packet_values(channels: Sequence[str]) -> np.ndarray:
    """For each of the packet's 61 values, the column of ``channels`` holding it (-1: absent, sent
    as 0, its rest value); a channel that is neither an ARKit weight nor a head/eye rotation is
    refused by name."""
    check_face_channels(channels, "Live Link Face", FLAG)
    where = {(arkit_name(c) or live_link_pose_name(c) or c).lower(): j for j, c in enumerate(channels)}
    return np.array([where.get(n.lower(), -1) for n in PACKET_NAMES], dtype=np.intp)


class LiveLinkPacket:
    """Live Link Face packets of one subject: a fixed head, then frame, rate and the 61 values."""

    def __init__(self, subject: str = "nsa", device_id: str | None = None):
        dev = "$" + (device_id or str(uuid.uuid4()))
        name = subject.encode("utf-8")
        self.head = struct.pack("<I", PACKET_VERSION) + dev.encode("utf-8") + struct.pack(">i", len(name)) + name

    def encode(self, frame: int, fps: int, values: np.ndarray, sub_frame: float = 0.0) -> bytes:
        """``values``: the 61 in ``PACKET_NAMES`` order."""
        return self.head + _BODY.pack(frame & 0xFFFFFFFF, sub_frame, fps, 1, len(PACKET_NAMES), *values.tolist())


def _local_utc_offset(wall: float) -> float:
    return float(time.localtime(wall).tm_gmtoff)


class TimeOfDay:
    """``()`` -> (frame, sub-frame) now: local time of day at ``fps`` (module docstring, "Frame
    time"). Seconds count from the local midnight before the session's first call (its UTC offset
    then: a DST change inside a session is not followed); each call is at least the previous one
    plus the monotonic time since, so a wall clock stepped back never moves frames back."""

    def __init__(self, fps: int, wall: Callable[[], float] = time.time, mono: Callable[[], float] = time.monotonic,
                 utc_offset: Callable[[float], float] = _local_utc_offset):
        self.fps = fps
        self.wall, self.mono, self.utc_offset = wall, mono, utc_offset
        self._midnight: float | None = None
        self._t = self._m = 0.0

    def __call__(self) -> tuple[int, float]:
        w, m = self.wall(), self.mono()
        if self._midnight is None:
            self._midnight = w - (w + self.utc_offset(w)) % DAY_S
            t = w - self._midnight
        else:
            t = max(w - self._midnight, self._t + (m - self._m))
        self._t, self._m = t, m
        x = t * self.fps
        frame = math.floor(x)
        return frame, min(x - frame, _SUB_MAX)


def decode_packet(data: bytes) -> dict[str, Any]:
    """One packet -> ``{version, device_id, subject, frame, sub_frame, fps, denominator, values}``
    (``values`` by ``PACKET_NAMES``), for a receiver of one's own and the benchmark."""
    (version,) = struct.unpack_from("<I", data, 0)
    device_id = data[4:41].decode("utf-8")
    (n,) = struct.unpack_from(">i", data, 41)
    subject = data[45:45 + n].decode("utf-8")
    frame, sub, fps, den, count, *vals = _BODY.unpack_from(data, 45 + n)
    return {"version": version, "device_id": device_id, "subject": subject, "frame": frame, "sub_frame": sub,
            "fps": fps, "denominator": den, "count": count, "values": dict(zip(PACKET_NAMES, vals))}


def closed_udp_port() -> int:
    """A localhost UDP port nothing listens on (bound, then released): an engine that is not
    running, for the stream's tests and bench."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port: int = s.getsockname()[1]
    s.close()
    return port


class PacketReceiver:
    """Every datagram on a localhost UDP port, time-stamped on arrival (``time.monotonic``) by a
    thread of its own: the engine's side, to check a stream (the tests, bench/bench_stream.py).
    ``realtime``: that thread at SCHED_FIFO ``realtime`` where the OS allows it (``.realtime_granted``),
    so its time stamps do not wait for the machine's other work."""

    def __init__(self, realtime: int | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port: int = self.sock.getsockname()[1]
        self.packets: list[tuple[float, bytes]] = []
        self._priority = realtime
        self.realtime_granted = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="nsa-udp-receiver")

    def _run(self) -> None:
        if self._priority is not None:
            try:  # on Linux: the calling thread's policy only
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self._priority))
                self.realtime_granted = True
            except (AttributeError, OSError):
                pass
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            self.packets.append((time.monotonic(), data))

    def __enter__(self) -> PacketReceiver:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        time.sleep(0.2)  # the last datagrams in flight
        self._stop.set()
        self._thread.join()
        self.sock.close()


class WeightSink(Protocol):
    """Where the live path's per-frame channel values go (``UdpStream``); ``rest``: one of
    ``REST_MODES``, what it is sent between events."""

    rest: str

    def put(self, frame: int, values: np.ndarray) -> None: ...

    def stats(self) -> dict[str, Any]: ...


class Encoder(Protocol):
    """One frame of the model's channels -> one datagram of an engine's protocol
    (``LiveLinkEncoder``; ``nsa.live.stream_vmc.VmcEncoder``)."""

    kind: str        # the stats JSON's ``kind``
    protocol: str    # for people: "Live Link Face", "VMC"

    def encode(self, values: np.ndarray) -> bytes: ...

    def stats(self) -> dict[str, Any]: ...


class UdpStream:
    """``put(frame, channels)`` encodes the frame (``encoder``) and sends it to ``host:port`` as
    one datagram without ever blocking (module docstring). ``stats()`` goes into the live stats
    JSON under ``stream``: the encoder's ``kind``, the target, the sender's counts, the encoder's own keys.
    ``rest`` (``REST_MODES``): what the live path sends it between events (``ChannelFrames``)."""

    def __init__(self, host: str, port: int, encoder: Encoder, rest: str = "idle"):
        if rest not in REST_MODES:
            raise InputError(f"expected one of {', '.join(REST_MODES)}, got {rest!r}", field="--stream-rest")
        self.encoder = encoder
        self.rest = rest
        self.target = f"{host}:{port}"
        info = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        self._sock = socket.socket(info[0], socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self._addr = info[4]
        # Connected, the kernel hands an ICMP error for an earlier packet to the next send (a
        # closed port: ECONNREFUSED), which is counted; where connect itself fails (no route),
        # each send says so.
        self._connected = False
        self.errors: Counter[str] = Counter()
        self.sent = 0
        self.dropped = 0
        self.last_frame: int | None = None
        try:
            self._sock.connect(self._addr)
            self._connected = True
        except OSError as e:
            self._error(e)

    def _error(self, e: OSError) -> None:
        """Count it; the first of each kind is said once (a receiver that is not on is the usual
        reason nothing moves in the app), and the stream goes on."""
        kind = errno.errorcode.get(e.errno or 0, str(e.errno))
        if kind not in self.errors:
            why = "nothing listens on that port: is the receiver on, on this port?" \
                if e.errno == errno.ECONNREFUSED else e.strerror
            log.warning("%s UDP to %s: %s (%s); still sending, errors counted in the stats",
                        self.encoder.protocol, self.target, kind, why)
        self.errors[kind] += 1

    def put(self, frame: int, values: np.ndarray) -> None:
        data = self.encoder.encode(values)
        self.last_frame = frame
        try:
            if self._connected:
                self._sock.send(data)
            else:
                self._sock.sendto(data, self._addr)
            self.sent += 1
        except BlockingIOError:
            self.dropped += 1
        except OSError as e:   # ECONNREFUSED (ICMP from a closed port), EHOSTUNREACH, ENETUNREACH...
            self._error(e)

    def stats(self) -> dict[str, Any]:
        return {"kind": self.encoder.kind, "target": self.target, "packets_sent": self.sent,
                "dropped_would_block": self.dropped, "send_errors": sum(self.errors.values()),
                "errors_by_kind": dict(self.errors), "rest": self.rest, **self.encoder.stats()}

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> UdpStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LiveLinkEncoder:
    """A frame of the model's channels -> one Live Link Face packet: the ARKit weights clipped to
    0..1 (as ``nsa synth`` writes them), the head/eye rotations the model holds, 0 for the rest,
    stamped by ``timecode`` (default ``TimeOfDay``)."""

    kind = "live_link_udp"
    protocol = "Live Link Face"

    def __init__(self, channels: Sequence[str], fps: float, subject: str = "nsa",
                 timecode: Callable[[], tuple[int, float]] | None = None):
        self._cols = packet_values(channels)
        self._held = self._cols >= 0
        self._values = np.zeros(len(PACKET_NAMES))
        self.fps = int(round(fps))
        self.timecode = TimeOfDay(self.fps) if timecode is None else timecode
        self.packet = LiveLinkPacket(subject)
        self.subject = subject

    def encode(self, values: np.ndarray) -> bytes:
        v = self._values
        v[self._held] = np.asarray(values, dtype=float).ravel()[self._cols[self._held]]
        np.clip(v[:_N_WEIGHTS], 0.0, 1.0, out=v[:_N_WEIGHTS])
        tc_frame, sub = self.timecode()
        return self.packet.encode(tc_frame, self.fps, v, sub)

    def stats(self) -> dict[str, Any]:
        return {"subject": self.subject, "fps": self.fps,
                "channels_sent": [n for n, h in zip(PACKET_NAMES, self._held) if h]}


#: Why a Live Link Face stream cannot leave a channel to the engine.
NO_OMIT = ("a Live Link Face packet carries all 61 values and the engine applies every one, so no channel can be "
           "left to it: use --stream-rest idle (the default) or zero with --live-link-udp")


class LiveLinkUdp(UdpStream):
    """``nsa live --live-link-udp``'s stream: Live Link Face packets of ``channels`` to ``host:port``;
    ``rest`` idle or zero (``NO_OMIT``)."""

    def __init__(self, host: str, port: int, channels: Sequence[str], fps: float, subject: str = "nsa",
                 timecode: Callable[[], tuple[int, float]] | None = None, rest: str = "idle"):
        if rest == "omit":
            raise InputError(NO_OMIT, field="--stream-rest")
        super().__init__(host, port, LiveLinkEncoder(channels, fps, subject, timecode), rest)


class ChannelIdle:
    """The head's idle motion (``IdleMotion``, the live pipeline's own) on a tracks model's rest
    face: per frame the rest face, plus ``breath`` (ARKit name -> weight at the top of a breath)
    times the head's breathing level, plus the way to ``blink`` (ARKit name -> weight at the closed
    point) times the head's blink level. One generator and the same frames, so a head and an
    avatar driven together blink together. Names the model lacks are skipped; a name that is not
    an ARKit weight is refused by name (``field``)."""

    def __init__(self, channels: Sequence[str], rest: np.ndarray, idle: IdleMotion,
                 breath: dict[str, float], blink: dict[str, float], field: str = "idle"):
        col = {(arkit_name(c) or c).lower(): j for j, c in enumerate(channels)}
        self.idle = idle
        self.rest = np.asarray(rest, dtype=float).ravel()
        self._breath = np.zeros(len(self.rest))
        self._closed = self.rest.copy()
        self._mask = np.zeros(len(self.rest), dtype=bool)
        for key, table in (("stream_breath", breath), ("stream_blink", blink)):
            for name, value in table.items():
                if arkit_name(name) is None:
                    raise InputError(f"{name!r} is not one of ARKit's 52 blendshapes", field=f"{field}.{key}")
                j = col.get(name.lower())
                if j is None:
                    continue
                if key == "stream_breath":
                    self._breath[j] = value
                else:
                    self._closed[j], self._mask[j] = value, True
        self._out = self.rest.copy()
        self.blinks = 0
        self._blinking = False

    @classmethod
    def from_config(cls, channels: Sequence[str], rest: np.ndarray, idle: IdleMotion, cfg: LiveConfig) -> ChannelIdle:
        return cls(channels, rest, idle, cfg.stream_breath, cfg.stream_blink)

    def face(self, t: int) -> np.ndarray:
        """Frame ``t``'s idle face in the model's channels."""
        breath, blink = self.idle.levels(t)
        np.multiply(self._breath, breath, out=self._out)
        self._out += self.rest
        if blink > 0.0:
            self._out[self._mask] += blink * (self._closed - self.rest)[self._mask]
        self.blinks += blink > 0.0 and not self._blinking
        self._blinking = blink > 0.0
        return self._out


class ChannelFrames:
    """The live path's synthesised channels frame by frame for a ``WeightSink``: cross-faded
    wherever the servos are (the pipeline starts both blends together), between events ``rest``
    (the bank's rest face, ``nsa.live.pipeline.bank_neutral_face``: 0 for every ARKit weight)
    with ``idle`` on it (``ChannelIdle``) when the sink's ``rest`` is "idle", else alone."""

    def __init__(self, sink: WeightSink, rest: np.ndarray, idle: ChannelIdle | None = None):
        self.sink = sink
        self.rest = np.array(rest, dtype=float).ravel()
        self.idle = idle if sink.rest == "idle" else None
        self.last = self.rest.copy()
        self.blend = Blend(len(self.rest))
        self.rest_frames = 0

    def start_blend(self, n_frames: int) -> None:
        self.blend.start(self.last, n_frames)

    def emit(self, frame: int, target: np.ndarray | None) -> np.ndarray:
        """Send this frame: toward ``target`` (C,) or (C, 1); None: toward the rest (idle) face."""
        if target is None:
            self.rest_frames += 1
            goal = self.rest if self.idle is None else self.idle.face(frame)
        else:
            goal = np.asarray(target, dtype=float).ravel()
        out = self.blend.apply(goal)
        self.last[:] = out
        self.sink.put(frame, self.last)
        return self.last

    def stats(self) -> dict[str, Any]:
        """The sink's stats and how many frames went to the rest face (``rest_frames``) and how
        many idle blinks were sent (``idle_blinks``)."""
        return {**self.sink.stats(), "rest_frames": self.rest_frames,
                "idle_blinks": 0 if self.idle is None else self.idle.blinks}
