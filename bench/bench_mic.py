"""What the real microphone path costs: sound leaving the player -> first visible motion at the
servo bus, for `nsa live --device` on a real PortAudio input device, against `nsa live
--input-file --realtime` of the same stream in the same run, idle and with CPU hogs.

    python bench/bench_mic.py [--seconds 40] [--hogs 0 2] [--md FILE] [--json FILE]

The device is a PulseAudio null sink's monitor (tools/virtual_mic.py: a private server; PortAudio
reads it through ALSA and alsa-plugins' pulse PCM, as on a Linux desktop); the "voice" is
`paplay -v` of the stream into the sink. Both runs are `nsa live --backend mock` under
bench/_mic_probe.py (bench/_live_probe.py's ring-block time stamps, PortAudio's own capture delay
per callback, and every goal write at the mock, all on CLOCK_MONOTONIC). (The mock, not the
simulated Protocol 2.0 bus: served from this process at load 10-13 on the shared VM, the bus
failed every run within 10-40 s, "no servo answers", before most onsets were measured.)

- sound leaving the player: `paplay -v` prints the stream's playback position (pa_stream_get_time:
  the sample the server is playing now, its latency included) every 50 ms; a sound at position
  x left the player at x + min(wall - position) over the reports of the second before it (the
  least-delayed report; an underrun in that second would make it early: underruns are counted);
- arrival: the time-stamp of the ring block holding the sound's onset (found in `--record`'s
  audio by cross-correlating the second around it with the stream: an underrun of the player
  shifts what follows);
- first motion: the first goal write moving a mouth or brow servo 0.02 rad from the pose written
  last before the sound (bench_latency's rule; sounds that start while the face still moves are
  left out, counted);
- the file run's onset -> first motion is bench_latency's number: from the feed time of the
  block holding the onset.

The onsets are the audible onsets of bench_latency's stream (unseen voices, babble between).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from _procs import CpuHogs, read_stats  # noqa: E402
from _report import report, write_outputs  # noqa: E402
from bench_latency import FACE_PARTS, VISIBLE_RAD, _pct, audible_onsets, make_stream  # noqa: E402

from tools.virtual_mic import VirtualMic, missing  # noqa: E402

PY = sys.executable
MIC = "nsa_mic48"
READY = "Ctrl-C stops safely"
LEAD_S = 2.0          # the device runs this long before the stream plays
# paplay's buffer: its reported position already accounts for it; 20 ms underran 22 times in 15 s
# at load 7.5, 100 ms 85 times in 60 s at load 10
PLAYER_LATENCY_MS = 250


def _player_priority() -> None:
    """The player stands in for a voice, which never waits for the CPU: nice -10 where allowed
    (at nice 10 and load 10 paplay underran 85 times in 60 s)."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, -10)
    except OSError:
        pass


class PlayerClock:
    """`paplay -v`'s playback-position reports: (monotonic s, stream position s) pairs."""

    def __init__(self, report: dict[str, Any]):
        self.pairs = [tuple(p) for p in report["pairs"]]
        self.underruns = int(report["underruns"])

    def left_at(self, x: float) -> float:
        """Monotonic time at which stream position ``x`` s was played."""
        w = np.array(self.pairs)
        near = w[(w[:, 1] <= x) & (w[:, 1] > x - 1.0)]
        if not len(near):
            near = w[np.argsort(np.abs(w[:, 1] - x))[:5]]
        return float(x + (near[:, 0] - near[:, 1]).min())


def first_motion(t_goal: np.ndarray, q: np.ndarray, face: np.ndarray, t_on: float) -> float | None | str:
    """ms from ``t_on`` to the first goal write moving a face servo VISIBLE_RAD[0]; None: never;
    "moving": the face was not at rest in the 0.3 s before."""
    before = np.flatnonzero(t_goal <= t_on)
    if not len(before):
        return None
    ref = q[before[-1]]
    win = (t_goal > t_on - 0.3) & (t_goal <= t_on)
    if np.abs(q[win][:, face] - ref[face]).max(initial=0.0) >= VISIBLE_RAD[0]:
        return "moving"
    after = np.flatnonzero(t_goal > t_on)
    hit = np.flatnonzero(np.abs(q[after][:, face] - ref[face]).max(axis=1) >= VISIBLE_RAD[0])
    return 1e3 * (t_goal[after[hit[0]]] - t_on) if len(hit) else None


