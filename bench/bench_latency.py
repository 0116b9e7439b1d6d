"""Latency where the user meets it: audio onset -> first visible motion at the servo bus, and
the bus cadence, for `nsa live --input-file ... --realtime --backend dynamixel` driving the
simulated Protocol 2.0 chain on a pseudo-terminal; plus the offline start-up and speed numbers
(`nsa --help`, `nsa synth` of a 30 s clip, the exact avhmm on a capture where one state holds
half the frames).

    python bench/bench_latency.py [--quick] [--seconds 60] [--only live offline] [--md FILE]

Live: the benchmark serves the rig's chain on a pty in this process and time-stamps every
instruction packet as it arrives (CLOCK_MONOTONIC); `nsa live` runs in a child process under
bench/_live_probe.py, which time-stamps every audio block fed into the ring on the same clock.
The stream is unseen-voice laughs, sneezes, cries and yawns with speech-like babble between,
over a noise floor (nsa.live.streams.mixed_stream). Each run is repeated with two CPU-bound
processes (started and stopped by this benchmark) competing for the 2 cores.

- onset -> first motion: from the feed time of the block holding a sound's onset
  (``Placed.start_s``) to the first goal SYNC_WRITE that moves any mouth or brow servo 0.02 rad
  (or 0.05 rad) away from the pose written last before the onset; sounds that start while the
  face is still moving from the previous one are left out (counted);
- goal-write interval: between consecutive goal-position SYNC_WRITEs at the bus;
- start-up: first bus packet and first goal write against the first audio block;
- every goal-write interval over 25 ms attributed (``attribute_gaps``): the output process's
  tick trace (nsa.live.cycle_trace, via NSA_OUTPUT_TRACE) joined with the rig's packet and reply
  time stamps, one SCHED_FIFO floor probe per CPU and a scan of the machine's other real-time
  threads. The rig serves at SCHED_FIFO 50, above the output process. ``--keep DIR`` keeps the
  raw files.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import os
import statistics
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

from robot.config import load_rig  # noqa: E402
from robot.dynamixel.tables import model_spec  # noqa: E402
from robot.dynamixel.units import ServoUnits  # noqa: E402
from robot.simulated.chain import SimChain  # noqa: E402
from robot.simulated.protocol import INSTRUCTION_NAMES, SYNC_WRITE, PacketParser  # noqa: E402

SEED = 0
UNSEEN = (8, 9)          # P09, P10: voices the default bank never heard
GOAL_POSITION = 116      # X-series Goal Position (robot/dynamixel/tables.py)
VISIBLE_RAD = (0.02, 0.05)
FACE_PARTS = ("jaw", "lip", "corner", "brow")   # mouth and brow servos (config/rig.toml names)
LONG_MS = 25.0           # goal-write intervals attributed one by one
RIG_PRIORITY = 50        # robot.simulated.pty.PRIORITY: the rig above everything it measures
PY = sys.executable


class LoggedChain(SimChain):
    """The simulated chain with every instruction packet time-stamped on arrival (monotonic)."""

    def __init__(self, *a: Any, **k: Any):
        super().__init__(*a, **k)
        self.log: list[tuple[float, int, bytes]] = []
        self._log_parser = PacketParser()

    def process(self, data: bytes, host_baud: int | None = None) -> list[tuple[float, bytes]]:
        t = time.monotonic()
        for pkt in self._log_parser.feed(data):
            self.log.append((t, pkt.instruction, bytes(pkt.params) if pkt.instruction == SYNC_WRITE else b""))
        return super().process(data, host_baud)


class _RealtimeHere:
    """This thread at SCHED_FIFO (reset on fork: the processes it starts run normally) while the
    pty server runs in it: a normal-priority thread descheduled while it holds the interpreter
    lock would hold up the server (the rig) behind the competing processes."""

    def __enter__(self) -> bool:
        self.before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(RIG_PRIORITY))
            return True
        except (AttributeError, OSError):
            return False

    def __exit__(self, *exc: object) -> None:
        os.sched_setscheduler(0, self.before[0], os.sched_param(self.before[1]))


def _goal_writes(chain: LoggedChain, rig: Any) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(times (n,), goal angles (n, servos) rad, servo names) of the goal-position SYNC_WRITEs."""
    units = {s.id: (j, ServoUnits.for_servo(s, model_spec(s.model))) for j, s in enumerate(rig.servos)}
    times, goals = [], []
    last = np.array([s.neutral for s in rig.servos], dtype=float)
    for t, ins, p in chain.log:
        if ins != SYNC_WRITE or len(p) < 4 or int.from_bytes(p[0:2], "little") != GOAL_POSITION:
            continue
        size = int.from_bytes(p[2:4], "little")
        q = last.copy()
        for k in range(4, len(p) - size + 1, size + 1):
            j, u = units[p[k]]
            q[j] = u.to_rad(int.from_bytes(p[k + 1:k + 1 + size], "little", signed=True))
        times.append(t)
        goals.append(q)
        last = q
    return np.asarray(times), np.asarray(goals).reshape(-1, len(rig.servos)), [s.name for s in rig.servos]


def _pct(x: Sequence[float], q: float) -> float:
    return float(np.percentile(np.asarray(x, dtype=float), q)) if len(x) else float("nan")


def make_stream(seconds: float, sr: int, fps: int) -> tuple[np.ndarray, list[Any]]:
    from nsa.corpus.make import TakeSpec, generate_take
    from nsa.live.streams import mixed_stream
    from nsa.markers import ACTIONS

    clips = [(a, generate_take(TakeSpec(p, a, k, SEED, fps, sr, 0.0, 0.0))[0])
             for p in UNSEEN for a in ACTIONS for k in range(2)]
    return mixed_stream(clips, sr, np.random.default_rng(SEED), total_s=seconds, speech_fraction=0.2)


