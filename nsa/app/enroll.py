"""``nsa enroll``: teach nsa a voice in two minutes, the way a servo head is calibrated.

A guided session. With a microphone it asks for a few seconds of room noise, then each action in
turn ("laugh now", 3-5 takes each), then ordinary speech (the ``other`` class); every take shows
a level meter while it records, then its peak level and the event the detector found in it, and
can be kept (Enter), redone (r) or the session ended (q). Without a terminal on stdin every take
is kept. With ``--from DIR`` the takes are folder-per-label recordings (as ``nsa detect train``
takes them; a ``room/`` or ``noise/`` folder is the room) played through the same path.

Every take, microphone or file, goes through the live path's ``Source`` (a ring buffer fed
by PortAudio or by ``ArraySource``) and is cut to the detected event as the live detector would
see it. Then the profile is made (``nsa.profile.train_profile``): the classifier on the takes,
the speaker's own leave-one-take-out accuracy per action and what to re-record, the detector's
thresholds for the room, the bank's audio adapted to the voice (``nsa.hmm.adapt``), all
written as one profile file and its bank beside it (``nsa.profile``).
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from nsa.errors import InputError
from nsa.live.events import EventDetector, clip_events
from nsa.live.sources import ArraySource, Source
from nsa.markers import ACTIONS
from nsa.profile import Profile, Take, bank_fingerprint, train_profile

log = logging.getLogger(__name__)

ROOM_KINDS = ("room", "noise")
PREROLL_S = 0.25           # audio kept before the detected onset (the floor tracker's run-in)
POSTROLL_S = 0.15
ROOM_S = 4.0
SPEECH_S = 6.0
TAKE_S = 6.0               # a long cry or yawn fits
METER_DB = (-60.0, 0.0)    # the meter's span, dBFS
TOO_QUIET_DBFS = -45.0
CLIPPED_FRACTION = 1e-3


@dataclass(frozen=True)
class Prompt:
    """One take to record: its label (a class of the classifier), kind (``room``, ``speech``, an
    action or a folder name), the text shown, how long to record, which take of how many."""
    label: str
    kind: str
    text: str
    seconds: float
    index: int = 1
    count: int = 1


def session_prompts(takes: int = 3) -> list[Prompt]:
    """Room noise, ``takes`` of each action, then speech: the microphone session."""
    if not 1 <= takes <= 10:
        raise InputError(f"expected 1..10 takes per action, got {takes}", field="--takes")
    out = [Prompt("other", "room", "stay quiet for a few seconds: recording the room", ROOM_S)]
    for a in ACTIONS:
        out += [Prompt(a, a, f"{a} now", TAKE_S, i + 1, takes) for i in range(takes)]
    out.append(Prompt("other", "speech", "say a sentence or two in your ordinary voice", SPEECH_S))
    return out


# --- where the audio of a take comes from ----------------------------------------------------------
class Feed:
    """Gives the audio source for each prompted take (``None``: nothing left for this prompt)."""

    sample_rate: int

    def source(self, prompt: Prompt) -> Source | None:
        raise NotImplementedError

    def own_rate(self, source: Source) -> tuple[np.ndarray, int] | None:
        """The take behind ``source`` as recorded, at its own rate, when ``source`` plays it
        resampled (a clip file); None when ``source``'s samples are the recording (a microphone)."""
        return None


class MicFeed(Feed):
    """The microphone, opened once for the whole session."""

    def __init__(self, device: int | str | None, sample_rate: int, blocksize: int = 1024):
        from nsa.live.sources import MicSource

        self.sample_rate = sample_rate
        self.mic = MicSource(device, sample_rate, blocksize=blocksize, ring_seconds=2.0)
        self._started = False

    def source(self, prompt: Prompt) -> Source:
        if not self._started:
            self.mic.start()
            self._started = True
        self.mic.ring.read_into(np.zeros(self.mic.ring.available, dtype=np.float32))  # drop the past
        return self.mic

    def close(self) -> None:
        self.mic.stop()


