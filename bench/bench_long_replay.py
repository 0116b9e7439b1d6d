"""Peak memory and wall time of ``nsa replay`` against the clip's length, and the outputs of two
source trees compared byte for byte (session 30: a podcast-length clip in memory that does not
grow with it).

    nice -n 10 .venv/bin/python bench/bench_long_replay.py [--before TREE] [--seconds 30 100 200 600]
        [--json FILE] [--md FILE]

The clip: default-corpus takes (every action, the performers in turn, 3 s of the take's own quiet
between them), written as a 16 kHz 16-bit WAV (what a podcast or a phone gives; replay resamples
it to the bank's 48 kHz), cut to each length from one sequence. Each run is a separate process
(`nsa replay CLIP --backend mock --fast --json`) whose peak resident memory is the kernel's
(``ru_maxrss`` of that child alone, ``os.wait4``). ``--before TREE`` (a checkout of another nsa,
e.g. ``git worktree add --detach /tmp/before 2dabbb1``): the same clips replayed by that tree too,
alternating which tree goes first, with ``servos.csv``, ``servos_sent.csv``, ``markers.c3d`` and
the ``--json`` document compared (apart from the timing keys ``synth_s``, ``wall_s``, ``timer``,
the output paths and ``nsa_version``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import report, write_outputs  # noqa: E402

HERE = Path(__file__).resolve().parent.parent
CLIP_SR = 16000
GAP_S = 3.0
OUTPUTS = ("servos.csv", "servos_sent.csv", "markers.c3d")
TIMING_KEYS = ("synth_s", "wall_s", "timer", "files", "nsa_version", "audio")


def make_clip(seconds: float, path: Path) -> Path:
    """The first ``seconds`` of the default corpus's takes laid end to end (P01..P08 in turn, each
    action), with ``GAP_S`` of silence-level noise between them, at ``CLIP_SR``."""
    import soundfile as sf

    from nsa.corpus import default_corpus
    from nsa.dataset import Dataset
    from nsa.io.audio import resample

    ds = Dataset.load(default_corpus())
    recs = sorted(ds.takes, key=lambda r: (r.take_id.split("_")[-1], r.performer, r.take_id))
    rng = np.random.default_rng(0)
    parts, n, want = [], 0, int(seconds * CLIP_SR)
    for r in recs * (1 + int(seconds // 60)):
        if n >= want:
            break
        take = ds.load_take(r)
        x = resample(take.audio, int(take.sr), CLIP_SR)
        gap = (1e-4 * rng.normal(size=int(GAP_S * CLIP_SR))).astype(np.float32)
        parts += [x, gap]
        n += len(x) + len(gap)
    clip = np.concatenate(parts)[:want]
    sf.write(path, np.clip(clip, -1.0, 1.0), CLIP_SR, subtype="PCM_16")
    return path


def replay_once(tree: Path, clip: Path, out: Path) -> dict[str, Any]:
    """One ``nsa replay`` of ``clip`` by the nsa in ``tree`` (its own source first on the path):
    wall time, CPU time and the peak resident memory of that process alone."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    code = "import sys; from nsa.cli import main; sys.argv[0] = 'nsa'; sys.exit(main())"
    cmd = [sys.executable, "-c", code, "-q", "replay", str(clip), "--backend", "mock", "--fast",
           "--out", str(out), "--json"]
    t0 = time.perf_counter()
    with tempfile.TemporaryFile() as so, tempfile.TemporaryFile() as se:
        proc = subprocess.Popen(cmd, cwd=tree, env=env, stdout=so, stderr=se)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        so.seek(0)
        se.seek(0)
        doc, err = so.read().decode(), se.read().decode()
    if proc.returncode != 0:
        raise RuntimeError(f"nsa replay in {tree} exited {proc.returncode}: {err.strip()[-300:]}")
    return {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime,
            "peak_rss_mb": usage.ru_maxrss / 1024.0, "doc": json.loads(doc)}


def _comparable(doc: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in doc.items() if k not in TIMING_KEYS}


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--before", type=Path, help="another nsa source tree to replay the same clips with")
    ap.add_argument("--seconds", type=float, nargs="+", default=[30, 100, 200, 600])
    ap.add_argument("--quick", action="store_true", help="one 30 s clip")
    ap.add_argument("--work", type=Path, help="folder for the clips and outputs (default: a temporary one)")
    ap.add_argument("--json", dest="json_path")
    ap.add_argument("--md")
    args = ap.parse_args(argv)
    seconds = [30.0] if args.quick else args.seconds
    trees = [("this", HERE)] + ([("before", args.before.resolve())] if args.before else [])
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="nsa-long-") as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for i, s in enumerate(seconds):
            clip = make_clip(s, work / f"clip{s:g}.wav")
            runs = {}
            for name, tree in (trees if i % 2 == 0 else trees[::-1]):  # alternate which tree goes first
                out = work / f"{name}{s:g}"
                r = replay_once(tree, clip, out)
                runs[name] = (r, out)
                rows.append({"seconds": s, "tree": name, "frames": r["doc"]["frames"],
                             "events": len(r["doc"]["events"]), "peak_rss_mb": r["peak_rss_mb"],
                             "wall_s": r["wall_s"], "cpu_s": r["cpu_s"], "load_1min": os.getloadavg()[0]})
            if "before" in runs:
                (a, out_a), (b, out_b) = runs["this"], runs["before"]
                same = {f: (out_a / f).read_bytes() == (out_b / f).read_bytes() for f in OUTPUTS}
                same["json"] = _comparable(a["doc"]) == _comparable(b["doc"])
                for row in rows[-2:]:
                    row.update({f"same_{k.split('.')[0]}": v for k, v in same.items()})
    extra = {"clip_sr": CLIP_SR, "gap_s": GAP_S, "before": str(args.before) if args.before else None,
             "compared_without": list(TIMING_KEYS)}
    obj = report("long_replay", rows, extra)
    write_outputs(obj, "bench_long_replay.py", list(argv or sys.argv[1:]), md=args.md, json_path=args.json_path,
                  to_markdown=to_markdown)
    return obj


def to_markdown(obj: dict[str, Any], command: str) -> str:
    lines = [f"`{command}`", "", "| clip s | tree | frames | events | peak RSS MB | wall s | CPU s | load | "
             "same servos / sent / c3d / json |", "|---|---|---|---|---|---|---|---|---|"]
    for r in obj["rows"]:
        same = " / ".join(str(r.get(k, "")) for k in ("same_servos", "same_servos_sent", "same_markers", "same_json"))
        lines.append(f"| {r['seconds']:g} | {r['tree']} | {r['frames']} | {r['events']} | {r['peak_rss_mb']:.0f} | "
                     f"{r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['load_1min']:.1f} | {same} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