def audible_onsets(sig: np.ndarray, sr: int, fps: int, placed: list[Any], bank: Any = None
                   ) -> list[tuple[str, float, float]]:
    """(label, sound onset s, audible onset s) per non-speech sound: the audible onset is the
    first frame of the run above the live detector's threshold (config/live.toml [detect]) that
    starts an event, found offline on the stream; the earliest moment a level detector at that
    threshold can know of the sound. Sounds no event starts within are left out. ``bank``: the
    one live runs (default: the default bank)."""
    from nsa.live.config import LiveConfig
    from nsa.live.events import EventDetector, clip_events

    if bank is None:
        from nsa.hmm.train import default_bank

        bank = default_bank()
    # the live path's own features (the bank's) and detector settings
    A = bank.audio_features(sig)
    events = clip_events(sig, sr, fps, A, bank.features, EventDetector(fps=fps, **LiveConfig.load().detect))
    starts = np.array([ev.onset for ev in events], dtype=float) / fps
    out = []
    for pl in placed:
        if pl.label == "speech":
            continue
        hit = starts[(starts > pl.start_s - 1.0) & (starts < pl.end_s)]
        if len(hit):
            out.append((pl.label, pl.start_s, float(hit[0])))
    return out


def live_run(rig: Any, wav: Path, placed: list[Any], sr: int, seconds: float, hogs: int,
             tmp: Path, extra_args: Sequence[str] = ()) -> dict[str, Any]:
    """One `nsa live` session against the pty chain; every packet and audio block time-stamped."""
    from robot.simulated.pty import PtyChain

    from nsa.live.output_process import TRACE_ENV

    chain = LoggedChain.from_rig(rig)
    stamps_path, stats_path = tmp / f"stamps_{hogs}.json", tmp / f"stats_{hogs}.json"
    trace_path = tmp / f"trace_{hogs}.npz"
    with CpuHogs(hogs) as hog:
        cpus = sorted(os.sched_getaffinity(0))
        floor_paths = [tmp / f"floor_{hogs}_cpu{k}.json" for k in cpus]
        floors = [subprocess.Popen([PY, str(ROOT / "bench" / "_live_probe.py"), "--floor", str(fp), "--cpu", str(k)])
                  for k, fp in zip(cpus, floor_paths)]
        rt_path = tmp / f"rt_{hogs}.json"
        floors.append(subprocess.Popen([PY, str(ROOT / "bench" / "_live_probe.py"), "--rt-scan", str(rt_path)]))
        ours = {os.getpid(), *(f.pid for f in floors), *hog.pids}
        # The pty server stands in for servo hardware: no collector pause may delay its time stamps.
        gc.collect()
        gc.disable()
        steal0 = _steal_s()
        try:
            with PtyChain(chain, realtime=True, log_replies=True) as pty, _RealtimeHere() as main_rt:
                t_launch = time.monotonic()
                cmd = [PY, str(ROOT / "bench" / "_live_probe.py"), str(stamps_path), "-q", "live",
                       "--input-file", str(wav), "--realtime", "--backend", "dynamixel", "--port", pty.path,
                       "--stats", str(stats_path), *extra_args]
                p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=seconds + 300,
                                   env={**os.environ, TRACE_ENV: str(trace_path)})
                t_end = time.monotonic()
                replies = list(pty.replies or [])
                rig_rt = pty.realtime_granted and main_rt
        finally:
            gc.enable()
            for f in floors:
                f.terminate()
                f.wait()
    stats = read_stats(stats_path, f"nsa live (exit {p.returncode})", p.stderr)
    stamps = json.loads(stamps_path.read_text())
    out = analyse(chain, rig, stamps, stats, placed, sr)
    fl = _merge_floors([json.loads(fp.read_text()) for fp in floor_paths])
    out["machine_floor"] = machine_floor(fl, out["interval_ms"]["gaps_over_20ms"])
    trace = np.load(trace_path) if trace_path.is_file() else None
    np.save(tmp / f"bus_goal_writes_{hogs}.npy", _goal_writes(chain, rig)[0])   # for --keep
    blocks = [b[0] for b in stamps["blocks"] if b[1] >= 0]
    window = (blocks[0], blocks[-1]) if blocks else (-np.inf, np.inf)
    out["attribution"] = attribute_gaps(chain, rig, trace, fl, replies, (stats["stats"].get("output") or {}), window)
    others = other_realtime(json.loads(rt_path.read_text()), ours, str(tmp)) if rt_path.is_file() else []
    out["other_realtime"] = {"tasks": sorted({o["cmdline"] for o in others}), "busy_samples": len(others)}
    for row in out["attribution"].get("rows", []):
        busy = [o for o in others if o["t0"] - 0.05 <= row["at_monotonic_s"] <= o["t1"] + 0.05]
        if busy and "scheduling delay" in row["cause"]:
            row["other_realtime"] = busy
            row["cause"] += " (another real-time process ran)"
    out["machine"] = {"loadavg_1min": hog.load, "steal_s": _steal_s() - steal0}
    return out | {"chain_realtime_priority": rig_rt,
        "hogs": hogs, "wall_s": t_end - t_launch, "exit": p.returncode,
        "stderr_tail": p.stderr[-600:] if p.returncode else "", "process_start_after_launch_s": stamps["process_start"] - t_launch}


