"""Dask from inside a Hydra --multirun job: the joblib launcher runs each job in a loky
worker, whose start method the spawned Dask workers could not recreate."""

from __future__ import annotations

import pytest


def _solve_in_a_cluster() -> int:
    from types import SimpleNamespace

    from rwip.parallel import dask_client

    parallel = SimpleNamespace(scheduler=None, n_workers=1, threads_per_worker=1)
    with dask_client(parallel) as client:
        return client.submit(lambda x: x + 1, 41).result(timeout=60)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_a_local_cluster_starts_inside_a_joblib_loky_worker():
    from joblib import Parallel, delayed

    # Two jobs so that joblib really uses its loky workers (one job would run inline).
    out = Parallel(n_jobs=2, backend="loky")(delayed(_solve_in_a_cluster)() for _ in range(2))
    assert out == [42, 42]
