"""Bank training fanned out on a Dask cluster (nsa.parallel.cluster, joblib's dask backend)
gives the same models as the local run; a cluster that cannot be reached is a one-line error."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dask.distributed", reason="the optional extra 'cluster' (dask[distributed])")


def test_bank_training_on_a_local_dask_cluster_gives_the_same_models(tmp_path):
    from dask.distributed import LocalCluster, get_task_stream

    from nsa.corpus import make_corpus
    from nsa.dataset import Dataset
    from nsa.hmm.train import train_bank
    from nsa.parallel import cluster, jobs_for

    ds = Dataset.load(make_corpus(tmp_path / "c", performers=2, takes=2, seed=0))
    params = {"n_restarts": 1, "n_iter": 8}
    local = train_bank(ds, n_states=3, seed=0, n_jobs=1, params=params)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as lc:
        with cluster(lc.scheduler_address), get_task_stream() as tasks:
            remote = train_bank(ds, n_states=3, seed=0, n_jobs=jobs_for(2, lc.scheduler_address),
                                params=params)
    # the fits ran as tasks on the cluster's workers (joblib batches them: at least one each)
    assert len(tasks.data) >= 2 and {t["worker"] for t in tasks.data}
    assert remote.names == local.names and len(local.names) == 8
    for name in local.names:
        a, b = local.model(name).to_arrays(), remote.model(name).to_arrays()
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{name}: {k}")


def test_an_unreachable_cluster_is_a_clear_error():
    from nsa.errors import InputError
    from nsa.parallel import cluster

    with pytest.raises(InputError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        with cluster("tcp://127.0.0.1:9"):
            pass