def analyse(chain: LoggedChain, rig: Any, stamps: dict[str, Any], stats: dict[str, Any],
            placed: list[Any], sr: int) -> dict[str, Any]:
    blocks = np.array([b for b in stamps["blocks"] if b[1] >= 0], dtype=float).reshape(-1, 2)
    t_goal, q, names = _goal_writes(chain, rig)
    face = np.array([any(part in n for part in FACE_PARTS) for n in names])
    first_audio = float(blocks[0, 0]) if len(blocks) else float("nan")
    # the show: from the first audio block fed to the last (connecting and the safe stop are
    # outside it; their intervals are in interval_ms_all)
    show = (t_goal >= first_audio) & (t_goal <= float(blocks[-1, 0])) if len(blocks) else t_goal > 0
    iv_all = np.diff(t_goal) * 1e3
    iv = iv_all[show[1:] & show[:-1]]
    gap_at = t_goal[:-1][show[1:] & show[:-1]]
    first_packet = chain.log[0][0] if chain.log else float("nan")
    out: dict[str, Any] = {
        "goal_writes": int(len(t_goal)), "audio_blocks": int(len(blocks)),
        "interval_ms": {"p50": _pct(iv, 50), "p95": _pct(iv, 95), "p99": _pct(iv, 99),
                        "max": float(iv.max()) if len(iv) else float("nan"),
                        "over_20ms": float(np.mean(iv > 20)) if len(iv) else float("nan"),
                        "over_25ms": float(np.mean(iv > 25)) if len(iv) else float("nan"),
                        "under_1p5ms": float(np.mean(iv < 1.5)) if len(iv) else float("nan"),
                        # the longest gaps at the bus: when (monotonic s, the output's clock) and how long
                        "longest": [{"at_monotonic_s": float(gap_at[i]), "ms": float(iv[i])}
                                    for i in np.argsort(iv)[::-1][:8]] if len(iv) else [],
                        "gaps_over_20ms": [(float(gap_at[i]), float(iv[i])) for i in np.flatnonzero(iv > 20)],
                        "window": "first to last audio block"},
        "interval_ms_all": {"p99": _pct(iv_all, 99), "max": float(iv_all.max()) if len(iv_all) else float("nan"),
                            "n": int(len(iv_all)), "window": "every goal write, connect and stop included"},
        "startup": {"first_packet_after_first_audio_ms": 1e3 * (first_packet - first_audio),
                    "first_goal_after_first_audio_ms": 1e3 * (t_goal[0] - first_audio) if len(t_goal) else None,
                    "packets": {INSTRUCTION_NAMES.get(i, str(i)): sum(1 for _, j, _ in chain.log if j == i)
                                for i in sorted({j for _, j, _ in chain.log})}},
        "stats_json": {"arrival_to_command": stats["stats"]["latency"]["arrival_to_command"],
                       "output": stats["stats"].get("output"),
                       "timer": stats["stats"].get("timer"), "events": len(stats["events"]),
                       "stop_reason": stats["stop_reason"],
                       # (each event without its per-revision classifier trace: ~6 KB an event, no latency in it)
                       "event_list": [{k: v for k, v in e.items() if k != "choices"} for e in stats["events"]]},
    }
    onsets: list[dict[str, Any]] = []
    skipped = 0
    for label, sound_s, audible_s in placed:
        k = int(np.searchsorted(blocks[:, 1], int(audible_s * sr), side="right"))   # first block ending after it
        if k >= len(blocks):
            continue
        t_on = blocks[k, 0]
        before = np.flatnonzero(t_goal <= t_on)
        if not len(before):
            continue
        ref = q[before[-1]]
        # at rest: no mouth/brow servo moved 0.02 rad in the 0.3 s before the onset
        win = (t_goal > t_on - 0.3) & (t_goal <= t_on)
        if np.abs(q[win][:, face] - ref[face]).max(initial=0.0) >= VISIBLE_RAD[0]:
            skipped += 1
            continue
        row: dict[str, Any] = {"label": label, "sound_onset_s": sound_s, "audible_onset_s": audible_s}
        after = np.flatnonzero(t_goal > t_on)
        dev = np.abs(q[after][:, face] - ref[face]).max(axis=1)
        for thr in VISIBLE_RAD:
            hit = np.flatnonzero(dev >= thr)
            row[f"ms_{thr:g}"] = 1e3 * (t_goal[after[hit[0]]] - t_on) if len(hit) else None
        jaw = names.index("jaw")
        hit = np.flatnonzero(np.abs(q[after, jaw] - ref[jaw]) >= VISIBLE_RAD[0])
        row["jaw_ms_0.02"] = 1e3 * (t_goal[after[hit[0]]] - t_on) if len(hit) else None
        onsets.append(row)
    lat = [r["ms_0.02"] for r in onsets if r["ms_0.02"] is not None]
    out["onset_to_motion_ms"] = {"p50": _pct(lat, 50), "p95": _pct(lat, 95), "max": max(lat, default=float("nan")),
                                 "n": len(lat), "never_moved": sum(r["ms_0.02"] is None for r in onsets),
                                 "skipped_not_at_rest": skipped}
    lat5 = [r["ms_0.05"] for r in onsets if r["ms_0.05"] is not None]
    out["onset_to_0.05rad_ms"] = {"p50": _pct(lat5, 50), "p95": _pct(lat5, 95), "n": len(lat5)}
    out["onsets"] = onsets
    return out


def _merge_floors(fls: list[dict[str, Any]]) -> dict[str, Any]:
    """One floor record from the per-CPU probes: every wake-up's lateness, the stalls as
    (monotonic s, ms late, cpu), the machine's steal and each CPU's steal series."""
    stalls = sorted((t, ms, f["cpu"]) for f in fls for t, ms in f["stalls"])
    return {"fifo": all(f["fifo"] for f in fls), "seconds": max(f["seconds"] for f in fls),
            "late_s": [x for f in fls for x in f["late_s"]], "stalls": stalls, "steal_s": fls[0]["steal_s"],
            "per_cpu": {str(f["cpu"]): {"max_late_ms": 1e3 * max(f["late_s"], default=0.0),
                                        "stalls": len(f["stalls"]), "cpu_steal": f["cpu_steal"]} for f in fls}}


def _cpu_steal_ms(fl: dict[str, Any], cpu: int, t0: float, t1: float) -> float:
    """CPU ``cpu``'s stolen time over the 0.1 s samples that overlap [t0, t1] (an upper bound)."""
    series = np.asarray(fl["per_cpu"].get(str(cpu), {}).get("cpu_steal", []), dtype=float).reshape(-1, 2)
    if len(series) < 2:
        return float("nan")
    i0 = max(0, int(np.searchsorted(series[:, 0], t0)) - 1)
    i1 = min(len(series) - 1, int(np.searchsorted(series[:, 0], t1)))
    return 1e3 * float(series[i1, 1] - series[i0, 1])