def block_time(blocks: np.ndarray, sample: int) -> float:
    k = int(np.searchsorted(blocks[:, 1], sample, side="right"))   # first block ending after it
    return float(blocks[k, 0]) if k < len(blocks) else float("nan")


def stream_start(recorded: np.ndarray, sig: np.ndarray, sr: int) -> int:
    """Sample of the recording at which the stream starts (cross-correlation on its first 10 s)."""
    from scipy.signal import correlate

    seg = sig[: 10 * sr]
    c = correlate(recorded, seg, mode="valid", method="fft")
    return int(np.argmax(c))


def ring_sample(recorded: np.ndarray, sig: np.ndarray, sr: int, s0: int, x: float) -> int:
    """Sample of the recording holding stream position ``x`` s: the 1 s around it found again
    within [-0.5, +3] s of where a gapless copy would put it (a player underrun leaves a gap in
    the sink, so later audio reaches the ring later than the stream's own clock says)."""
    from scipy.signal import correlate

    k, half = int(x * sr), sr // 2
    tmpl = sig[max(0, k - half): k + half]
    lo = max(0, s0 + k - half - half)
    win = recorded[lo: s0 + k + 3 * sr + half]
    if len(win) < len(tmpl):
        return s0 + k
    c = correlate(win, tmpl, mode="valid", method="fft")
    return lo + int(np.argmax(c)) + (k - max(0, k - half))


def mock_goals(path: Path, rig: Any) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(times, targets (n, servos) rad, names) of the mock's goal writes (bench/_mic_probe.py)."""
    names = [sv.name for sv in rig.servos]
    last = {sv.name: sv.neutral for sv in rig.servos}
    times, q = [], []
    for t, targets in json.loads(path.read_text()):
        last = {**last, **targets}
        times.append(t)
        q.append([last[n] for n in names])
    return np.asarray(times), np.asarray(q, dtype=float).reshape(-1, len(names)), names