class FileFeed(Feed):
    """Recorded clips played through ``ArraySource`` as the prompted takes: ``clips`` maps a
    prompt kind to its clips (paths or mono arrays at ``sample_rate``), used in order; a redo
    takes the next clip of that kind, or the same one again when there is no other."""

    def __init__(self, clips: dict[str, Sequence[Path | np.ndarray]], sample_rate: int, *,
                 realtime: bool = False, blocksize: int = 1024):
        self.clips = {k: list(v) for k, v in clips.items()}
        self.sample_rate = sample_rate
        self.realtime = realtime
        self.blocksize = blocksize
        self._next = {k: 0 for k in self.clips}
        self.names: dict[int, str] = {}
        self._own: dict[int, tuple[np.ndarray, int]] = {}

    def source(self, prompt: Prompt) -> Source | None:
        from nsa.io.audio import load_audio, resample

        pool = self.clips.get(prompt.kind) or []
        if not pool:
            return None
        i = self._next[prompt.kind]
        clip = pool[i % len(pool)]
        self._next[prompt.kind] = i + 1
        own = None
        if isinstance(clip, Path):
            audio = load_audio(clip, sr=None)
            x, name = resample(audio.samples, audio.sr, self.sample_rate), clip.name
            if audio.sr != self.sample_rate:
                own = (audio.samples, audio.sr)
        else:
            x, name = np.asarray(clip, dtype=np.float32), f"{prompt.kind} clip {i + 1}"
        src = ArraySource(x, self.sample_rate, realtime=self.realtime, blocksize=self.blocksize,
                          ring_seconds=max(2.0, len(x) / self.sample_rate + 1.0))
        self.names[id(src)] = name
        if own is not None:
            self._own[id(src)] = own
        return src

    def own_rate(self, source: Source) -> tuple[np.ndarray, int] | None:
        return self._own.get(id(source))