def machine_floor(fl: dict[str, Any], gaps: list[tuple[float, float]]) -> dict[str, Any]:
    """What the machine allowed a SCHED_FIFO sleeper during the run (bench/_live_probe.py
    --floor), and how many of the bus's gaps over 20 ms overlap one of its stalls (> 5 ms late):
    gaps that no priority inside this machine could have prevented."""
    late = np.asarray(fl["late_s"]) * 1e3
    stalls = np.asarray(fl["stalls"], dtype=float).reshape(-1, 3)
    overlap = 0
    for t, ms in gaps:
        t0, t1 = t, t + ms / 1e3
        if len(stalls) and np.any((stalls[:, 0] < t1) & (stalls[:, 0] + stalls[:, 1] / 1e3 + 0.002 > t0)):
            overlap += 1
    return {"fifo": fl["fifo"], "wake_late_ms": {"p50": _pct(late, 50), "p99": _pct(late, 99),
                                                 "p999": _pct(late, 99.9), "max": float(late.max()) if len(late) else None},
            "stalls_over_10ms": int(np.sum(late > 10)), "stalls_over_20ms": int(np.sum(late > 20)),
            "steal_s": fl["steal_s"], "seconds": fl["seconds"],
            "per_cpu": {k: {"max_late_ms": v["max_late_ms"], "stalls": v["stalls"],
                            "steal_s": v["cpu_steal"][-1][1] - v["cpu_steal"][0][1] if v["cpu_steal"] else None}
                        for k, v in fl["per_cpu"].items()},
            "bus_gaps_over_20ms": len(gaps), "of_them_during_a_floor_stall": overlap}


def other_realtime(scan: dict[str, Any], ours: set[int], tmp: str) -> list[dict[str, Any]]:
    """Real-time threads of other processes (not this benchmark's, not the `nsa live` it runs,
    not the kernel's) that used CPU between two scans: (t0, t1, pid, priority, ms, command)."""
    cmd = scan["cmdline"]

    def mine(pid: int, ppid: int) -> bool:
        return pid in ours or tmp in cmd.get(str(pid), "") or tmp in cmd.get(str(ppid), "") \
            or not cmd.get(str(pid), "")   # kernel threads have no command line
    out = []
    prev: dict[int, int] = {}
    t_prev = None
    for t, seen in scan["samples"]:
        for pid, tid, ppid, prio, ticks in seen:
            used = ticks - prev.get(tid, ticks)
            prev[tid] = ticks
            if used > 0 and t_prev is not None and not mine(pid, ppid):
                out.append({"t0": t_prev, "t1": t, "pid": pid, "priority": prio,
                            "ms": 1e3 * used / scan["ticks_per_s"], "cmdline": cmd.get(str(pid), "")})
        t_prev = t
    return out


def _steal_s() -> float:
    with open("/proc/stat") as f:
        return int(f.readline().split()[8]) / os.sysconf("SC_CLK_TCK")


def attribute_gaps(chain: LoggedChain, rig: Any, trace: Any, floor: dict[str, Any],
                   replies: list[tuple[float, float, int]], output: dict[str, Any],
                   window: tuple[float, float]) -> dict[str, Any]:
    """The cause of every goal-write interval over LONG_MS at the bus. The output process's tick
    trace (nsa.live.cycle_trace) says when it handed each goal write to the port; matched to the
    write's arrival at the rig:

    - handed over late too -> the output process's own attribution of that interval (a state
      read, a late wake-up and whether it was runnable meanwhile, the collector, page faults),
      marked "(floor probe stalled too)" when the SCHED_FIFO sleeper was stalled in it: the
      whole machine was;
    - handed over on time but arrived late -> the way to the rig: "rig server late" when the
      rig was writing a status packet late (its schedule slipped), else the pty's transport (the
      kernel's tty layer).
    """
    from nsa.live.cycle_trace import attribute

    t_bus, _, _ = _goal_writes(chain, rig)
    if trace is None or len(t_bus) < 2:
        return {"error": "no tick trace from the output process"}
    cols = [str(c) for c in trace["columns"]]
    rows = trace["rows"]
    c = {n: i for i, n in enumerate(cols)}
    sent = rows[rows[:, c["sent"]] == 1.0]
    t_host = sent[:, c["write0"]]
    n_host = sent[:, c["writes"]] if "writes" in c else np.full(len(sent), np.nan)
    ok = np.isfinite(t_host)
    t_host, n_host = t_host[ok], n_host[ok]
    child = attribute(rows, cols, 1.0 / float(output.get("rate_hz") or 100.0))
    child_long = child.get("long", [])
    stalls = np.asarray(floor["stalls"], dtype=float).reshape(-1, 3)
    rep_late = np.array([(due, done - due) for due, done, _ in replies]).reshape(-1, 2)
    handed = _match(t_bus, t_host, n_host)
    iv = np.diff(t_bus)
    rows_out: list[dict[str, Any]] = []
    for i in np.flatnonzero((iv * 1e3 > LONG_MS) & (t_bus[:-1] >= window[0]) & (t_bus[1:] <= window[1])):
        t0, t1 = t_bus[i], t_bus[i + 1]
        h0, h1 = handed[i], handed[i + 1]
        if not (np.isfinite(h0) and np.isfinite(h1)):
            rows_out.append({"at_monotonic_s": float(t0), "ms": 1e3 * float(iv[i]),
                             "cause": "a write outside the tick loop (connect, keep-alive, stop)"})
            continue
        host_ms = 1e3 * (h1 - h0)
        near = [r for r in child_long if abs(r["at_monotonic_s"] - h0) < 1e-6] if host_ms > LONG_MS else []
        # the probes on every CPU: a task queued on a stalled CPU waits there even if it woke
        # and ran on the other one
        on = sorted({int(x) for x in stalls[:, 2]}) if len(stalls) else []
        in_window = ((stalls[:, 0] < max(t1, h1)) & (stalls[:, 0] + stalls[:, 1] / 1e3 > min(t0, h0))
                     & np.isin(stalls[:, 2], on)) if len(stalls) else np.array([], dtype=bool)
        floor_ms = float(stalls[in_window, 1].max()) if np.any(in_window) else 0.0
        steal_ms = max((_cpu_steal_ms(floor, k, min(t0, h0), max(t1, h1)) for k in on), default=float("nan"))
        rig_late = rep_late[(rep_late[:, 0] > t0 - 0.02) & (rep_late[:, 0] < t1), 1] if len(rep_late) else np.array([])
        rig_ms = 1e3 * float(rig_late.max()) if len(rig_late) else 0.0
        row: dict[str, Any] = {"at_monotonic_s": float(t0), "ms": 1e3 * float(iv[i]), "host_interval_ms": host_ms,
                               "transport_ms": 1e3 * float(t1 - h1), "floor_stall_ms": floor_ms,
                               "cpu_steal_ms": steal_ms, "rig_late_ms": rig_ms}
        if host_ms > LONG_MS:
            cause = near[0]["cause"] if near else "output process (not attributed)"
            row["host"] = near[0] if near else None
        elif rig_ms > 5.0:
            cause = "rig server late"
        else:
            cause = "pty transport (tty layer)"
        if floor_ms > 5.0:
            cause += " (a floor probe stalled too)"
        row["cause"] = cause
        rows_out.append(row)
    causes: dict[str, dict[str, float]] = {}
    for r in rows_out:
        e = causes.setdefault(r["cause"], {"n": 0, "max_ms": 0.0})
        e["n"] += 1
        e["max_ms"] = max(e["max_ms"], r["ms"])
    rl = rep_late[:, 1] * 1e3 if len(rep_late) else np.zeros(1)
    transport = 1e3 * (t_bus - handed)[np.isfinite(handed)]
    return {"long_ms": LONG_MS, "gaps": len(rows_out), "causes": causes, "rows": rows_out,
            "host_side": {k: child.get(k) for k in ("intervals", "p99_ms", "max_ms", "causes")},
            "rig_reply_late_ms": {"p99": _pct(rl, 99), "max": float(rl.max())},
            "transport_ms": {"p99": _pct(transport, 99), "max": float(np.max(transport, initial=0.0))}}


