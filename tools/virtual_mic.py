"""A real PortAudio input device without a sound card: a private PulseAudio server whose null
sinks' monitors are microphones, and ``paplay`` into a sink is a voice at that microphone.

PortAudio (Debian's libportaudio2, ALSA host API) reaches the server through alsa-plugins' pulse
PCM. Each sink is also named as an ALSA PCM of its own (``pcm.NAME { type pulse device
NAME.monitor }`` in a private config), so ``nsa devices`` lists it by name and ``--device NAME``
picks it, like a USB microphone; the ``pulse``/``default`` devices follow the server's default
source (``set_default``). Used by ``tests/nsa/live/test_mic_device.py`` and ``bench/bench_mic.py``.

    mic = VirtualMic(tmp); mic.start()
    subprocess.Popen(["nsa", "live", "--device", "nsa_mic48", ...], env=mic.env())
    mic.play("laugh.wav", "nsa_mic48")        # the voice
    mic.kill()                                 # the microphone unplugged (the server dies)

Needs the Debian packages ``pulseaudio pulseaudio-utils libasound2-plugins`` (``.ci/run``
installs them); ``missing()`` says what is absent.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

PACKAGES = "pulseaudio pulseaudio-utils libasound2-plugins"
ALSA_CONF = Path("/usr/share/alsa/alsa.conf")
PULSE_PLUGIN_GLOBS = ("/usr/lib/*/alsa-lib/libasound_module_pcm_pulse.so",
                      "/usr/lib/alsa-lib/libasound_module_pcm_pulse.so")


@dataclass(frozen=True)
class Sink:
    """A null sink: its monitor is a microphone of this rate and channel count."""

    name: str
    rate: int
    channels: int

    @property
    def description(self) -> str:
        return f"nsa virtual mic, {self.rate / 1000:g} kHz, {self.channels} ch"


DEFAULT_SINKS = (Sink("nsa_mic48", 48000, 1), Sink("nsa_mic44", 44100, 2))


def missing() -> str | None:
    """Why a virtual microphone cannot be made here, or None."""
    import glob

    absent = [b for b in ("pulseaudio", "pactl", "paplay") if shutil.which(b) is None]
    if not any(glob.glob(g) for g in PULSE_PLUGIN_GLOBS):
        absent.append("ALSA's pulse plugin")
    if not ALSA_CONF.exists():
        absent.append(str(ALSA_CONF))
    if absent:
        return f"no {', '.join(absent)} (apt-get install {PACKAGES})"
    return None


def _die_with_parent() -> None:
    """In the server's child: SIGKILL it when the process that started it dies (a killed test
    run must not leave a sound server behind; one was found running with its folder gone)."""
    import ctypes

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


class VirtualMic:
    """A PulseAudio server of its own under ``root`` with ``sinks``; ``env()`` points a client
    process (PortAudio inside it) at it and at the ALSA names of its microphones."""

    def __init__(self, root: str | Path, sinks: tuple[Sink, ...] = DEFAULT_SINKS):
        self.root = Path(root)
        self.sinks = sinks
        self.socket = self.root / "pulse" / "native"
        self.alsa_conf = self.root / "asoundrc"
        self.proc: subprocess.Popen[bytes] | None = None

    def env(self, base: dict[str, str] | None = None) -> dict[str, str]:
        env = dict(os.environ if base is None else base)
        env["PULSE_SERVER"] = f"unix:{self.socket}"
        env["ALSA_CONFIG_PATH"] = f"{ALSA_CONF}:{self.alsa_conf}"
        return env

    def start(self, timeout_s: float = 10.0) -> VirtualMic:
        why = missing()
        if why:
            raise RuntimeError(why)
        self.socket.parent.mkdir(parents=True, exist_ok=True)
        self.alsa_conf.write_text("".join(
            f'pcm.{s.name} {{\n  type pulse\n  device "{s.name}.monitor"\n'
            f'  hint {{ show on description "{s.description}" }}\n}}\n' for s in self.sinks))
        args = ["pulseaudio", "-n", "--daemonize=no", "--exit-idle-time=-1", "--disallow-exit",
                "--use-pid-file=no", f"--log-target=file:{self.root / 'pulse.log'}",
                "-L", f"module-native-protocol-unix auth-anonymous=1 socket={self.socket}"]
        for s in self.sinks:
            args += ["-L", f"module-null-sink sink_name={s.name} rate={s.rate} channels={s.channels} "
                           f"sink_properties=device.description={s.name}"]
        env = self.env()
        env["HOME"] = str(self.root)            # its own state and cookie, not the user's
        env["XDG_RUNTIME_DIR"] = str(self.root)
        self.proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     start_new_session=True, preexec_fn=_die_with_parent)
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"pulseaudio exited with {self.proc.returncode}; see {self.root / 'pulse.log'}")
            if self._pactl("info", check=False).returncode == 0:
                self.set_default(self.sinks[0].name)
                return self
            time.sleep(0.05)
        self.kill()
        raise RuntimeError(f"pulseaudio did not answer within {timeout_s:g} s; see {self.root / 'pulse.log'}")

    def _pactl(self, *args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
        return subprocess.run(["pactl", *args], env=self.env(), capture_output=True, text=True,
                              check=check, timeout=10)

    def set_default(self, sink: str) -> None:
        """Make ``sink``'s monitor the default source (what ``pulse``/``default`` record)."""
        self._pactl("set-default-source", f"{sink}.monitor")

    def play(self, wav: str | Path, sink: str, *, latency_ms: int = 20,
             verbose: bool = False) -> subprocess.Popen[bytes]:
        """``paplay`` ``wav`` into ``sink`` (its monitor hears it); ``verbose`` pipes paplay's
        stderr, which says "Stream started" when the server starts playing it."""
        return subprocess.Popen(["paplay", f"--device={sink}", f"--latency-msec={latency_ms}",
                                 *(["-v"] if verbose else []), str(wav)],
                                env=self.env(), stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE if verbose else subprocess.DEVNULL)

    def keep_alive(self, sink: str) -> subprocess.Popen[bytes]:
        """Play silence into ``sink`` until stopped, so its monitor delivers from the moment a
        stream opens, as a real microphone does (an idle null sink renders in blocks of up to 2 s,
        and its monitor then delivers nothing for that long)."""
        spec = next(s for s in self.sinks if s.name == sink)
        with open("/dev/zero", "rb") as zeros:
            return subprocess.Popen(["pacat", "--playback", "--raw", "--format=s16le", f"--rate={spec.rate}",
                                     f"--channels={spec.channels}", "--latency-msec=20", f"--device={sink}"],
                                    env=self.env(), stdin=zeros, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL)

    def kill(self) -> None:
        """SIGKILL the server: every stream on it dies at once, as when a USB mic is pulled."""
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=5)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.kill()
        self.proc = None

    def __enter__(self) -> VirtualMic:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
