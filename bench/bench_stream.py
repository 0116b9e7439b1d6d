"""Latency where a game engine or a VTuber app meets nsa: sound onset in the input -> the first
Live Link Face UDP packet (or VMC OSC bundle) whose jaw or smile moves, for `nsa live --input-file
... --realtime --backend mock --model TRACKS_BANK --live-link-udp 127.0.0.1:PORT` (and `--vmc-udp`);
idle and with two CPU hogs, both streams in one run of this script so they compare as ratios.

    python bench/bench_stream.py [--model default-tracks] [--seconds 60] [--hogs 0 2] [--sinks live_link vmc] [--md FILE]

`nsa live` runs in a child process under bench/_live_probe.py, which time-stamps every audio
block fed into the ring (CLOCK_MONOTONIC); this process receives every packet on a localhost UDP
socket (a receiver thread at SCHED_FIFO where the OS allows it, standing in for the engine),
time-stamps it on the same clock and decodes it (``nsa.live.stream.decode_packet``; VMC:
``nsa.live.stream_vmc.decode_bundle``, python-osc's parser). The stream is bench_latency's (unseen
voices P09/P10: laughs, cries, sneezes, yawns, babble between, over a noise floor); onsets are
bench_latency.audible_onsets with the tracks bank's own features. Per load, the Live Link run
first, then the VMC run (names vrm0), on the same stream.

- onset -> jaw rising (both sinks, the ratio's measure; pre-registered 05:57 UTC, G_vmc.md): from
  the feed time of the block holding a sound's audible onset to the arrival of the first packet in
  which a jaw weight rises >= 0.05 above the last packet before the onset: Live Link JawOpen; VMC
  one of the open-mouth visemes A, O, E (their sum is jawOpen); sounds whose jaw weights moved
  >= 0.05 in the 0.3 s before are left out and counted;
- onset -> moving packet (Live Link): jawOpen, mouthSmileLeft or mouthSmileRight differs by >= 0.05
  (and >= 0.10) from the last packet before the onset, sounds not at rest left out, as above;
- onset -> any weight moving (added after the first run of session 24, whose p95 came from a yawn
  and a cry whose first motion is not the jaw or a smile): the same with every weight sent;
- packet interval at the receiver (the model's 60 fps is 16.7 ms), packets per second, bytes per
  datagram; packets before the first onset (the rest pose, not nothing);
- encode cost per frame: each encoder alone, in this process, over 2000 frames of the bank's
  channels (median and p95 µs);
- a closed-port run (Live Link): the frame loop's arrival_to_command p95 and the counted send
  errors against the open-port idle run (the stream must not slow the head).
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

from nsa.live.stream import LiveLinkEncoder, PacketReceiver, closed_udp_port, decode_packet  # noqa: E402

SEED = 0
MOVES = (0.05, 0.10)
WATCH = ("JawOpen", "MouthSmileLeft", "MouthSmileRight")
JAW = {"live_link": ("JawOpen",), "vmc": ("A", "O", "E")}   # VMC vrm0: the open-mouth visemes
FLAGS = {"live_link": "--live-link-udp", "vmc": "--vmc-udp"}
ENCODE_FRAMES = 2000
RECEIVER_PRIORITY = 50
PY = sys.executable


def live_run(model: str, wav: Path, onsets: list[tuple[str, float, float]], sr: int, seconds: float,
             hogs: int, tmp: Path, closed: bool = False, sink: str = "live_link") -> dict[str, Any]:
    tag = f"{sink}_{hogs}{'_closed' if closed else ''}"
    stamps_path, stats_path = tmp / f"stamps_{tag}.json", tmp / f"stats_{tag}.json"
    with CpuHogs(hogs) as hog:
        with PacketReceiver(realtime=RECEIVER_PRIORITY) as rx:
            port = closed_udp_port() if closed else rx.port
            cmd = [PY, str(ROOT / "bench" / "_live_probe.py"), str(stamps_path), "-q", "live", "--input-file",
                   str(wav), "--realtime", "--backend", "mock", "--model", model,
                   FLAGS[sink], f"127.0.0.1:{port}", "--stats", str(stats_path),
                   # onset latency is measured from the rest pose: idle blinks would count as motion
                   "--stream-rest", "zero"]
            t0 = time.monotonic()
            p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=seconds + 600)
            wall = time.monotonic() - t0
    stats = read_stats(stats_path, f"nsa live (exit {p.returncode})", p.stderr)
    stamps = json.loads(stamps_path.read_text())
    out: dict[str, Any] = {"sink": sink, "hogs": hogs, "closed_port": closed, "exit": p.returncode, "wall_s": wall,
                           "loadavg_1min": hog.load, "receiver_realtime": rx.realtime_granted,
                           "stream_stats": stats["stats"].get("stream"),
                           "arrival_to_command": stats["stats"]["latency"]["arrival_to_command"],
                           "frame": stats["stats"]["latency"]["frame"], "frames": stats["frames"],
                           "events": len(stats["events"]), "stop_reason": stats["stop_reason"]}
    if not closed:
        out.update(analyse(rx.packets, stamps, onsets, sr, sink))
    return out


def _decoded(packets: list[tuple[float, bytes]], sink: str) -> tuple[np.ndarray, list[str], np.ndarray]:
    """(order key per packet: frame time or /VMC/Ext/T, value names, values (n, names))."""
    if sink == "vmc":
        from nsa.live.stream_vmc import decode_bundle

        dec = [decode_bundle(d) for _, d in packets]
        order = np.array([d["t"] for d in dec])
    else:
        dec = [decode_packet(d) for _, d in packets]
        order = np.array([d["frame"] + d["sub_frame"] for d in dec])  # time of day, in frames
    names = list(dec[0]["values"]) if dec else []
    return order, names, np.array([[d["values"][n] for n in names] for d in dec]).reshape(len(dec), len(names))


def _first_move(t: np.ndarray, v: np.ndarray, t_on: float, thr: float, rise: bool = False) -> float | None:
    """ms from ``t_on`` to the first packet after it whose columns ``v`` moved (``rise``: rose)
    by ``thr`` from the last packet before it; None if none did."""
    before = np.flatnonzero(t <= t_on)
    after = np.flatnonzero(t > t_on)
    d = v[after] - v[before[-1]]
    hit = np.flatnonzero((d if rise else np.abs(d)).max(axis=1, initial=-np.inf) >= thr)
    return 1e3 * (t[after[hit[0]]] - t_on) if len(hit) else None


def _was_moving(t: np.ndarray, v: np.ndarray, t_on: float) -> bool:
    ref = v[np.flatnonzero(t <= t_on)[-1]]
    win = (t > t_on - 0.3) & (t <= t_on)
    return bool(np.abs(v[win] - ref).max(initial=0.0) >= MOVES[0])


def _summary(ms: list[float | None], skipped: int) -> dict[str, Any]:
    got = [m for m in ms if m is not None]
    return {"p50": _pct(got, 50), "p95": _pct(got, 95), "max": max(got, default=float("nan")), "n": len(got),
            "never_moved": sum(m is None for m in ms), "skipped_not_at_rest": skipped}


def analyse(packets: list[tuple[float, bytes]], stamps: dict[str, Any], onsets: list[tuple[str, float, float]],
            sr: int, sink: str = "live_link") -> dict[str, Any]:
    blocks = np.array([b for b in stamps["blocks"] if b[1] >= 0], dtype=float).reshape(-1, 2)
    t = np.array([a for a, _ in packets])
    order, names, every = _decoded(packets, sink)
    jaw = every[:, [names.index(n) for n in JAW[sink]]]
    watch = every[:, [names.index(n) for n in WATCH]] if sink == "live_link" else None
    iv = np.diff(t) * 1e3
    first_on = None
    rows: list[dict[str, Any]] = []
    skipped = {"watch": 0, "jaw": 0}
    for label, sound_s, audible_s in onsets:
        k = int(np.searchsorted(blocks[:, 1], int(audible_s * sr), side="right"))
        if k >= len(blocks):
            continue
        t_on = blocks[k, 0]
        first_on = t_on if first_on is None else first_on
        if not np.any(t <= t_on):
            continue
        row: dict[str, Any] = {"label": label, "sound_onset_s": sound_s, "audible_onset_s": audible_s}
        if _was_moving(t, jaw, t_on):
            skipped["jaw"] += 1
            row["jaw_rise_ms"] = "not at rest"
        else:
            row["jaw_rise_ms"] = _first_move(t, jaw, t_on, MOVES[0], rise=True)
        row["any_ms_0.05"] = _first_move(t, every, t_on, MOVES[0])
        if watch is not None:
            if _was_moving(t, watch, t_on):
                skipped["watch"] += 1
                row["watch"] = "not at rest"
            else:
                for thr in MOVES:
                    row[f"ms_{thr:g}"] = _first_move(t, watch, t_on, thr)
        rows.append(row)
    idle = np.flatnonzero(t < first_on) if first_on is not None else np.arange(len(t))
    out: dict[str, Any] = {
        "packets": int(len(t)), "frames_in_order": bool(np.all(np.diff(order) > 0)),
        "interval_ms": {"p50": _pct(iv, 50), "p95": _pct(iv, 95), "p99": _pct(iv, 99),
                        "max": float(iv.max()) if len(iv) else float("nan")},
        "packets_per_s": float((len(t) - 1) / (t[-1] - t[0])) if len(t) > 1 else float("nan"),
        "bytes_per_packet": float(np.median([len(d) for _, d in packets])) if packets else float("nan"),
        "idle_packets": int(len(idle)), "idle_packets_at_rest": int(np.sum(np.abs(every[idle]).max(axis=1) == 0.0)),
        "onset_to_jaw_rise_ms": _summary([r["jaw_rise_ms"] for r in rows if r["jaw_rise_ms"] != "not at rest"],
                                         skipped["jaw"]),
        "onset_to_any_weight_ms": _summary([r["any_ms_0.05"] for r in rows], 0),
        "onsets": rows}
    if watch is not None:
        kept = [r for r in rows if "watch" not in r]
        out["onset_to_moving_packet_ms"] = _summary([r["ms_0.05"] for r in kept], skipped["watch"])
        out["onset_to_0.10_ms"] = _summary([r["ms_0.1"] for r in kept], skipped["watch"])
    return out


def encode_cost(channels: Sequence[str], fps: float, n: int = ENCODE_FRAMES) -> dict[str, Any]:
    """Each encoder alone on the same ``n`` frames of weights (µs per frame, median / p95)."""
    from nsa.live.stream_vmc import VmcEncoder

    frames = np.random.default_rng(SEED).uniform(0.0, 1.0, (n, len(channels)))
    out: dict[str, Any] = {}
    for sink, enc in (("live_link", LiveLinkEncoder(channels, fps)), ("vmc", VmcEncoder(channels, "vrm0")),
                      ("vmc_arkit", VmcEncoder(channels, "arkit"))):
        us = []
        for f in frames:
            t0 = time.perf_counter()
            enc.encode(f)
            us.append((time.perf_counter() - t0) * 1e6)
        out[sink] = {"p50_us": _pct(us, 50), "p95_us": _pct(us, 95), "frames": n}
    out["vmc_over_live_link_p50"] = out["vmc"]["p50_us"] / out["live_link"]["p50_us"]
    out["vmc_arkit_over_live_link_p50"] = out["vmc_arkit"]["p50_us"] / out["live_link"]["p50_us"]
    return out


def ratios(runs: dict[str, Any], hogs: Sequence[int]) -> list[dict[str, Any]]:
    """VMC / Live Link per load, from the two runs on the same stream."""
    out = []
    for h in hogs:
        ll, vmc = runs.get(_name("live_link", h)), runs.get(_name("vmc", h))
        if ll is None or vmc is None:
            continue
        row: dict[str, Any] = {"hogs": h}
        for key, get in (("packets_per_s", lambda r: r["packets_per_s"]),
                         ("bytes_per_packet", lambda r: r["bytes_per_packet"]),
                         ("jaw_rise_p50", lambda r: r["onset_to_jaw_rise_ms"]["p50"]),
                         ("jaw_rise_p95", lambda r: r["onset_to_jaw_rise_ms"]["p95"]),
                         ("a2c_p95", lambda r: r["arrival_to_command"]["p95_ms"])):
            row[key] = get(vmc) / get(ll)
        # the same sounds in both runs: VMC minus Live Link, sound by sound (added after the first run)
        d = [v["jaw_rise_ms"] - w["jaw_rise_ms"] for v, w in zip(vmc["onsets"], ll["onsets"])
             if isinstance(v["jaw_rise_ms"], float) and isinstance(w["jaw_rise_ms"], float)]
        row["jaw_rise_paired_ms"] = {"median": _pct(d, 50), "min": min(d, default=float("nan")),
                                     "max": max(d, default=float("nan")), "n": len(d)}
        out.append(row)
    return out


def _name(sink: str, hogs: int, closed: bool = False) -> str:
    return f"{'Live Link' if sink == 'live_link' else 'VMC'} {'idle' if hogs == 0 else f'+{hogs} hogs'}" + \
        (", closed port" if closed else "")


def to_markdown(obj: dict[str, Any], command: str) -> str:
    m = obj["machine"]
    out = ["# Latency at the engine / avatar app: Live Link Face UDP and VMC", "", f"Command: `{command}`", "",
           f"Machine: {m['cores']} cores, Python {m['python']}, {m['when']}; shared with other engineers' jobs. "
           f"Model: {obj['model']}. Stream: {obj['stream_s']:.0f} s, {obj['sounds']} non-speech sounds "
           "(unseen voices). `+2 hogs`: two CPU-bound processes started by the benchmark.", "",
           "| run | load (1-min, start/end) | onset->jaw rise 0.05 p50 (ms) | p95 | max | n | never | not at rest | "
           "jaw/smile moving 0.05 p50 | p95 | any weight 0.05 p50 | p95 | packet interval p50 (ms) | p99 | max | "
           "packets/s | bytes/packet | idle packets (at rest) | send errors | frame loop arrival->command p95 (ms) |",
           "| --- |" + " --- |" * 19]
    f = lambda x: "–" if x is None else f"{x:.0f}"  # noqa: E731
    for name, r in obj["runs"].items():
        ld, s = r["loadavg_1min"], r["stream_stats"] or {}
        a2c = r["arrival_to_command"]["p95_ms"]
        if r["closed_port"]:
            errs = ", ".join(f"{k} {v}" for k, v in s.get("errors_by_kind", {}).items())
            out.append(f"| {name} | {ld[0]:.1f} / {ld[-1]:.1f} |" + " – |" * 16 +
                       f" {s.get('send_errors')} of {r['frames']} ({errs}) | {a2c:.2f} |")
            continue
        j, oa, iv = r["onset_to_jaw_rise_ms"], r["onset_to_any_weight_ms"], r["interval_ms"]
        o = r.get("onset_to_moving_packet_ms")
        out.append(f"| {name} | {ld[0]:.1f} / {ld[-1]:.1f} | {f(j['p50'])} | {f(j['p95'])} | {f(j['max'])} | "
                   f"{j['n']} | {j['never_moved']} | {j['skipped_not_at_rest']} | "
                   f"{f(o['p50']) if o else '–'} | {f(o['p95']) if o else '–'} | {f(oa['p50'])} | {f(oa['p95'])} | "
                   f"{iv['p50']:.1f} | {iv['p99']:.1f} | {iv['max']:.1f} | {r['packets_per_s']:.1f} | "
                   f"{r['bytes_per_packet']:.0f} | {r['idle_packets']} ({r['idle_packets_at_rest']}) | "
                   f"{s.get('send_errors')} | {a2c:.2f} |")
    e = obj.get("encode_cost")
    if e:
        out += ["", f"Encode cost per frame (each encoder alone, {e['live_link']['frames']} frames of the bank's "
                "channels, in the bench's process): Live Link "
                f"{e['live_link']['p50_us']:.1f} µs median ({e['live_link']['p95_us']:.1f} p95), VMC vrm0 "
                f"{e['vmc']['p50_us']:.1f} µs ({e['vmc']['p95_us']:.1f}): VMC / Live Link {e['vmc_over_live_link_p50']:.1f}x"
                + (f"; VMC arkit {e['vmc_arkit']['p50_us']:.1f} µs ({e['vmc_arkit']['p95_us']:.1f}), "
                   f"{e['vmc_arkit_over_live_link_p50']:.1f}x." if "vmc_arkit" in e else ".")]
    if obj.get("ratios"):
        out += ["", "| VMC / Live Link, same stream | packets/s | bytes/packet | onset->jaw rise p50 | p95 | "
                "arrival->command p95 | jaw rise VMC - Live Link, sound by sound: median (min..max) ms |",
                "| --- |" + " --- |" * 6]
        for r in obj["ratios"]:
            load, pd = "idle" if r["hogs"] == 0 else f"+{r['hogs']} hogs", r["jaw_rise_paired_ms"]
            out.append(f"| {load} | {r['packets_per_s']:.3f} | "
                       f"{r['bytes_per_packet']:.2f} | {r['jaw_rise_p50']:.2f} | {r['jaw_rise_p95']:.2f} | "
                       f"{r['a2c_p95']:.2f} | {pd['median']:.1f} ({pd['min']:.0f}..{pd['max']:.0f}), n {pd['n']} |")
    return "\n".join(out) + "\n"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="default-tracks",
                    help="a tracks bank (default: default-tracks; or nsa corpus make OUT --motion tracks; nsa train)")
    ap.add_argument("--seconds", type=float, default=60.0, help="stream length")
    ap.add_argument("--hogs", type=int, nargs="+", default=[0, 2], help="competing processes per run")
    ap.add_argument("--sinks", nargs="+", choices=sorted(FLAGS), default=["live_link", "vmc"],
                    help="the streams, each its own run per load, in this order")
    ap.add_argument("--no-closed", action="store_true", help="skip the closed-port run")
    ap.add_argument("--name", default="bench_stream", help="JSON name under out/bench/")
    ap.add_argument("--md", help="write the table as Markdown here")
    ap.add_argument("--json", help="also write the JSON here")
    args = ap.parse_args(argv)
    print(f"[seed] bench_stream: {SEED}")
    from nsa.hmm.train import resolve_bank
    from nsa.io.audio import save_audio

    bank = resolve_bank(args.model)
    sig, placed = make_stream(args.seconds, bank.sr, int(bank.fps))
    onsets = audible_onsets(sig, bank.sr, int(bank.fps), placed, bank=bank)
    runs: dict[str, Any] = {}
    rows: list[dict[str, Any]] = []
    cost = encode_cost(bank.preprocessor.channels_, bank.fps) if len(args.sinks) > 1 else None
    with tempfile.TemporaryDirectory(prefix="nsa-bench-stream-") as d:
        tmp = Path(d)
        wav = save_audio(tmp / "stream.wav", sig, bank.sr)
        plan = [(sink, h, False) for h in args.hogs for sink in args.sinks] + \
            ([] if args.no_closed or "live_link" not in args.sinks else [("live_link", 0, True)])
        for sink, h, closed in plan:
            name = _name(sink, h, closed)
            r = live_run(args.model, wav, onsets, bank.sr, args.seconds, h, tmp, closed, sink)
            runs[name] = r
            row: dict[str, Any] = {"run": name, "load_start": r["loadavg_1min"][0], "load_end": r["loadavg_1min"][1],
                                   "a2c_p95_ms": r["arrival_to_command"]["p95_ms"],
                                   "send_errors": (r["stream_stats"] or {}).get("send_errors")}
            if not closed:
                j, iv = r["onset_to_jaw_rise_ms"], r["interval_ms"]
                row.update({"jaw_rise_p50_ms": j["p50"], "jaw_rise_p95_ms": j["p95"], "jaw_rise_n": j["n"],
                            "any_weight_p95_ms": r["onset_to_any_weight_ms"]["p95"],
                            "packets_per_s": r["packets_per_s"], "bytes": r["bytes_per_packet"],
                            "interval_p50_ms": iv["p50"], "interval_p99_ms": iv["p99"],
                            "interval_max_ms": iv["max"], "idle_packets": r["idle_packets"],
                            "idle_at_rest": r["idle_packets_at_rest"], "in_order": r["frames_in_order"]})
            rows.append(row)
    obj = report(args.name, rows, {"model": args.model, "stream_s": args.seconds, "sounds": len(onsets),
                                   "placed": [p.__dict__ for p in placed], "runs": runs, "encode_cost": cost,
                                   "ratios": ratios(runs, args.hogs)})
    write_outputs(obj, "bench_stream.py", argv if argv is not None else sys.argv[1:], md=args.md,
                  json_path=args.json, to_markdown=to_markdown)
    return obj


if __name__ == "__main__":
    main()