def _match(t_bus: np.ndarray, t_host: np.ndarray, n_host: np.ndarray) -> np.ndarray:
    """When each goal write at the bus was handed to the port by the tick loop (NaN: a write
    from outside it: connecting, a watchdog recovery, the safe stop). The pty loses nothing and
    keeps the order: the trace numbers each write (the backend's count since connect), so
    write n is the bus's n-th goal write; without numbers, the next traced write is the next
    bus write that arrives after it was handed over."""
    out = np.full(len(t_bus), np.nan)
    if len(n_host) and np.all(np.isfinite(n_host)):
        idx = n_host.astype(int) - 1
        ok = (idx >= 0) & (idx < len(t_bus))
        out[idx[ok]] = t_host[ok]
        return out
    j = 0
    for i, t in enumerate(t_bus):
        if j < len(t_host) and t_host[j] <= t:
            out[i] = t_host[j]
            j += 1
    return out


def content_latency(wav: Path, placed: list[Any], rig: Any, tmp: Path,
                    extra_args: Sequence[str] = ()) -> dict[str, Any]:
    """Onset -> 0.02 rad in stream time, with no machine in the way: the same stream through
    `nsa live` faster than real time on the mock backend (--record), so the detector, the onset
    gesture, the blends and the motion planner are all there is. The bus figure minus this is
    the system's part (scheduling, the ring, the output process, the bus). ``extra_args``: the
    live runs' own (--live-args: a --config changes what is decided; until session 30 this run
    ignored them)."""
    from nsa.io.servocsv import read_servo_csv

    rec = tmp / "content"
    p = subprocess.run([PY, "-m", "nsa.cli", "-q", "live", "--input-file", str(wav), "--backend", "mock",
                        "--record", str(rec), *extra_args], capture_output=True, text=True, cwd=ROOT)
    if p.returncode != 0:
        return {"error": p.stderr[-600:]}
    q, fps = read_servo_csv(rec / "servos.csv", rig.servo_names, [s.neutral for s in rig.servos])
    face = np.array([any(part in n for part in FACE_PARTS) for n in rig.servo_names])
    rows = []
    for label, _, audible_s in placed:
        f0 = int(np.ceil(audible_s * fps))
        if f0 < 1 or f0 >= len(q):
            continue
        ref = q[f0 - 1]
        if np.abs(q[max(0, f0 - int(0.3 * fps)):f0][:, face] - ref[face]).max(initial=0.0) >= VISIBLE_RAD[0]:
            continue
        hit = np.flatnonzero(np.abs(q[f0:, face] - ref[face]).max(axis=1) >= VISIBLE_RAD[0])
        if len(hit):   # frame f is complete when its last audio has come: (f + 1) / fps
            rows.append({"label": label, "ms": 1e3 * ((f0 + hit[0] + 1) / fps - audible_s),
                         "audible_onset_s": audible_s, "frame": int(f0 + hit[0])})
    ms = [r["ms"] for r in rows]
    return {"p50": _pct(ms, 50), "p95": _pct(ms, 95), "max": max(ms, default=float("nan")), "n": len(ms), "rows": rows}


def split_stages(onsets: list[dict[str, Any]], content: dict[str, Any]) -> dict[str, Any]:
    """Each onset's bus latency in two stages: decided (content: the audible onset to the end of
    the audio of the first frame that moves 0.02 rad, stream time, from the mock run) and
    delivered (the rest: that audio fed -> its goal write at the bus: the frame loop's work, the
    ring, the playout delay, the tick, the wire; within one audio block of phase). Rows joined
    by the sound's audible onset; a sound the two runs moved on different frames still splits."""
    decided = {round(float(r["audible_onset_s"]), 6): r["ms"] for r in content.get("rows", [])
               if "audible_onset_s" in r}
    rows = []
    for o in onsets:
        c = decided.get(round(float(o["audible_onset_s"]), 6))
        if c is None or o.get("ms_0.02") is None:
            continue
        rows.append({"audible_onset_s": o["audible_onset_s"], "label": o["label"], "bus_ms": o["ms_0.02"],
                     "decided_ms": c, "delivered_ms": o["ms_0.02"] - c})
    d = [r["decided_ms"] for r in rows]
    s = [r["delivered_ms"] for r in rows]
    return {"n": len(rows), "decided_p50": _pct(d, 50), "decided_mean": float(np.mean(d)) if d else float("nan"),
            "delivered_p50": _pct(s, 50), "delivered_mean": float(np.mean(s)) if s else float("nan"),
            "delivered_p95": _pct(s, 95), "rows": rows}


