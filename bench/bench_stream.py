"""Latency where a game engine meets nsa: sound onset in the input -> the first Live Link Face UDP
packet whose jawOpen or smile moves, for `nsa live --input-file ... --realtime --backend mock
--model TRACKS_BANK --live-link-udp 127.0.0.1:PORT`; idle and with two CPU hogs.

    python bench/bench_stream.py --model TRACKS_BANK [--seconds 60] [--hogs 0 2] [--md FILE]

`nsa live` runs in a child process under bench/_live_probe.py, which time-stamps every audio
block fed into the ring (CLOCK_MONOTONIC); this process receives every packet on a localhost UDP
socket (a receiver thread at SCHED_FIFO where the OS allows it, standing in for the engine),
time-stamps it on the same clock and decodes it (``nsa.live.stream.decode_packet``). The stream
is bench_latency's (unseen voices P09/P10: laughs, cries, sneezes, yawns, babble between, over a
noise floor); onsets are bench_latency.audible_onsets with the tracks bank's own features.

- onset -> moving packet: from the feed time of the block holding a sound's audible onset to the
  arrival of the first packet in which jawOpen, mouthSmileLeft or mouthSmileRight differs by
  >= 0.05 (and >= 0.10) from the last packet before the onset; sounds whose face was not at rest
  (one of the three moved >= 0.05 in the 0.3 s before) are left out and counted;
- onset -> any weight moving (added after the first run, whose p95 came from a yawn and a cry
  whose first motion is not the jaw or a smile): the same with every weight the model holds, the
  analogue of bench_latency's "any mouth or brow servo";
- packet interval at the receiver (the model's 60 fps is 16.7 ms); packets before the first onset
  (the rest pose, not nothing);
- a closed-port run: the frame loop's arrival_to_command p95 and the counted send errors against
  the open-port idle run (the stream must not slow the head).
"""

from __future__ import annotations

import argparse
import json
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
from bench_latency import _pct, audible_onsets, make_stream  # noqa: E402

from nsa.live.stream import PacketReceiver, closed_udp_port, decode_packet  # noqa: E402

SEED = 0
MOVES = (0.05, 0.10)
WATCH = ("JawOpen", "MouthSmileLeft", "MouthSmileRight")
RECEIVER_PRIORITY = 50
PY = sys.executable


def live_run(bank_dir: str, wav: Path, onsets: list[tuple[str, float, float]], sr: int, seconds: float,
             hogs: int, tmp: Path, closed: bool = False) -> dict[str, Any]:
    tag = f"{hogs}{'_closed' if closed else ''}"
    stamps_path, stats_path = tmp / f"stamps_{tag}.json", tmp / f"stats_{tag}.json"
    with CpuHogs(hogs) as hog:
        with PacketReceiver(realtime=RECEIVER_PRIORITY) as rx:
            port = closed_udp_port() if closed else rx.port
            cmd = [PY, str(ROOT / "bench" / "_live_probe.py"), str(stamps_path), "-q", "live", "--input-file",
                   str(wav), "--realtime", "--backend", "mock", "--model", bank_dir,
                   "--live-link-udp", f"127.0.0.1:{port}", "--stats", str(stats_path)]
            t0 = time.monotonic()
            p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=seconds + 600)
            wall = time.monotonic() - t0
    stats = read_stats(stats_path, f"nsa live (exit {p.returncode})", p.stderr)
    stamps = json.loads(stamps_path.read_text())
    out: dict[str, Any] = {"hogs": hogs, "closed_port": closed, "exit": p.returncode, "wall_s": wall,
                           "loadavg_1min": hog.load, "receiver_realtime": rx.realtime_granted,
                           "stream_stats": stats["stats"].get("stream"),
                           "arrival_to_command": stats["stats"]["latency"]["arrival_to_command"],
                           "frame": stats["stats"]["latency"]["frame"], "frames": stats["frames"],
                           "events": len(stats["events"]), "stop_reason": stats["stop_reason"]}
    if not closed:
        out.update(analyse(rx.packets, stamps, onsets, sr))
    return out


