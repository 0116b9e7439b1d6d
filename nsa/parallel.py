"""Where the fan-out of independent model fits runs (bank training, the evaluation's folds and
K sweep, all through ``joblib.Parallel``): this process (``n_jobs=1``), local worker processes
(joblib's loky backend), or, inside ``cluster(ADDRESS)``, the workers of a Dask cluster
(joblib's dask backend). The code that fans out is the same in all three.

A cluster pays when the fits outgrow one machine: the default bank (32 models on a 8 x 8 corpus)
trains in about a minute on 2 cores, the paper protocol's T3 fits 32 models per held-out
performer; a corpus of tens of performers, or a K sweep over many values, is where a cluster
helps. Needs the optional extra ``cluster`` (``pip install 'nsa[cluster]'``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from nsa.errors import DependencyError, InputError

CONNECT_TIMEOUT_S = 10.0


@contextmanager
def cluster(address: object | None) -> Iterator[None]:
    """Run every ``joblib.Parallel`` inside on the Dask cluster at ``address`` (a scheduler
    address such as ``tcp://host:8786``, or a ``distributed`` cluster object); None: unchanged."""
    if address is None or address == "":
        yield
        return
    try:
        from dask.distributed import Client
    except ImportError as e:
        raise DependencyError("--cluster needs dask[distributed]: pip install 'nsa[cluster]'") from e
    from joblib import parallel_config

    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as e:
        raise InputError(f"cannot reach the Dask scheduler at {address} ({e})", field="--cluster") from e
    with client, parallel_config(backend="dask"):
        yield


def jobs_for(n_jobs: int, address: object | None) -> int:
    """On a cluster, every worker (-1); else ``n_jobs``."""
    return -1 if address else n_jobs


def run_tasks(calls: Sequence[tuple[Callable[..., Any], tuple[Any, ...]]], n_jobs: int,
              label: str) -> list[Any]:
    """``fn(*args)`` of every call, the results in the calls' order: in this process when
    ``n_jobs`` is 1, else through ``joblib.Parallel`` (worker processes, or a cluster inside
    ``cluster``). A progress line (``nsa.progress``) counts the results as they arrive.
    Callers order the calls longest first: joblib hands them out in order."""
    from nsa.progress import Progress

    out: list[Any] = [None] * len(calls)
    with Progress(label, len(calls)) as progress:
        if n_jobs == 1 or len(calls) <= 1:
            results: Any = ((i, fn(*args)) for i, (fn, args) in enumerate(calls))
        else:
            from joblib import Parallel, delayed

            results = Parallel(n_jobs=n_jobs, return_as="generator")(
                delayed(_indexed)(i, fn, args) for i, (fn, args) in enumerate(calls))
        for i, r in results:
            out[i] = r
            progress.step()
    return out


def _indexed(i: int, fn: Callable[..., Any], args: tuple[Any, ...]) -> tuple[int, Any]:
    from nsa.progress import set_enabled

    set_enabled(False)   # a worker shares the terminal: only the parent's line counts
    return i, fn(*args)


def bound_thread_pools() -> Any:
    """One BLAS/OpenMP thread per process, set first by the CLI, the research runners and the
    tools: the products here are small, and on shared cores the default pool is the slow path
    (model selection for a 5 s clip: 4.9 s with OpenBLAS's default threads, 0.14 s with one,
    docs/results/latency.md; a 13 x 13 triangular solve in `nsa adapt` 16 ms with two threads,
    0.07 ms with one). The environment covers libraries loaded later and worker processes;
    threadpoolctl the ones loaded now (for the rest of the process). ``NSA_THREADS`` overrides
    the count."""
    import os

    n = os.environ.get("NSA_THREADS", "1")
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, n)
    import numpy  # noqa: F401 - loads OpenBLAS, so that the limit below applies to it
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=int(n))