# -- offline ---------------------------------------------------------------------------------
def _wall(cmd: Sequence[str], repeat: int = 1, env: dict[str, str] | None = None) -> tuple[float, list[float], str]:
    walls = []
    err = ""
    for _ in range(repeat):
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
        walls.append(time.perf_counter() - t0)
        if p.returncode != 0:
            err = p.stderr[-400:]
    return statistics.median(walls), walls, err


def offline_rows(tmp: Path, quick: bool) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    from nsa.corpus import default_corpus
    from nsa.hmm.train import default_bank, default_bank_folder
    from nsa.io.audio import save_audio

    rows: list[dict[str, Any]] = []
    extra: dict[str, Any] = {}
    med, walls, err = _wall([PY, "-m", "nsa.cli", "--help"], repeat=5)
    rows.append({"what": "nsa --help", "value": med, "unit": "s wall (median of 5)", "target": "<= 0.3",
                 "runs": [round(w, 3) for w in walls], **({"error": err} if err else {})})

    bank = default_bank()
    folder = default_bank_folder(default_corpus())  # the one default_bank() uses, not the newest in the cache
    sig, _ = make_stream(30.0, bank.sr, int(bank.fps))
    wav = tmp / "clip30.wav"
    save_audio(wav, sig, bank.sr)
    med, walls, err = _wall([PY, "-m", "nsa.cli", "-q", "synth", str(folder), str(wav), "-o", str(tmp / "m.csv"), "--force"],
                            repeat=1 if quick else 3)
    rows.append({"what": "nsa synth, 30 s clip, default bank (avhmm+)", "value": med, "unit": "s wall",
                 "target": "<= 1.5", "runs": [round(w, 2) for w in walls], **({"error": err} if err else {})})
    extra["synth_clip_s"] = 30.0

    # The pieces of `nsa synth` in this process, one BLAS thread against the default pool.
    from threadpoolctl import threadpool_limits

    from nsa.hmm.synth import Synthesizer, plus_options

    A = bank.audio_features(sig)
    for label, limit in (("default BLAS pool", None), ("1 BLAS thread", 1)):
        with threadpool_limits(limits=limit):
            t0 = time.perf_counter()
            scores = bank.score(A)
            t_score = time.perf_counter() - t0
            name = max(scores, key=scores.get)
            t0 = time.perf_counter()
            Synthesizer(bank.model(name), bank.preprocessor, plus_options()).synthesize(A)
            t_syn = time.perf_counter() - t0
        rows.append({"what": f"score 32 models, 30 s ({label})", "value": t_score, "unit": "s"})
        rows.append({"what": f"avhmm+ synthesis, 30 s, K=10 ({label})", "value": t_syn, "unit": "s",
                     "rtf": t_syn / 30.0})
    ex = exact_half_state(tmp, quick)
    for label in ("default", "uncut"):
        rows.append({"what": f"avhmm ({label} search), state with {ex['largest_partition']} of "
                             f"{ex['train_frames']} frames", "value": ex[f"{label}_rtf"], "unit": "x real time",
                     "target": "<= 1", "clip_s": ex["clip_s"], "capped_frames": ex[f"{label}_capped_frames"],
                     "gap_to_uncut_rms_mm": ex["gap_rms_mm"] if label == "default" else 0.0})
    extra["exact_half_state"] = ex
    return rows, extra