def analyse(packets: list[tuple[float, bytes]], stamps: dict[str, Any], onsets: list[tuple[str, float, float]],
            sr: int) -> dict[str, Any]:
    blocks = np.array([b for b in stamps["blocks"] if b[1] >= 0], dtype=float).reshape(-1, 2)
    t = np.array([a for a, _ in packets])
    dec = [decode_packet(d) for _, d in packets]
    frames = np.array([d["frame"] + d["sub_frame"] for d in dec])  # time of day, in frames
    v = np.array([[d["values"][n] for n in WATCH] for d in dec]).reshape(-1, len(WATCH))
    every = np.array([list(d["values"].values()) for d in dec]).reshape(len(dec), -1)
    iv = np.diff(t) * 1e3
    first_on = None
    rows, skipped = [], 0
    for label, sound_s, audible_s in onsets:
        k = int(np.searchsorted(blocks[:, 1], int(audible_s * sr), side="right"))
        if k >= len(blocks):
            continue
        t_on = blocks[k, 0]
        first_on = t_on if first_on is None else first_on
        before = np.flatnonzero(t <= t_on)
        if not len(before):
            continue
        ref = v[before[-1]]
        win = (t > t_on - 0.3) & (t <= t_on)
        if np.abs(v[win] - ref).max(initial=0.0) >= MOVES[0]:
            skipped += 1
            continue
        after = np.flatnonzero(t > t_on)
        dev = np.abs(v[after] - ref).max(axis=1)
        row: dict[str, Any] = {"label": label, "sound_onset_s": sound_s, "audible_onset_s": audible_s}
        for thr in MOVES:
            hit = np.flatnonzero(dev >= thr)
            row[f"ms_{thr:g}"] = 1e3 * (t[after[hit[0]]] - t_on) if len(hit) else None
        hit = np.flatnonzero(np.abs(every[after] - every[before[-1]]).max(axis=1) >= MOVES[0])
        row["any_ms_0.05"] = 1e3 * (t[after[hit[0]]] - t_on) if len(hit) else None
        rows.append(row)
    lat = {thr: [r[f"ms_{thr:g}"] for r in rows if r[f"ms_{thr:g}"] is not None] for thr in MOVES}
    anyw = [r["any_ms_0.05"] for r in rows if r["any_ms_0.05"] is not None]
    idle = np.flatnonzero(t < first_on) if first_on is not None else np.arange(len(t))
    rest = np.array([max(abs(x) for x in dec[i]["values"].values()) for i in idle])
    return {"packets": int(len(t)), "frames_in_order": bool(np.all(np.diff(frames) > 0)),
            "interval_ms": {"p50": _pct(iv, 50), "p95": _pct(iv, 95), "p99": _pct(iv, 99),
                            "max": float(iv.max()) if len(iv) else float("nan")},
            "packets_per_s": float((len(t) - 1) / (t[-1] - t[0])) if len(t) > 1 else float("nan"),
            "idle_packets": int(len(idle)), "idle_packets_at_rest": int(np.sum(rest == 0.0)),
            "onset_to_moving_packet_ms": {"p50": _pct(lat[MOVES[0]], 50), "p95": _pct(lat[MOVES[0]], 95),
                                          "max": max(lat[MOVES[0]], default=float("nan")),
                                          "n": len(lat[MOVES[0]]),
                                          "never_moved": sum(r[f"ms_{MOVES[0]:g}"] is None for r in rows),
                                          "skipped_not_at_rest": skipped},
            "onset_to_0.10_ms": {"p50": _pct(lat[MOVES[1]], 50), "p95": _pct(lat[MOVES[1]], 95),
                                 "n": len(lat[MOVES[1]])},
            "onset_to_any_weight_ms": {"p50": _pct(anyw, 50), "p95": _pct(anyw, 95),
                                       "max": max(anyw, default=float("nan")), "n": len(anyw)},
            "onsets": rows}


