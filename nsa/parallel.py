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

from collections.abc import Iterator
from contextlib import contextmanager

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
