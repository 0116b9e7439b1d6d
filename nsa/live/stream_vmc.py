"""The live path's synthesised blendshape weights into VTuber and avatar apps by the VMC protocol
(``nsa live --vmc-udp HOST[:PORT]``): OSC over UDP, what VSeeFace, VMagicMirror, Warudo, VNyan and
the engine plug-ins (EVMC4U in Unity, VMC4UE in Unreal, VMC4B in Blender) receive.

Roles: a *Marionette* draws the avatar and listens on UDP 39539 by convention (the apps' "VMC
receiver"); a *Performer* sends it bones and blendshapes; a Performer may listen on 39540 for an
*Assistant* that adds part of the data. nsa sends a face only, as a Performer sends it to a
Marionette: blendshapes, no bones. So the default port is 39539, the receiving app's "VMC receiver"
switched on; a Performer's 39540 (an app that tracks the body itself and takes the face from nsa)
is given as ``HOST:39540``.

Per motion frame one OSC bundle (time tag "immediately"), in this order:

    /VMC/Ext/OK        (i)1 (i)3 (i)0 (i)1   model loaded, calibrated, normal calibration mode, tracking ok
    /VMC/Ext/T         (f)seconds since the stream opened (the receiver's "is the link alive")
    /VMC/Ext/Blend/Val (s)name (f)weight    one per blendshape of the name set, weight in 0..1
    /VMC/Ext/Blend/Apply                    after the frame's values: the receiver applies them

The datagrams are sent by ``nsa.live.stream.UdpStream``, the Live Link Face stream's sender:
never blocking, errors counted, a bundle every frame between events too. Only the blendshapes of the
name set are sent; a receiver keeps the others as they are.

Between events (``--stream-rest``, config/live.toml ``[idle] stream_rest``): ``idle`` (default) the
head's own breathing and blinks (``nsa.live.stream.ChannelIdle``: Blink closes at the frames the
head's lids do); ``zero`` every preset 0; ``omit`` the blink presets (``BLINK_NAMES``: Blink, Blink_L,
Blink_R; blink, blinkLeft, blinkRight; eyeBlinkLeft, eyeBlinkRight) are never sent, the rest as
``zero``, so the app's own auto-blink keeps the eyes. Never, not only at rest: a receiver such as
EVMC4U keeps every name it was sent and re-applies its last value at each Apply, so a Blink 0 sent
once would hold the eyes open from then on. The trade: a sneeze's shut eyes are not shown.

Name sets (``--vmc-names``; names are case-sensitive in UniVRM and sent exactly as below):

- ``vrm0`` (default; every VRM 0.x avatar has these presets): ``A I U E O Blink Blink_L Blink_R
  Joy Sorrow``;
- ``vrm1``: the same presets under VRM 1.0's names, ``aa ih ou ee oh blink blinkLeft blinkRight
  happy sad``;
- ``arkit``: the model's ARKit weights under ARKit's own names (``jawOpen``, ``mouthSmileLeft``,
  ...), for "perfect sync" avatars that carry the 52 ARKit blendshapes as clips of those names.

The VRM presets from the ARKit weights (``vrm_presets``), all in 0..1. Visemes split the mouth's
openness j = jawOpen and its shape: rounded r = max(mouthFunnel, mouthPucker), spread
s = mean(mouthStretch) x (1 - r), neutral n = 1 - r - s (so r + s + n = 1):

    A = j n   O = j r   E = j s   (open)      U = (1 - j) r   I = (1 - j) s   (closed)

so the five sum to at most 1 (VRM's viseme clips are made to be shown one at a time) and a closed
neutral mouth shows none. Joy = mean(mouthSmile); Sorrow = mean(mouthFrown) x (0.5 + 0.5 browInnerUp):
the frown is the cue (a yawn's raised inner brows alone are not sorrow), the brows its strength.
Blink = min(eyeBlinkLeft, eyeBlinkRight), Blink_L / Blink_R = each eye's weight minus that, so an
avatar whose Blink and Blink_L clips add closes each eye by its own ARKit weight, not twice. ARKit's
and VRM's Left are both the face's own left. No Angry, Fun or Surprised: none of nsa's actions is
one, and a sneeze's lowered brows sent as Angry would show a feeling the voice did not carry.

No head bone (``/VMC/Ext/Bone/Pos "Head"``): the marker bank synthesises head motion but no
blendshapes, and a tracks bank (``default-tracks``) has no head stream; Live Link Face's
HeadYaw/HeadPitch/HeadRoll channels have no documented unit to convert.

Not tried against a real app (none on the build machine): the tests decode the datagrams with
python-osc's own parser from a real UDP socket.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder

from nsa.arkit import arkit_name
from nsa.errors import InputError
from nsa.live.stream import UdpStream, check_face_channels

VMC_PORT = 39539            # a Marionette's (the avatar app's) VMC receiver
FLAG = "--vmc-udp"
NAME_SETS = ("vrm0", "vrm1", "arkit")
DEFAULT_NAMES = "vrm0"
RECEIVER = "a VMC receiver (Marionette)"

#: The ARKit weights the VRM presets are made from, in ``vrm_presets``' column order.
VRM_INPUTS: tuple[str, ...] = (
    "jawOpen", "mouthFunnel", "mouthPucker", "mouthStretchLeft", "mouthStretchRight",
    "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight", "browInnerUp",
    "eyeBlinkLeft", "eyeBlinkRight")
#: The presets ``vrm_presets`` gives, by name set.
VRM_NAMES: dict[str, tuple[str, ...]] = {
    "vrm0": ("A", "I", "U", "E", "O", "Blink", "Blink_L", "Blink_R", "Joy", "Sorrow"),
    "vrm1": ("aa", "ih", "ou", "ee", "oh", "blink", "blinkLeft", "blinkRight", "happy", "sad"),
}
#: OSC addresses (case-sensitive, as the protocol spells them).
OK, TIME, VAL, APPLY = "/VMC/Ext/OK", "/VMC/Ext/T", "/VMC/Ext/Blend/Val", "/VMC/Ext/Blend/Apply"
OK_ARGS = (1, 3, 0, 1)      # loaded, calibration state 3 (calibrated), mode 0 (normal), tracking 1 (ok)
#: The presets ``--stream-rest omit`` leaves to the app (its auto-blink), in every name set.
BLINK_NAMES = frozenset({"Blink", "Blink_L", "Blink_R", "blink", "blinkLeft", "blinkRight",
                         "eyeBlinkLeft", "eyeBlinkRight"})


def vrm_presets(x: np.ndarray) -> np.ndarray:
    """``(..., len(VRM_INPUTS))`` ARKit weights -> ``(..., 10)`` VRM presets in ``VRM_NAMES``
    order (module docstring); inputs clipped to 0..1 first, so every preset is in 0..1."""
    g = dict(zip(VRM_INPUTS, np.moveaxis(np.clip(np.asarray(x, dtype=float), 0.0, 1.0), -1, 0)))
    j = g["jawOpen"]
    r = np.maximum(g["mouthFunnel"], g["mouthPucker"])
    s = 0.5 * (g["mouthStretchLeft"] + g["mouthStretchRight"]) * (1.0 - r)
    n = 1.0 - r - s
    left, right = g["eyeBlinkLeft"], g["eyeBlinkRight"]
    blink = np.minimum(left, right)
    joy = 0.5 * (g["mouthSmileLeft"] + g["mouthSmileRight"])
    sorrow = 0.5 * (g["mouthFrownLeft"] + g["mouthFrownRight"]) * (0.5 + 0.5 * g["browInnerUp"])
    return np.stack([j * n, (1.0 - j) * s, (1.0 - j) * r, j * s, j * r,
                     blink, left - blink, right - blink, joy, sorrow], axis=-1)


def _message(address: str, *args: tuple[Any, str]) -> OscMessage:
    m = OscMessageBuilder(address)
    for value, kind in args:
        m.add_arg(value, kind)
    return m.build()


class VmcEncoder:
    """A frame of the model's channels -> one VMC OSC bundle (module docstring) of the name set
    ``names``; ``clock`` (seconds) stamps ``/VMC/Ext/T`` from the encoder's creation; ``omit_blinks``:
    the ``BLINK_NAMES`` are never sent (``--stream-rest omit``)."""

    kind = "vmc_udp"
    protocol = "VMC"

    def __init__(self, channels: Sequence[str], names: str = DEFAULT_NAMES,
                 clock: Callable[[], float] = time.monotonic, omit_blinks: bool = False):
        check_face_channels(channels, "VMC", FLAG)
        if names not in NAME_SETS:
            raise InputError(f"expected one of {NAME_SETS}, got {names!r}", field="--vmc-names")
        self.names = names
        where = {(arkit_name(c) or c).lower(): j for j, c in enumerate(channels)}
        if names == "arkit":
            self._cols = np.array([j for j, c in enumerate(channels) if arkit_name(c) is not None], dtype=np.intp)
            self.blendshapes: tuple[str, ...] = tuple(str(arkit_name(channels[j])) for j in self._cols)
            self._used = [channels[j] for j in self._cols]
        else:
            self._cols = np.array([where.get(n.lower(), -1) for n in VRM_INPUTS], dtype=np.intp)
            if not np.any(self._cols >= 0):
                raise InputError(f"the VRM presets are made from the ARKit weights {list(VRM_INPUTS)}; the model "
                                 "holds none of them", field=FLAG)
            self.blendshapes = VRM_NAMES[names]
            self._used = [channels[j] for j in self._cols if j >= 0]
        self.left_to_app = tuple(n for n in self.blendshapes if omit_blinks and n in BLINK_NAMES)
        self._send = np.array([n not in self.left_to_app for n in self.blendshapes], dtype=bool)
        self.blendshapes = tuple(n for n, k in zip(self.blendshapes, self._send) if k)
        if names == "arkit":
            self._used = [c for c, k in zip(self._used, self._send) if k]
        if not self.blendshapes:
            raise InputError("the model holds no ARKit blendshape to send", field=FLAG)
        self._inputs = np.zeros(len(self._cols))
        self.clock = clock
        self._t0 = clock()
        self._ok = _message(OK, *((a, "i") for a in OK_ARGS))
        self._apply = _message(APPLY)

    def weights(self, values: np.ndarray) -> np.ndarray:
        """The blendshapes' weights (``blendshapes`` order, 0..1) for one frame of the model's channels."""
        v = np.asarray(values, dtype=float).ravel()
        if self.names == "arkit":
            return np.clip(v[self._cols], 0.0, 1.0)[self._send]
        held = self._cols >= 0
        self._inputs[held] = v[self._cols[held]]
        return vrm_presets(self._inputs)[self._send]

    def encode(self, values: np.ndarray) -> bytes:
        bundle = OscBundleBuilder(IMMEDIATELY)
        bundle.add_content(self._ok)
        bundle.add_content(_message(TIME, (self.clock() - self._t0, "f")))
        for name, w in zip(self.blendshapes, self.weights(values).tolist()):
            bundle.add_content(_message(VAL, (name, "s"), (w, "f")))
        bundle.add_content(self._apply)
        return bundle.build().dgram

    def stats(self) -> dict[str, Any]:
        return {"names": self.names, "blendshapes_sent": list(self.blendshapes), "channels_sent": self._used,
                "blendshapes_left_to_app": list(self.left_to_app)}


class VmcUdp(UdpStream):
    """``nsa live --vmc-udp``'s stream: VMC bundles of ``channels`` under the name set ``names`` to
    ``host:port``; ``rest`` (``nsa.live.stream.REST_MODES``) what goes between events (module docstring)."""

    def __init__(self, host: str, port: int, channels: Sequence[str], names: str = DEFAULT_NAMES,
                 clock: Callable[[], float] = time.monotonic, rest: str = "idle"):
        super().__init__(host, port, VmcEncoder(channels, names, clock, omit_blinks=rest == "omit"), rest)


def decode_bundle(data: bytes) -> dict[str, Any]:
    """One VMC datagram -> ``{t, values}`` (``values`` by blendshape name, in the bundle's order),
    read with python-osc's parser: the receiving app's side, for a receiver of one's own and the benchmark."""
    t = float("nan")
    values: dict[str, float] = {}
    for m in OscBundle(data):
        if m.address == TIME:
            t = float(m.params[0])
        elif m.address == VAL:
            values[str(m.params[0])] = float(m.params[1])
    return {"t": t, "values": values}
