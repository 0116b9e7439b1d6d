"""Fuzz benchmark: every loader fed mutated valid files and random bytes (hypothesis) -> cases run,
tracebacks (an exception other than the documented error types) and hangs (a case over 2 s).

    python bench/bench_fuzz.py [--quick] [--cases N]

Robot loaders (this part): the Protocol 2.0 status packet as the host reads it (the real
dynamixel_sdk plus robot.dynamixel.bus, one READ and one SYNC_READ), config/rig.toml and the
calibration JSON. Other loaders add a target to TARGETS.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from bench._report import report  # noqa: E402
from nsa.paths import DEFAULT_RIG  # noqa: E402
from robot.simulated import fuzz  # noqa: E402

HANG_S = 2


@st.composite
def _mutation(draw: st.DrawFn, seed: bytes) -> bytes:
    b = bytearray(seed)
    for _ in range(draw(st.integers(1, 8))):
        op = draw(st.sampled_from(["flip", "cut", "insert", "dup", "truncate"]))
        i = draw(st.integers(0, max(len(b) - 1, 0)))
        if op == "flip" and b:
            b[i] = draw(st.integers(0, 255))
        elif op == "cut":
            del b[i:i + draw(st.integers(1, 16))]
        elif op == "insert":
            b[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif op == "dup":
            b[i:i] = b[i:i + draw(st.integers(1, 32))]
        else:
            del b[i:]
    return bytes(b)


def mutated(seed: bytes) -> st.SearchStrategy[bytes]:
    """A valid file with bytes flipped, cut, inserted or duplicated (mostly); or random bytes."""
    return st.one_of(_mutation(seed), _mutation(seed), _mutation(seed), st.binary(max_size=256))


TARGETS: dict[str, tuple[Callable[[bytes], None], Callable[[], bytes]]] = {
    "protocol2_status_packet": (fuzz.status_packet, fuzz.valid_status),
    "rig_toml": (fuzz.rig_toml, lambda: DEFAULT_RIG.read_bytes()),
    "calibration_json": (fuzz.calibration_json, fuzz.valid_calibration),
}


def _alarm(signum: int, frame: Any) -> None:
    raise TimeoutError("hang")


def run(name: str, cases: int) -> dict[str, Any]:
    target, seed = TARGETS[name]
    counts = {"cases": 0, "tracebacks": 0, "hangs": 0}
    first: list[str] = []

    @settings(max_examples=cases, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(mutated(seed()))
    def case(data: bytes) -> None:
        counts["cases"] += 1
        signal.alarm(HANG_S)
        try:
            target(data)
        except TimeoutError:
            counts["hangs"] += 1
        except Exception:  # noqa: BLE001 - an undocumented error is what we count
            counts["tracebacks"] += 1
            if not first:
                first.append(traceback.format_exc(limit=3))
        finally:
            signal.alarm(0)

    signal.signal(signal.SIGALRM, _alarm)
    t0 = time.perf_counter()
    case()
    return {"loader": name, **counts, "s": time.perf_counter() - t0, "first_traceback": first[0] if first else ""}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="200 cases per loader")
    ap.add_argument("--cases", type=int, default=2000)
    ap.add_argument("--json", help="(unused; out/bench/fuzz.json is always written)")
    args = ap.parse_args(argv)
    cases = 200 if args.quick else args.cases
    rows = [run(name, cases) for name in TARGETS]
    report("fuzz", [{k: v for k, v in r.items() if k != "first_traceback"} for r in rows], {"results": rows})
    for r in rows:
        if r["first_traceback"]:
            print(f"\n{r['loader']}: first traceback\n{r['first_traceback']}")
    return 0 if all(r["tracebacks"] == 0 and r["hangs"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