def run(mode: str, rig: Any, mic: VirtualMic, wav: Path, sig: np.ndarray, onsets: list[tuple[str, float, float]],
        sr: int, hogs: int, tmp: Path) -> dict[str, Any]:
    tag = f"{mode}_{hogs}"
    stamps_path, stats_path, rec = tmp / f"stamps_{tag}.json", tmp / f"stats_{tag}.json", tmp / f"rec_{tag}"
    goals_path = tmp / f"goals_{tag}.json"
    clock = None
    probe = [PY, str(ROOT / "bench" / "_mic_probe.py"), str(stamps_path), str(tmp / f"adc_{tag}.json"),
             str(goals_path), "live"]
    common = ["--backend", "mock", "--stats", str(stats_path)]
    with CpuHogs(hogs) as hog:
        if mode == "file":
            p = subprocess.run([*probe, "--input-file", str(wav), "--realtime", *common], cwd=ROOT,
                               env=mic.env(), capture_output=True, text=True, timeout=len(sig) / sr + 300)
            err = p.stderr
        else:
            silence = mic.keep_alive(MIC)   # the mic delivers from the moment it opens
            err_path = tmp / f"stderr_{tag}.txt"
            with open(err_path, "w") as err_file:
                live = subprocess.Popen([*probe, "--device", MIC, "--record", str(rec), *common], cwd=ROOT,
                                        env=mic.env(), stdout=subprocess.DEVNULL, stderr=err_file)
                while READY not in err_path.read_text():
                    if live.poll() is not None:
                        raise RuntimeError("nsa live exited before listening: " + err_path.read_text()[-800:])
                    time.sleep(0.2)
                time.sleep(LEAD_S)
                player_path = tmp / f"player_{tag}.json"
                subprocess.run([PY, str(ROOT / "bench" / "_mic_probe.py"), "--player", str(wav), MIC,
                                str(PLAYER_LATENCY_MS), str(player_path)], env=mic.env(),
                               timeout=len(sig) / sr + 60, check=True, preexec_fn=_player_priority)
                clock = PlayerClock(json.loads(player_path.read_text()))
                time.sleep(1.0)
                live.send_signal(signal.SIGINT)
                live.wait(timeout=60)
            silence.kill()
            silence.wait()
            err = err_path.read_text()
    stats = read_stats(stats_path, f"nsa live ({mode})", err)
    blocks = np.array([b for b in json.loads(stamps_path.read_text())["blocks"] if b[1] >= 0], dtype=float)
    t_goal, q, names = mock_goals(goals_path, rig)
    face = np.array([any(part in n for part in FACE_PARTS) for n in names])
    out: dict[str, Any] = {"mode": mode, "hogs": hogs, "loadavg_1min": hog.load, "stop_reason": stats["stop_reason"],
                           "ring": stats["stats"]["ring"], "input": stats["stats"].get("input"),
                           "goal_writes": len(t_goal), "events": [(e["onset_s"], e["action"]) for e in stats["events"]]}
    s0 = 0
    recorded = None
    if mode == "device":
        import soundfile as sf

        recorded, _ = sf.read(str(rec / "audio.wav"), dtype="float32")
        s0 = stream_start(recorded, sig, sr)
        out["stream_start_in_ring_s"] = s0 / sr
        assert clock is not None
        out["player_underruns"] = clock.underruns
        adc = json.loads((tmp / f"adc_{tag}.json").read_text())
        out["portaudio_capture_delay_ms"] = {"p50": 1e3 * _pct(adc, 50), "p95": 1e3 * _pct(adc, 95),
                                             "max": 1e3 * max(adc, default=float("nan")), "callbacks": len(adc)}
    rows = []
    for label, _, audible_s in onsets:
        at = s0 + int(audible_s * sr) if recorded is None else ring_sample(recorded, sig, sr, s0, audible_s)
        arrival = block_time(blocks, at)
        row: dict[str, Any] = {"label": label, "audible_onset_s": audible_s}
        if mode == "file":
            row["motion_ms"] = first_motion(t_goal, q, face, arrival)
        else:
            assert clock is not None
            left = clock.left_at(audible_s)
            row["motion_ms"] = first_motion(t_goal, q, face, left)
            row["capture_ms"] = 1e3 * (arrival - left)
            row["after_arrival_ms"] = first_motion(t_goal, q, face, arrival)
        rows.append(row)
    out["onsets"] = rows
    ok = [r for r in rows if isinstance(r["motion_ms"], float)]
    out["summary"] = {
        "motion_ms": {"p50": _pct([r["motion_ms"] for r in ok], 50), "p95": _pct([r["motion_ms"] for r in ok], 95),
                      "n": len(ok), "never_moved": sum(r["motion_ms"] is None for r in rows),
                      "not_at_rest": sum(r["motion_ms"] == "moving" for r in rows)},
    }
    if mode == "device":
        cap = [r["capture_ms"] for r in ok]
        aft = [r["after_arrival_ms"] for r in rows if isinstance(r["after_arrival_ms"], float)]
        out["summary"]["capture_ms"] = {"p50": _pct(cap, 50), "p95": _pct(cap, 95), "max": max(cap, default=float("nan"))}
        out["summary"]["after_arrival_ms"] = {"p50": _pct(aft, 50), "p95": _pct(aft, 95), "n": len(aft)}
    return out


