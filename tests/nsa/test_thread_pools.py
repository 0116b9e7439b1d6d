"""``nsa.parallel.bound_thread_pools``: every command (the CLI, the research runners, the tools)
runs BLAS with one thread unless ``NSA_THREADS`` says otherwise. Checked in a fresh interpreter:
the limit is process-wide and would leak into the rest of the suite."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

_PROBE = """
import json
from nsa.parallel import bound_thread_pools
from threadpoolctl import threadpool_info
bound_thread_pools()
import os
print(json.dumps({"blas": [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"],
                  "env": os.environ.get("OPENBLAS_NUM_THREADS")}))
"""


def _probe(env_threads: str | None) -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("NSA_THREADS", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    if env_threads is not None:
        env["NSA_THREADS"] = env_threads
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("env_threads, expected", [(None, 1), ("2", 2)])
def test_bound_thread_pools_sets_blas_and_the_environment(env_threads: str | None, expected: int) -> None:
    got = _probe(env_threads)
    assert got["blas"], "numpy's BLAS is not visible to threadpoolctl"
    assert all(n == expected for n in got["blas"]), got
    assert got["env"] == str(expected)   # worker processes inherit it
