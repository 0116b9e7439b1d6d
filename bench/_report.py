"""Shared output for benchmarks: a printed table and a JSON file under out/bench/."""

from __future__ import annotations

import json
import platform
import os
import time
from pathlib import Path
from collections.abc import Callable, Sequence
from typing import Any
from nsa import __version__
from nsa.io.atomic import write_text
from nsa.io.jsonable import json_default


def machine() -> dict[str, Any]:
    return {"python": platform.python_version(), "machine": platform.machine(),
            "cores": os.cpu_count(), "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def report(name: str, rows: list[dict[str, Any]], extra: dict[str, Any] | None = None,
           out_dir: str | Path = "out/bench") -> dict[str, Any]:
    """Print ``rows`` as an aligned table and write ``{name}.json``; returns the JSON object."""
    cols: list[str] = []
    for r in rows:
        cols += [c for c in r if c not in cols]
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    widths = {c: max(len(c), *(len(fmt(r.get(c, ""))) for r in rows)) for c in cols} if rows else {}
    print(f"\n== {name} ==")
    print("  ".join(c.ljust(widths[c]) for c in cols))
    for r in rows:
        print("  ".join(fmt(r.get(c, "")).ljust(widths[c]) for c in cols))
    obj = {"name": name, "nsa_version": __version__, "machine": machine(), "rows": rows, **(extra or {})}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / f"{name}.json", json.dumps(obj, indent=2, default=json_default))
    return obj


def write_outputs(obj: dict[str, Any], script: str, argv: Sequence[str], *, md: str | None, json_path: str | None,
                  to_markdown: Callable[[dict[str, Any], str], str]) -> None:
    """Write a benchmark's Markdown table (headed by the command that made it) and JSON, where asked."""
    if md:
        write_text(md, to_markdown(obj, f"python bench/{script}" + "".join(f" {a}" for a in argv)))
    if json_path:
        write_text(json_path, json.dumps(obj, indent=2, default=json_default))