def to_markdown(obj: dict[str, Any], command: str) -> str:
    def pair(r: dict[str, Any], key: str) -> str:
        return "" if r.get(f"{key}_p50_ms") is None else f"{r[f'{key}_p50_ms']:.1f} / {r[f'{key}_p95_ms']:.1f}"

    out = [f"`{command}` ({obj['machine']['when']}, load {obj['loadavg']})", "",
           "| run | source | ring (file: feed) -> first motion p50 / p95 (ms) | PortAudio's capture delay p50 / p95 (ms) "
           "| paplay's position -> first motion p50 / p95 (ms) | of it, paplay's position -> ring p50 / p95 (ms) "
           "| onsets | player underruns | ring overflows | stop |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in obj["rows"]:
        dev = r["source"].startswith("--device")
        ring = pair(r, "after_arrival") if dev else pair(r, "motion")
        out.append(f"| {r['run']} | {r['source']} | {ring} | {pair(r, 'portaudio_delay')} | "
                   f"{pair(r, 'motion') if dev else ''} | {pair(r, 'capture')} | {r['n']} | "
                   f"{'' if r['player_underruns'] is None else r['player_underruns']} | {r['overflows']} | {r['stop']} |")
    return "\n".join(out) + "\n"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=40.0, help="stream length")
    ap.add_argument("--hogs", type=int, nargs="+", default=[0, 2], help="competing processes per run")
    ap.add_argument("--name", default="bench_mic", help="JSON name under out/bench/")
    ap.add_argument("--md", help="write the table as Markdown here")
    ap.add_argument("--json", help="also write the JSON here")
    ap.add_argument("--keep", help="keep the runs' raw files (block and packet stamps, recordings) here")
    args = ap.parse_args(argv)
    why = missing()
    if why:
        raise SystemExit(f"bench_mic: no virtual microphone: {why}")
    from nsa.hmm.train import default_bank
    from nsa.io.audio import save_audio
    from robot.config import load_rig

    load0 = os.getloadavg()[0]
    rig = load_rig()
    bank = default_bank()   # built before timing: `nsa live` loads the cached one
    sig, placed = make_stream(args.seconds, bank.sr, int(bank.fps))
    onsets = audible_onsets(sig, bank.sr, int(bank.fps), placed)
    rows: list[dict[str, Any]] = []
    runs: dict[str, Any] = {}
    if args.keep:
        Path(args.keep).mkdir(parents=True, exist_ok=True)
    with (contextlib.nullcontext(args.keep) if args.keep else tempfile.TemporaryDirectory(prefix="nsa-bench-mic-")) as d, \
            VirtualMic(Path(d) / "pulse") as mic:
        tmp = Path(d)
        wav = save_audio(tmp / "stream.wav", sig, bank.sr)
        for h in args.hogs:
            for mode in ("device", "file"):
                r = run(mode, rig, mic, wav, sig, onsets, bank.sr, h, tmp)
                name = ("idle" if h == 0 else f"+{h} hogs")
                runs[f"{mode} {name}"] = r
                s = r["summary"]
                rows.append({"run": name, "source": f"--device {MIC}" if mode == "device" else "--input-file --realtime",
                             "motion_p50_ms": s["motion_ms"]["p50"], "motion_p95_ms": s["motion_ms"]["p95"],
                             "n": s["motion_ms"]["n"],
                             "capture_p50_ms": s.get("capture_ms", {}).get("p50"),
                             "capture_p95_ms": s.get("capture_ms", {}).get("p95"),
                             "after_arrival_p50_ms": s.get("after_arrival_ms", {}).get("p50"),
                             "after_arrival_p95_ms": s.get("after_arrival_ms", {}).get("p95"),
                             "portaudio_delay_p50_ms": r.get("portaudio_capture_delay_ms", {}).get("p50"),
                             "portaudio_delay_p95_ms": r.get("portaudio_capture_delay_ms", {}).get("p95"),
                             "player_underruns": r.get("player_underruns"),
                             "overflows": r["ring"]["overflows"] + r["ring"].get("input_overflows", 0),
                             "stop": r["stop_reason"]})
    extra = {"loadavg": f"{load0:.1f}/{os.getloadavg()[0]:.1f}", "stream_s": args.seconds, "sounds": len(onsets),
             "runs": runs}
    obj = report(args.name, rows, extra)
    write_outputs(obj, "bench_mic.py", argv if argv is not None else sys.argv[1:], md=args.md, json_path=args.json,
                  to_markdown=to_markdown)
    return obj


if __name__ == "__main__":
    main()
