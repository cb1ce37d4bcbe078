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


def test_local_workers_drop_only_the_heartbeat_noise_of_a_closing_scheduler():
    """An interrupted stage closes its LocalCluster mid-task; a worker whose heartbeat
    meets the closing scheduler logged a traceback after the stage's one line (seen on a
    loaded machine). Each local worker carries a filter for exactly that record."""
    import logging
    from types import SimpleNamespace

    from rwip.parallel import TEARDOWN_NOISE, TeardownNoiseFilter, dask_client

    def record(msg: str) -> logging.LogRecord:
        return logging.LogRecord("distributed.worker", logging.ERROR, __file__, 1, msg, None, None)

    f = TeardownNoiseFilter()
    assert not f.filter(record(f"{TEARDOWN_NOISE}."))
    assert f.filter(record("Compute Failed")) and f.filter(record("Worker is at 85% memory usage."))

    def installed() -> int:
        return sum(isinstance(x, TeardownNoiseFilter) for x in logging.getLogger("distributed.worker").filters)

    with dask_client(SimpleNamespace(scheduler=None, n_workers=2, threads_per_worker=1)) as client:
        assert sorted(client.run(installed).values()) == [1, 1]
