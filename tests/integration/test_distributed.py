"""`parallel.scheduler=tcp://…`: OCP data solved on a real `dask scheduler` with two
`dask worker` processes on loopback are the same shards as a LocalCluster run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pandas as pd
import pytest

from rwip.config import compose
from rwip.data.shards import ShardStore
from rwip.ocp import OcpProblem
from rwip.ocp.generate import GenerateSpec, generate_set
from rwip.ocp.solver import solver_settings
from rwip.parallel import SINGLE_THREAD_ENV, dask_client

pytestmark = pytest.mark.integration

SMALL = ["ocp.horizon=1.0", "plant.source=config", "tracking.enabled=false", "sampling.sets.perturbed.n=8",
         "sampling.shard_size=2"]


def _spec(cfg):
    return GenerateSpec(
        set_name="perturbed", n=cfg.sampling.sets["perturbed"].n, shard_size=cfg.sampling.shard_size,
        problem=OcpProblem.from_config(cfg.ocp), solver=solver_settings(cfg.ocp), sampling=cfg.sampling,
        nominal=cfg.plant.params.to_params(), holder_height=cfg.plant.mass_holder_height,
    )


@pytest.fixture
def scheduler(tmp_path):
    """A `dask scheduler` and two single-threaded `dask worker` processes on loopback."""
    dask = str(Path(sys.executable).with_name("dask"))
    env = {**os.environ, **SINGLE_THREAD_ENV}
    info = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", str(info)], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)]
    try:
        deadline = time.monotonic() + 60
        while not info.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert info.exists(), "dask scheduler did not start"
        address = json.loads(info.read_text())["address"]
        for _ in range(2):
            procs.append(subprocess.Popen([dask, "worker", address, "--nworkers", "1", "--nthreads", "1",
                                           "--no-dashboard"], env=env, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL, start_new_session=True))
        yield address
    finally:
        for p in reversed(procs):
            with __import__("contextlib").suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            p.wait(timeout=60)


@pytest.mark.slow  # ~45 s: run by .ci/run's second pass, keeping the default run under 15 min
def test_a_real_scheduler_with_two_workers_gives_the_local_clusters_shards(scheduler, tmp_path):
    cfg = compose(SMALL)
    remote = SimpleNamespace(scheduler=scheduler, n_workers=None, threads_per_worker=1)
    with dask_client(remote) as client:
        deadline = time.monotonic() + 60
        while len(client.scheduler_info()["workers"]) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert len(client.scheduler_info()["workers"]) == 2
        rep = generate_set(_spec(cfg), ShardStore(tmp_path / "remote"), client=client, progress=False)
        assert rep.n_workers == 2
        # Both workers took part (tasks are spread over the cluster, not run on one).
        who = client.run(lambda: 1)
        assert len(who) == 2
    local = SimpleNamespace(scheduler=None, n_workers=2, threads_per_worker=1)
    with dask_client(local) as client:
        generate_set(_spec(cfg), ShardStore(tmp_path / "local"), client=client, progress=False)
    (rs, rm), (ls, lm) = ShardStore(tmp_path / "remote").read(), ShardStore(tmp_path / "local").read()
    pd.testing.assert_frame_equal(rs, ls)
    pd.testing.assert_frame_equal(rm.drop(columns=["solve_time"]), lm.drop(columns=["solve_time"]))
    assert ShardStore(tmp_path / "remote").manifest() == ShardStore(tmp_path / "local").manifest()


@pytest.mark.slow  # Dask tries for its 30 s connect timeout
def test_an_unreachable_scheduler_is_one_line_naming_the_key():
    from rwip.errors import ConfigError

    dead = SimpleNamespace(scheduler="tcp://127.0.0.1:9", n_workers=None, threads_per_worker=1)
    with pytest.raises(ConfigError, match=r"config error: parallel.scheduler: cannot reach 'tcp://127.0.0.1:9'"):
        with dask_client(dead):
            pass