def folder_prompts(folder: str | Path) -> tuple[dict[str, list[Path]], list[Prompt]]:
    """``--from DIR``: DIR/<label>/ clips by folder name, and one prompt per clip (the room first);
    give the clips to ``FileFeed``."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("not a folder of labelled clips (expected DIR/<label>/*.wav)", path=folder)
    from nsa.io.audio_folders import audio_files, label_near_miss, near_miss_message

    clips: dict[str, list[Path]] = {}
    for sub in sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")):
        meant = label_near_miss(sub.name)
        if meant is not None:  # else yawns/ was enrolled as `other`: the profile learnt to reject the user's yawns
            raise InputError(near_miss_message(sub.name, meant), path=sub)
        files = audio_files(sub)
        if files:
            clips[sub.name] = files
    if not any(k in ACTIONS for k in clips):
        raise InputError(f"no clips in any of the action folders {', '.join(f'{a}/' for a in ACTIONS)}",
                         path=folder)
    order = [k for k in clips if k in ROOM_KINDS] + [a for a in ACTIONS if a in clips] \
        + [k for k in clips if k not in ACTIONS and k not in ROOM_KINDS]
    prompts = [Prompt(k if k in ACTIONS else "other", k, f"{k} ({p.name})", float("inf"), i + 1, len(clips[k]))
               for k in order for i, p in enumerate(clips[k])]
    return clips, prompts


# --- one take ----------------------------------------------------------------------------------------
def dbfs(x: np.ndarray) -> float:
    return float(10 * np.log10(np.mean(np.square(x, dtype=np.float64)) + 1e-12)) if len(x) else -120.0


def peak_dbfs(x: np.ndarray) -> float:
    """The sample peak (dBFS) of ``x``, which must be the recording at its own rate: resampled,
    a loud take overshoots between its samples (+1.9 dBFS from a clip peaking at -0.2), which is
    no clipping of the recording."""
    return float(20 * np.log10(np.abs(x).max() + 1e-12)) if len(x) else -120.0


def meter(level_dbfs: float, peak_dbfs: float, width: int = 30) -> str:
    """A text level meter: ``[#########.........]  -23 dBFS  peak -12``."""
    lo, hi = METER_DB
    n = int(round(np.clip((level_dbfs - lo) / (hi - lo), 0, 1) * width))
    p = int(round(np.clip((peak_dbfs - lo) / (hi - lo), 0, 1) * width))
    bar = "".join("#" if i < n else ("|" if i == p - 1 else ".") for i in range(width))
    return f"[{bar}] {level_dbfs:6.1f} dBFS  peak {peak_dbfs:6.1f}"


def capture(source: Source, seconds: float, on_block: Callable[[np.ndarray], None] | None = None,
            clock: Callable[[], float] = time.monotonic) -> np.ndarray:
    """Read ``seconds`` of audio (or until a file source ends) from a live-path source."""
    sr = source.sample_rate
    want = int(seconds * sr) if np.isfinite(seconds) else None
    buf = np.zeros(max(source.blocksize, sr // 20), dtype=np.float32)
    parts: list[np.ndarray] = []
    got = 0
    source.start()
    t_last = clock()
    try:
        while want is None or got < want:
            source.check()
            n = source.read_into(buf[: buf.size if want is None else min(buf.size, want - got)])
            if n:
                parts.append(buf[:n].copy())
                got += n
                t_last = clock()
                if on_block is not None:
                    on_block(parts[-1])
            elif source.finished:
                break
            else:
                if clock() - t_last > 2.0:
                    raise InputError("the audio input delivered nothing for 2 s", field="--device")
                time.sleep(0.005)
    finally:
        if isinstance(source, ArraySource):
            source.stop()
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.float32)


@dataclass
class TakeResult:
    """A recorded take, what was found in it, and its problems (empty: fine)."""
    prompt: Prompt
    samples: np.ndarray
    source: str
    peak_dbfs: float
    level_dbfs: float
    clipped: float
    events: list[tuple[float, float]]        # (start_s, end_s) of the detected events
    problems: list[str] = field(default_factory=list)

    def line(self) -> str:
        if self.prompt.kind in ROOM_KINDS and not self.events:
            ev = f"room noise {self.level_dbfs:.1f} dBFS, no event"
        else:
            ev = "no event detected" if not self.events else "event " + ", ".join(
                f"{a:.2f}-{b:.2f} s" for a, b in self.events)
        tail = f"  !! {'; '.join(self.problems)}" if self.problems else "  ok"
        return f"peak {self.peak_dbfs:6.1f} dBFS  {ev}{tail}"


def analyse_take(prompt: Prompt, samples: np.ndarray, source: str, bank: Any,
                 detect: dict[str, float], own_rate: np.ndarray | None = None) -> TakeResult:
    """``samples`` at the bank's rate; ``own_rate``: the same take as recorded, when ``samples`` is
    it resampled (``Feed.own_rate``): its peak and clipping are measured there (``peak_dbfs``)."""
    sr, fps = bank.sr, bank.fps
    x = np.asarray(samples, dtype=np.float32)
    recorded = x if own_rate is None else np.asarray(own_rate, dtype=np.float32)
    peak = peak_dbfs(recorded)
    clipped = float(np.mean(np.abs(recorded) >= 0.999)) if len(recorded) else 0.0
    events: list[tuple[float, float]] = []
    still_sounding = False
    if len(x) >= 3 * sr / fps:
        A = bank.audio_features(x)
        det = EventDetector(fps=fps, **detect)
        # (as replay finds them: with the mutes' marks and the level's confirmation when [detect] asks)
        events = [(e.onset / fps, e.offset / fps) for e in clip_events(x, sr, fps, A, bank.features, det)]
        # the take ended inside the event, on sound (not in the event's hangover): cut off
        tail = A[-max(3, int(0.1 * fps)):, 0] * (10 / np.log(10))
        still_sounding = det.in_event and det.floor_db is not None and \
            float(np.median(tail)) > det.floor_db + det.off_db
    problems = []
    if prompt.kind in ROOM_KINDS:
        if events:
            problems.append("the room was not quiet (the detector heard a sound): record it again in silence")
    else:
        if not events:
            problems.append("no event detected: louder, or closer to the microphone")
        elif still_sounding and np.isfinite(prompt.seconds) and prompt.label != "other":
            problems.append("cut off by the end of the take: start sooner after the prompt")
        if peak < TOO_QUIET_DBFS:
            problems.append(f"too quiet (peak {peak:.0f} dBFS)")
    if clipped > CLIPPED_FRACTION:
        problems.append(f"clipped ({100 * clipped:.1f}% of samples): further from the microphone")
    return TakeResult(prompt, x, source, peak, dbfs(x), clipped, events, problems)


def take_features(res: TakeResult, bank: Any) -> list[Take]:
    """The classifier's takes from one recorded take: the span from the first onset to the last
    offset (speech: every event), padded as the live detector's pre-roll would see it; the room
    take whole."""
    sr = bank.sr
    name = f"{res.prompt.kind} take {res.prompt.index} ({res.source})"

    def cut(a: float, b: float) -> np.ndarray:
        return res.samples[max(0, int((a - PREROLL_S) * sr)): int((b + POSTROLL_S) * sr)]

    if res.prompt.kind in ROOM_KINDS or not res.events:
        if res.prompt.kind not in ROOM_KINDS:
            return []  # nothing was heard: the take is not used (the report says so)
        spans = [res.samples]
    elif res.prompt.label == "other":
        spans = [cut(a, b) for a, b in res.events]
    else:
        spans = [cut(res.events[0][0], res.events[-1][1])]
    out = []
    for x in spans:
        A = bank.audio_features(x)
        if len(A) >= 3:
            out.append(Take(res.prompt.label, A, name, res.prompt.kind))
    return out


# --- the session ---------------------------------------------------------------------------------
Ask = Callable[[str], str]


def terminal_ask(stdin: TextIO) -> Ask | None:
    """Enter/r/q from a terminal; None (keep every take) when stdin is not one."""
    if not stdin.isatty():
        return None

    def ask(question: str) -> str:
        import termios

        termios.tcflush(stdin, termios.TCIFLUSH)  # keys pressed while recording are not answers
        sys.stdout.write(question)
        sys.stdout.flush()
        return (stdin.readline() or "q").strip().lower()
    return ask


@dataclass
class Session:
    """A guided enrolment: ``run(feed, prompts)`` records and checks every take; the kept takes
    are in ``results``."""
    bank: Any
    detect: dict[str, float]
    out: TextIO = sys.stdout
    ask: Ask | None = None
    live_meter: bool = False           # redraw the meter in place (a terminal)
    results: list[TakeResult] = field(default_factory=list)
    quit: bool = False

    def say(self, text: str = "") -> None:
        self.out.write(text + "\n")
        self.out.flush()

    def _meter_cb(self, sr: int, own: tuple[np.ndarray, int] | None = None
                  ) -> tuple[Callable[[np.ndarray], None], list[float]]:
        """The live meter's block callback; the peak so far is the recording's at its own rate
        (``own``: the take as recorded, when the blocks are it resampled), as the take's line says."""
        peak = [-120.0]
        played = [0]
        running = None if own is None else np.maximum.accumulate(np.abs(own[0]))

        def on_block(block: np.ndarray) -> None:
            lvl = dbfs(block)
            played[0] += len(block)
            if running is None:
                peak[0] = max(peak[0], peak_dbfs(block))
            elif len(running):
                upto = min(len(running), int(np.ceil(played[0] * own[1] / sr)))
                peak[0] = float(20 * np.log10(running[max(upto, 1) - 1] + 1e-12))
            if self.live_meter:
                self.out.write("\r    " + meter(lvl, peak[0]))
                self.out.flush()
        return on_block, peak

    def record(self, feed: Feed, prompt: Prompt) -> TakeResult | None:
        source = feed.source(prompt)
        if source is None:
            return None
        name = getattr(feed, "names", {}).get(id(source), "microphone")
        own = feed.own_rate(source)
        on_block, _ = self._meter_cb(source.sample_rate, own)
        samples = capture(source, prompt.seconds, on_block)
        # the part of the recording that was captured (a take stops at its prompt's length)
        recorded = None if own is None else own[0][:int(np.ceil(len(samples) * own[1] / source.sample_rate))]
        res = analyse_take(prompt, samples, name, self.bank, self.detect, recorded)
        if self.live_meter:
            self.out.write("\r" + " " * 70 + "\r")
        self.say("    " + meter(res.level_dbfs, res.peak_dbfs))
        self.say("    " + res.line())
        return res

    def run(self, feed: Feed, prompts: Sequence[Prompt]) -> list[TakeResult]:
        for prompt in prompts:
            if self.quit:
                break
            count = f" (take {prompt.index} of {prompt.count})" if prompt.count > 1 else ""
            while True:
                self.say(f">>> {prompt.text}{count}")
                res = self.record(feed, prompt)
                if res is None:
                    self.say("    (no recording for this prompt: skipped)")
                    break
                answer = "" if self.ask is None else self.ask("    [Enter] keep  [r] redo  [q] quit: ")
                if answer.startswith("r"):
                    continue
                if answer.startswith("q"):
                    self.quit = True
                    break
                self.results.append(res)
                break
        return self.results


def room_noise(results: Sequence[TakeResult], bank: Any) -> np.ndarray | None:
    """The energy column (dB above the front end's floor) of the room takes, for the thresholds."""
    rooms = [r for r in results if r.prompt.kind in ROOM_KINDS and len(r.samples)]
    if not rooms:
        return None
    return np.concatenate([bank.audio_features(r.samples)[:, 0] for r in rooms]) * (10 / np.log(10))


def adapt_bank(bank: Any, takes: Sequence[Take]) -> Any:
    """The bank with its audio emissions MAP-adapted to the speaker's action takes (each adapts
    the models of its action; ``nsa.hmm.adapt``); the visual side is untouched."""
    from nsa.hmm.adapt import adapt_bank_features

    return adapt_bank_features(bank, [(t.A, t.label) for t in takes if t.label in ACTIONS])


@dataclass
class Enrolment:
    """What ``enroll`` made: the profile (saved), the kept takes and the per-take results."""
    profile: Profile
    results: list[TakeResult]
    takes: list[Take]


def make_profile(results: Sequence[TakeResult], bank: Any, output: str | Path, *, name: str,
                 base_detect: dict[str, float], adapt: bool = True) -> Enrolment:
    """Train and write the profile (and its bank beside it) from the kept takes."""
    takes = [t for r in results for t in take_features(r, bank)]
    if not takes:
        raise InputError("no usable takes (nothing was detected in any of them)", field="takes")
    clf, report, detect, room = train_profile(takes, name=name, bank=bank, fps=bank.fps, sr=bank.sr,
                                              noise_energy_db=room_noise(results, bank),
                                              base_detect=base_detect)
    report["take_problems"] = [f"{r.prompt.kind} take {r.prompt.index} ({r.source}): {'; '.join(r.problems)}"
                                for r in results if r.problems]
    rooms = [r for r in results if r.prompt.kind in ROOM_KINDS]
    if rooms:
        room["noise_dbfs"] = float(np.mean([r.level_dbfs for r in rooms]))
    voice = [r.peak_dbfs for r in results if r.prompt.label in ACTIONS and r.events]
    if voice:
        room["voice_peak_dbfs"] = float(np.median(voice))
    did = adapt and any(t.label in ACTIONS for t in takes)
    adapted = adapt_bank(bank, takes) if did else bank
    output = Path(output).with_suffix(".npz")
    output.parent.mkdir(parents=True, exist_ok=True)
    bank_name = output.stem + ".bank.npz"
    adapted.save(output.parent / bank_name)
    from nsa.features import front_end_record

    profile = Profile(name=name, classifier=clf, features=front_end_record(bank.features),
                      bank_file=bank_name, bank_fingerprint=bank_fingerprint(adapted),
                      base_bank_fingerprint=bank_fingerprint(bank), adapted=did, detect=detect,
                      room=room, report=report)
    profile.save(output)
    return Enrolment(profile, list(results), takes)


def report_lines(profile: Profile) -> Iterator[str]:
    """The end-of-session summary for a person."""
    rep = profile.report
    cv = rep["cv"]
    yield f"profile {profile.name!r} -> {profile.path}"
    yield (f"bank: {'audio adapted to the voice' if profile.adapted else 'not adapted (--no-adapt)'}"
           f" -> {profile.bank_file}")
    room = profile.room
    if "noise_dbfs" in room:
        yield (f"room: noise {room['noise_dbfs']:.1f} dBFS; detector onset {profile.detect['on_db']:.1f} dB, "
               f"offset {profile.detect['off_db']:.1f} dB above the floor")
    yield "your own cross-validated accuracy (leave one take out):"
    for c, r in cv["per_action"].items():
        yield f"  {c:7s} {r['accuracy']:5.0%}  ({r['takes']} takes)"
    yield f"  overall {cv['accuracy']:.0%}"
    for line in rep["advice"] + rep.get("take_problems", []):
        yield f"re-record: {line}"
    if not rep["advice"]:
        yield "every action is recognised: nothing to re-record"