def to_markdown(obj: dict[str, Any], command: str) -> str:
    m = obj["machine"]
    out = ["# Latency at the engine: Live Link Face UDP", "", f"Command: `{command}`", "",
           f"Machine: {m['cores']} cores, Python {m['python']}, {m['when']}; shared with other engineers' jobs. "
           f"Model: {obj['model']}. Stream: {obj['stream_s']:.0f} s, {obj['sounds']} non-speech sounds "
           "(unseen voices). `+2 hogs`: two CPU-bound processes started by the benchmark.", "",
           "| run | load (1-min, start/end) | onset->packet moving 0.05 p50 (ms) | p95 | max | n | never | "
           "not at rest | 0.10 p50 | 0.10 p95 | any weight 0.05 p50 | p95 | packet interval p50 (ms) | p95 | p99 | max | packets/s | "
           "idle packets (at rest) | send errors | frame loop arrival->command p95 (ms) |",
           "| --- |" + " --- |" * 19]
    for name, r in obj["runs"].items():
        ld, s = r["loadavg_1min"], r["stream_stats"] or {}
        a2c = r["arrival_to_command"]["p95_ms"]
        if r["closed_port"]:
            out.append(f"| {name} | {ld[0]:.1f} / {ld[-1]:.1f} |" + " – |" * 16 +
                       f" {s.get('send_errors')} of {r['frames']} ({', '.join(f'{k} {v}' for k, v in s.get('errors_by_kind', {}).items())}) | {a2c:.2f} |")
            continue
        o, o10, iv = r["onset_to_moving_packet_ms"], r["onset_to_0.10_ms"], r["interval_ms"]
        oa = r.get("onset_to_any_weight_ms", {"p50": float("nan"), "p95": float("nan")})
        out.append(f"| {name} | {ld[0]:.1f} / {ld[-1]:.1f} | {o['p50']:.0f} | {o['p95']:.0f} | {o['max']:.0f} | "
                   f"{o['n']} | {o['never_moved']} | {o['skipped_not_at_rest']} | {o10['p50']:.0f} | {o10['p95']:.0f} | "
                   f"{oa['p50']:.0f} | {oa['p95']:.0f} | "
                   f"{iv['p50']:.1f} | {iv['p95']:.1f} | {iv['p99']:.1f} | {iv['max']:.1f} | {r['packets_per_s']:.1f} | "
                   f"{r['idle_packets']} ({r['idle_packets_at_rest']}) | {s.get('send_errors')} | {a2c:.2f} |")
    return "\n".join(out) + "\n"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="a tracks bank (nsa corpus make OUT --motion tracks; nsa train)")
    ap.add_argument("--seconds", type=float, default=60.0, help="stream length")
    ap.add_argument("--hogs", type=int, nargs="+", default=[0, 2], help="competing processes per run")
    ap.add_argument("--no-closed", action="store_true", help="skip the closed-port run")
    ap.add_argument("--name", default="bench_stream", help="JSON name under out/bench/")
    ap.add_argument("--md", help="write the table as Markdown here")
    ap.add_argument("--json", help="also write the JSON here")
    args = ap.parse_args(argv)
    print(f"[seed] bench_stream: {SEED}")
    from nsa.hmm.bank import Bank
    from nsa.io.audio import save_audio

    bank = Bank.load(args.model)
    sig, placed = make_stream(args.seconds, bank.sr, int(bank.fps))
    onsets = audible_onsets(sig, bank.sr, int(bank.fps), placed, bank=bank)
    runs: dict[str, Any] = {}
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="nsa-bench-stream-") as d:
        tmp = Path(d)
        wav = save_audio(tmp / "stream.wav", sig, bank.sr)
        plan = [(h, False) for h in args.hogs] + ([] if args.no_closed else [(0, True)])
        for h, closed in plan:
            name = ("idle" if h == 0 else f"+{h} hogs") + (", closed port" if closed else "")
            r = live_run(args.model, wav, onsets, bank.sr, args.seconds, h, tmp, closed)
            runs[name] = r
            row: dict[str, Any] = {"run": name, "load_start": r["loadavg_1min"][0], "load_end": r["loadavg_1min"][1],
                                   "a2c_p95_ms": r["arrival_to_command"]["p95_ms"],
                                   "send_errors": (r["stream_stats"] or {}).get("send_errors")}
            if not closed:
                o, iv = r["onset_to_moving_packet_ms"], r["interval_ms"]
                row.update({"onset_p50_ms": o["p50"], "onset_p95_ms": o["p95"], "onset_max_ms": o["max"],
                            "any_weight_p95_ms": r["onset_to_any_weight_ms"]["p95"],
                            "onset_n": o["n"], "interval_p50_ms": iv["p50"], "interval_p99_ms": iv["p99"],
                            "interval_max_ms": iv["max"], "idle_packets": r["idle_packets"],
                            "idle_at_rest": r["idle_packets_at_rest"], "in_order": r["frames_in_order"]})
            rows.append(row)
    obj = report(args.name, rows, {"model": args.model, "stream_s": args.seconds, "sounds": len(onsets),
                                   "placed": [p.__dict__ for p in placed], "runs": runs})
    write_outputs(obj, "bench_stream.py", argv if argv is not None else sys.argv[1:], md=args.md,
                  json_path=args.json, to_markdown=to_markdown)
    return obj


if __name__ == "__main__":
    main()