def half_state_takes(quick: bool) -> tuple[list[Any], Any]:
    """Default-corpus takes with a pause either side (the face at rest, the noise floor): the
    capture of a speaker who pauses as long as they vocalise, so one state holds about half the
    frames (as on the issue's 60 fps speech capture, 16 237 of 33 539)."""
    from nsa.corpus import default_corpus
    from nsa.dataset import Dataset
    from nsa.hmm.train import fit_preprocessor
    from nsa.hmm.takes import PreparedTake, audio_features, features_config, prepare_takes

    ds = Dataset.load(default_corpus())
    recs = ds.select(performers=ds.performers[:2 if quick else 3])
    raw = ds.load_takes(recs)
    prep = fit_preprocessor(raw)
    cfg = features_config()
    rng = np.random.default_rng(SEED)
    prepared = prepare_takes(raw, prep, cfg)
    # one resting face for the whole capture (the median first frame), with a little sensor noise
    rest = np.median([t.V[0] for t in prepared], axis=0)
    spread = np.concatenate([t.V for t in prepared]).std(0)
    hop = int(round(raw[0].sr / raw[0].fps))
    out = []
    for t in prepared:
        n = t.n_frames
        A_rest = audio_features(rng.normal(0, 1e-3, n * hop).astype(np.float32), raw[0].sr, raw[0].fps,
                                cfg, n_frames=n)
        V_rest = rest + rng.normal(0, 0.01, (n, t.V.shape[1])) * spread
        V = np.concatenate([V_rest[:n // 2], t.V, V_rest[n // 2:]])
        A = np.concatenate([A_rest[:n // 2], t.A, A_rest[n // 2:]])
        out.append(PreparedTake(t.take_id, t.performer, t.sex, t.action, V, A, t.X))
    return out, prep


def exact_half_state(tmp: Path, quick: bool) -> dict[str, Any]:
    """The paper's search on a model where one state holds about half the training frames, on
    the clip window that visits that state's partition most (the worst case): the default
    options (partitions cut to ``max_candidates``) against the uncut search, with the gap."""
    from threadpoolctl import threadpool_limits

    from nsa.hmm.avhmm import AVHMM
    from nsa.hmm.synth import PAPER, SynthOptions, Synthesizer

    takes, prep = half_state_takes(quick)
    with threadpool_limits(1):
        t0 = time.perf_counter()
        model = AVHMM(n_states=10, n_restarts=1).fit([t.V for t in takes], [t.A for t in takes])
        fit_s = time.perf_counter() - t0
        sizes = [len(model.partition(k)) for k in range(model.n_states)]
        big = int(np.argmax(sizes))
        A_all = np.concatenate([t.A for t in takes[:40]])
        hits = (model.decode(A_all) == big).astype(float)
        n = 60                                   # a 1 s clip: the uncut search is slow
        start = int(np.argmax(np.convolve(hits, np.ones(n), "valid")))
        A = A_all[start:start + n]
        out: dict[str, Any] = {"train_frames": int(sum(sizes)), "largest_partition": int(max(sizes)),
                               "partition_sizes": sizes, "fit_s": fit_s, "clip_s": n / 60.0,
                               "clip_frames_in_largest": int(hits[start:start + n].sum())}
        runs = {}
        for label, opts in (("default", PAPER), ("uncut", SynthOptions(max_candidates=None))):
            syn = Synthesizer(model, prep, opts)
            t0 = time.perf_counter()
            runs[label] = syn.synthesize(A)
            out[f"{label}_seconds"] = time.perf_counter() - t0
            out[f"{label}_rtf"] = out[f"{label}_seconds"] / out["clip_s"]
            out[f"{label}_capped_frames"] = getattr(syn, "capped_frames", 0)
    d = np.linalg.norm(runs["default"] - runs["uncut"], axis=-1)
    out["gap_rms_mm"] = float(np.sqrt(np.mean(d ** 2)))
    out["gap_max_mm"] = float(d.max())
    out["max_candidates"] = getattr(PAPER, "max_candidates", None)
    return out


def to_markdown(obj: dict[str, Any], command: str) -> str:
    m = obj["machine"]
    out = ["# Latency at the bus and offline speed", "", f"Command: `{command}`", "",
           f"Machine: {m['cores']} cores, Python {m['python']}, {m['when']}; 1-min load average "
           f"{obj.get('loadavg', '?')} at start/end, shared with other engineers' jobs.", ""]
    live = obj.get("live", {})
    if live:
        out += ["## Live: `nsa live --input-file ... --realtime --backend dynamixel` on the pty chain", "",
                f"Stream: {live['stream_s']:.0f} s, unseen voices, {live['sounds']} non-speech sounds. "
                "`+2 hogs`: two CPU-bound processes started by the benchmark.", "",
                "| run | onset->0.02 rad p50 (ms) | p95 (ms) | max (ms) | n | onset->0.05 rad p50 | "
                "goal-write interval p50 (ms) | p95 | p99 | max | > 25 ms | max with connect and stop (ms) | "
                "first goal after first audio (ms) | stop |",
                "| --- |" + " --- |" * 13]
        for name, r in live["runs"].items():
            o, o5, iv, s = r["onset_to_motion_ms"], r["onset_to_0.05rad_ms"], r["interval_ms"], r["startup"]
            out.append(f"| {name} | {o['p50']:.0f} | {o['p95']:.0f} | {o['max']:.0f} | {o['n']} | {o5['p50']:.0f} | "
                       f"{iv['p50']:.1f} | {iv['p95']:.1f} | {iv['p99']:.1f} | {iv['max']:.1f} | "
                       f"{100 * iv['over_25ms']:.1f} % | {r.get('interval_ms_all', {}).get('max', float('nan')):.1f} | "
                       f"{s['first_goal_after_first_audio_ms']:.0f} | "
                       f"{r['stats_json']['stop_reason']} |")
        out += ["", "| run | output process priority | its own send interval p99 / max (ms) | slowest tick (ms) | "
                "machine floor: SCHED_FIFO sleeper late p99 / max (ms) | stalls > 20 ms | stolen CPU (s) | "
                "bus gaps > 20 ms (during a floor stall) |", "| --- |" + " --- |" * 7]
        for name, r in live["runs"].items():
            o, fl = r["stats_json"]["output"] or {}, r.get("machine_floor", {})
            si, wl = o.get("send_interval", {}), fl.get("wake_late_ms", {})
            prio = o.get("priority", {})
            slow = max((t["ms"] for t in o.get("slowest_ticks", [])), default=float("nan"))
            out.append(f"| {name} | {prio.get('policy', '-')} {prio.get('fifo_priority') or ''}"
                       f"{', mlockall' if prio.get('mlockall') else ''} | {si.get('p99_ms', float('nan')):.1f} / "
                       f"{si.get('max_ms', float('nan')):.1f} | {slow:.1f} | {wl.get('p99', float('nan')):.2f} / "
                       f"{wl.get('max') or float('nan'):.1f} | {fl.get('stalls_over_20ms', '-')} | "
                       f"{fl.get('steal_s', float('nan')):.2f} | {fl.get('bus_gaps_over_20ms', '-')} "
                       f"({fl.get('of_them_during_a_floor_stall', '-')}) |")
        out += ["", "Every goal-write interval over 25 ms at the bus, by cause (`attribute_gaps`: the output "
                "process's tick trace joined with the rig's packet time stamps and the floor probe):", "",
                "| run | load (1-min, start/end) | stolen CPU (s) | output: handed-over interval p99 / max (ms) | "
                "handed over -> at the rig p99 / max (ms) | rig reply late p99 / max (ms) | gaps > 25 ms | "
                "causes: n (max ms) |", "| --- |" + " --- |" * 7]
        for name, r in live["runs"].items():
            a, m = r.get("attribution", {}), r.get("machine", {})
            hs, tr, rl = a.get("host_side", {}), a.get("transport_ms", {}), a.get("rig_reply_late_ms", {})
            causes = "; ".join(f"{k}: {v['n']} ({v['max_ms']:.0f})" for k, v in a.get("causes", {}).items()) or "none"
            ld = m.get("loadavg_1min", [float("nan")] * 2)
            out.append(f"| {name} | {ld[0]:.1f} / {ld[-1]:.1f} | {m.get('steal_s', float('nan')):.2f} | "
                       f"{hs.get('p99_ms') or float('nan'):.1f} / {hs.get('max_ms') or float('nan'):.1f} | "
                       f"{tr.get('p99', float('nan')):.1f} / {tr.get('max', float('nan')):.1f} | "
                       f"{rl.get('p99', float('nan')):.1f} / {rl.get('max', float('nan')):.1f} | "
                       f"{a.get('gaps', '-')} | {causes} |")
        c = obj.get("content_latency", {})
        if "p50" in c:
            out += ["", f"Content latency (the same stream faster than real time on the mock backend: detector, "
                    f"gesture, blends, planner only): onset->0.02 rad p50 {c['p50']:.0f} ms, p95 {c['p95']:.0f} ms, "
                    f"max {c['max']:.0f} ms (n = {c['n']})."]
        for name, r in live["runs"].items():
            st = r.get("stages_ms")
            if st and st["n"]:
                out += ["", f"Stages ({name}, {st['n']} onsets): decided (audible onset -> the moving frame's "
                        f"audio complete, content) p50 {st['decided_p50']:.0f} / mean {st['decided_mean']:.1f} ms; "
                        f"delivered (that audio fed -> its goal at the bus) p50 {st['delivered_p50']:.0f} / "
                        f"mean {st['delivered_mean']:.1f} / p95 {st['delivered_p95']:.0f} ms."]
        if len(live["runs"]) == 2:
            a, b = live["runs"].values()
            out += ["", f"Loaded / idle ratio: onset p95 {b['onset_to_motion_ms']['p95'] / a['onset_to_motion_ms']['p95']:.2f}, "
                    f"interval p99 {b['interval_ms']['p99'] / a['interval_ms']['p99']:.2f}, "
                    f"interval max {b['interval_ms']['max'] / a['interval_ms']['max']:.2f}."]
    off = [r for r in obj["rows"] if r.get("section") == "offline"]
    if off:
        out += ["", "## Offline", "", "| what | value | unit | target |", "| --- | --- | --- | --- |"]
        for r in off:
            out.append(f"| {r['what']} | {r['value']:.3g} | {r['unit']} | {r.get('target', '')} |")
    return "\n".join(out) + "\n"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a 20 s stream, smaller offline cases")
    ap.add_argument("--seconds", type=float, help="stream length (default 60, quick 20)")
    ap.add_argument("--only", nargs="+", choices=["live", "offline"], default=["live", "offline"])
    ap.add_argument("--hogs", type=int, nargs="+", default=[0, 2], help="competing processes per run")
    ap.add_argument("--live-args", default="", help="extra arguments for `nsa live` (one string)")
    ap.add_argument("--name", default="bench_latency", help="JSON name under out/bench/")
    ap.add_argument("--md", help="write the tables as Markdown here")
    ap.add_argument("--json", help="also write the JSON here")
    ap.add_argument("--keep", help="keep the runs' raw files (packet stamps, tick traces, floor probes) here")
    args = ap.parse_args(argv)
    print(f"[seed] bench_latency: {SEED}")
    seconds = args.seconds or (20.0 if args.quick else 60.0)
    load0 = os.getloadavg()[0]
    rig = load_rig()
    rows: list[dict[str, Any]] = []
    extra: dict[str, Any] = {"quick": args.quick}
    if args.keep:
        Path(args.keep).mkdir(parents=True, exist_ok=True)
    with (contextlib.nullcontext(args.keep) if args.keep else tempfile.TemporaryDirectory(prefix="nsa-bench-latency-")) as d:
        tmp = Path(d)
        if "live" in args.only:
            from nsa.hmm.train import default_bank
            from nsa.io.audio import save_audio

            bank = default_bank()  # built before timing: `nsa live` loads the cached one
            sig, placed = make_stream(seconds, bank.sr, int(bank.fps))
            onsets = audible_onsets(sig, bank.sr, int(bank.fps), placed)
            wav = tmp / "stream.wav"
            save_audio(wav, sig, bank.sr)
            runs = {}
            for h in args.hogs:
                name = "idle" if h == 0 else f"+{h} hogs"
                r = live_run(rig, wav, onsets, bank.sr, seconds, h, tmp, args.live_args.split())
                runs[name] = r
                o, iv = r["onset_to_motion_ms"], r["interval_ms"]
                rows.append({"section": "live", "run": name, "onset_p50_ms": o["p50"], "onset_p95_ms": o["p95"],
                             "onset_n": o["n"], "interval_p50_ms": iv["p50"], "interval_p95_ms": iv["p95"],
                             "interval_p99_ms": iv["p99"], "interval_max_ms": iv["max"],
                             "first_goal_ms": r["startup"]["first_goal_after_first_audio_ms"],
                             "stop": r["stats_json"]["stop_reason"]})
            extra["content_latency"] = content_latency(wav, onsets, rig, tmp, args.live_args.split())
            for r in runs.values():
                r["stages_ms"] = split_stages(r["onsets"], extra["content_latency"])
            extra["live"] = {"stream_s": seconds, "sounds": len(onsets),
                             "placed": [p.__dict__ for p in placed], "runs": runs,
                             "live_args": args.live_args}
        if "offline" in args.only:
            off, ex = offline_rows(tmp, args.quick)
            rows += [{"section": "offline", **r} for r in off]
            extra.update(ex)
    extra["loadavg"] = f"{load0:.1f}/{os.getloadavg()[0]:.1f}"
    obj = report(args.name, rows, extra)
    write_outputs(obj, "bench_latency.py", argv if argv is not None else sys.argv[1:], md=args.md, json_path=args.json,
                  to_markdown=to_markdown)
    return obj


if __name__ == "__main__":
    main()
