"""Run every benchmark under bench/ (each ``bench_*.py``'s ``main(argv) -> dict``) in one process
and print their tables; used by ``nsa bench``.

    python bench/run_all.py [--quick] [--only NAME ...] [--json FILE]

One failing benchmark does not stop the others; it is listed with its error at the end and the
exit code is 1.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from nsa import __version__
from nsa.io.atomic import write_text
from nsa.io.jsonable import json_default

BENCH_DIR = Path(__file__).resolve().parent


def discover(only: Sequence[str] | None = None) -> list[Path]:
    scripts = sorted(BENCH_DIR.glob("bench_*.py"))
    if only:
        wanted = {n.removeprefix("bench_").removesuffix(".py") for n in only}
        unknown = wanted - {p.stem.removeprefix("bench_") for p in scripts}
        if unknown:
            names = ", ".join(p.stem.removeprefix("bench_") for p in scripts)
            raise SystemExit(f"run_all: no benchmark {', '.join(sorted(unknown))}; there are {names}")
        scripts = [p for p in scripts if p.stem.removeprefix("bench_") in wanted]
    return scripts


def run(quick: bool = False, only: Sequence[str] | None = None) -> dict[str, Any]:
    sys.path.insert(0, str(BENCH_DIR))
    results: dict[str, Any] = {}
    failed: dict[str, str] = {}
    for path in discover(only):
        name = path.stem
        print(f"\n### {name}{' (quick)' if quick else ''}", flush=True)
        t0 = time.perf_counter()
        try:
            spec = importlib.util.spec_from_file_location(name, path)
            assert spec is not None and spec.loader is not None
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
            results[name] = module.main(["--quick"] if quick else [])
        except (Exception, SystemExit) as e:  # noqa: BLE001 - report it, run the rest
            failed[name] = f"{type(e).__name__}: {e}"
            traceback.print_exc()
        print(f"### {name}: {time.perf_counter() - t0:.1f} s", flush=True)
    return {"nsa_version": __version__, "results": results, "failed": failed}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="each benchmark's short run")
    ap.add_argument("--only", nargs="+", help="benchmark names (e.g. live sim)")
    ap.add_argument("--json", help="write every benchmark's JSON, combined, here")
    args = ap.parse_args(argv)
    out = run(args.quick, args.only)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        write_text(args.json, json.dumps(out, indent=2, default=json_default))
    if out["failed"]:
        print("\nfailed: " + "; ".join(f"{k}: {v}" for k, v in out["failed"].items()), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
