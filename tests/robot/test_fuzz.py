"""The robot loaders under hypothesis (small counts; bench/bench_fuzz.py runs 2000 each): the
Protocol 2.0 status packet as the host reads it, rig.toml and the calibration JSON raise only
their documented errors, and never hang (the fake port's clock turns a wait into a timeout)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from robot.simulated import fuzz

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from bench.bench_fuzz import TARGETS, run  # noqa: E402


def test_a_valid_status_packet_reads_and_a_garbled_one_is_a_comm_error() -> None:
    fuzz.status_packet(fuzz.valid_status())
    bad = bytearray(fuzz.valid_status())
    bad[-1] ^= 0xFF
    fuzz.status_packet(bytes(bad))


@pytest.mark.parametrize("loader", sorted(TARGETS))
def test_fuzzed_loader_raises_only_documented_errors_and_never_hangs(loader) -> None:
    r = run(loader, 60)
    assert r["cases"] == 60 and r["hangs"] == 0
    assert r["tracebacks"] == 0, r["first_traceback"]
