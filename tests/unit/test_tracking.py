"""MLflow tracking in one place: one run per stage run, tagged, params flattened."""

from __future__ import annotations

import pytest

from rwip.config import compose
from rwip.config.load import compose_dict
from rwip.paths import Paths
from rwip.stages._app import execute
from rwip.tracking import flatten


def test_flatten_nested_params():
    assert flatten({"a": {"b": 1, "c": [1, 2]}, "d": "x"}) == {"a.b": 1, "a.c": "[1, 2]", "d": "x"}


def test_a_stage_run_is_one_tagged_mlflow_run(tmp_path, monkeypatch):
    import mlflow
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'store.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    raw = compose_dict(["key=demo"])

    def run(ctx):
        ctx.tracker.log_metrics({"loss": 0.5}, step=0)
        ctx.tracker.log_metrics({"loss": 0.25}, step=1)
        return {"answer": 42.0, "nested": {"rate": 0.9}}

    metrics = execute("demo_stage", run, raw, Paths(tmp_path, tmp_path), metrics_dir=lambda ctx: tmp_path / "m")
    assert metrics["answer"] == 42.0 and (tmp_path / "m" / "metrics.json").exists()
    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name(raw["tracking"]["experiment"])
    (r,) = client.search_runs([exp.experiment_id])
    assert r.info.run_name == "demo_stage@demo"
    assert r.data.tags["rwip.stage"] == "demo_stage" and r.data.tags["rwip.key"] == "demo"
    assert r.data.tags["rwip.pipeline"] and r.data.tags["rwip.params_hash"]
    assert r.data.params["ocp.horizon"] == "4.0"
    assert r.data.metrics["nested.rate"] == pytest.approx(0.9)
    assert [m.value for m in client.get_metric_history(r.info.run_id, "loss")] == [0.5, 0.25]
    mlflow.set_tracking_uri("")  # leave no global state for other tests


def test_tracking_can_be_switched_off(tmp_path, monkeypatch):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'off.db'}")
    raw = compose_dict(["tracking.enabled=false"])
    execute("demo_stage", lambda ctx: {"x": 1}, raw, Paths(tmp_path, tmp_path))
    assert not (tmp_path / "off.db").exists()


def _closed_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # nothing listens there once the socket is closed


def test_an_unreachable_server_stops_the_stage_at_once_with_one_line(tmp_path, monkeypatch):
    import time

    from rwip.errors import ConfigError

    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"http://127.0.0.1:{_closed_port()}")
    ran = []
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=r"MLFLOW_TRACKING_URI: no MLflow server answers at http://127\.0\.0\.1"):
        execute("demo_stage", lambda ctx: ran.append(1) or {"x": 1}, compose_dict([]), Paths(tmp_path, tmp_path))
    assert time.perf_counter() - t0 < 15 and not ran  # before any work, in seconds (was ~250 s)


def test_tracking_that_fails_mid_stage_never_costs_the_stage_its_work(tmp_path, monkeypatch, caplog):
    import mlflow

    uri = f"sqlite:///{tmp_path / 'store.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)

    def run(ctx):
        def gone(*a, **k):
            raise ConnectionError("server went away")

        monkeypatch.setattr(mlflow, "log_metrics", gone)  # the server dies while the stage runs
        ctx.tracker.log_metrics({"loss": 0.5}, step=0)
        ctx.tracker.log_metrics({"loss": 0.4}, step=1)
        return {"answer": 42.0}

    metrics = execute("demo_stage", run, compose_dict([]), Paths(tmp_path, tmp_path),
                      metrics_dir=lambda ctx: tmp_path / "m")
    assert metrics["answer"] == 42.0 and (tmp_path / "m" / "metrics.json").exists()
    warnings = [r for r in caplog.records if "log_metrics failed" in r.getMessage()]
    assert len(warnings) == 1  # said once, then tracking is off for the run
    mlflow.set_tracking_uri("")


@pytest.mark.parametrize("arch", ["lstm", "fnn"])
def test_registered_model_runs_on_shapes_other_than_its_example(tmp_path, monkeypatch, arch):
    """The registered network answers like the eager one on any batch size and, stateful,
    any sequence length (MLflow's default torch.export format pins the example's shape)."""
    import mlflow
    import mlflow.pytorch
    import numpy as np
    import torch

    from rwip.policies.networks import FNN, StatefulRecurrentNet

    torch.manual_seed(0)
    if arch == "lstm":
        net = StatefulRecurrentNet("lstm", 8, 2, [8], 0.25, False, i_max=3.0).eval()
        # A slice of a longer array, as the training job passes it (not contiguous).
        example, axes, shapes = np.random.default_rng(0).normal(size=(4, 80, 6))[:2, :50], (0, 1), [(3, 120, 6), (1, 1, 6), (5, 50, 6)]
    else:
        net = FNN([8, 8], "relu", i_max=3.0).eval()
        example, axes, shapes = np.random.default_rng(0).normal(size=(4, 1, 6)), (0,), [(1, 1, 6), (9, 1, 6)]
    uri = f"sqlite:///{tmp_path / 'store.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    raw = compose_dict(["key=demo"])
    execute("demo_stage", lambda ctx: ctx.tracker.log_torch_model(net, f"rwip-demo-{arch}", example, axes) or {},
            raw, Paths(tmp_path, tmp_path))
    mlflow.set_tracking_uri(uri)
    try:
        loaded = mlflow.pytorch.load_model(f"models:/rwip-demo-{arch}/1")
    finally:
        mlflow.set_tracking_uri("")
    for shape in shapes:
        x = torch.randn(*shape)
        with torch.no_grad():
            assert torch.allclose(loaded(x), net(x), atol=1e-6), shape


_START = """
import sys, time
from pathlib import Path
from rwip.config import compose
from rwip.tracking import Tracker
root, go = Path(sys.argv[1]), float(sys.argv[2])
cfg = compose(["plant.source=config", f"tracking.uri=sqlite:///{root / 'mlflow.db'}"])
while time.time() < go:
    time.sleep(0.005)
with Tracker.start(cfg, "probe", sys.argv[3], root, {"a": 1}) as t:
    t.log_metrics({"x": 1.0})
"""


def test_two_stages_starting_on_a_fresh_local_store_at_once_both_run(tmp_path):
    """`dvc queue start -j 2` on a new project: both experiments' first stages create the
    MLflow store at the same moment; before the store lock one of them failed."""
    import subprocess
    import sys
    import time

    go = time.time() + 8.0  # both past their imports, then start together
    procs = [subprocess.Popen([sys.executable, "-c", _START, str(tmp_path), str(go), k],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for k in ("a", "b")]
    outs = [p.communicate(timeout=120)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], "\n".join(o[-1500:] for o in outs)
    import mlflow

    client = mlflow.MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp = client.get_experiment_by_name(compose(["plant.source=config"]).tracking.experiment)
    assert len(client.search_runs([exp.experiment_id])) == 2


def test_ctrl_c_inside_an_mlflow_commit_lands_after_it_and_the_run_is_ended(tmp_path, monkeypatch, caplog):
    """Ctrl-C that arrives while SQLite commits a metric: the commit completes, the
    interrupt is raised right after the call, and the run can still be ended (it used to
    leave the store's write lock held: "database is locked", with SQLAlchemy's traceback)."""
    import signal

    import sqlalchemy.orm
    from mlflow.tracking import MlflowClient

    saved = signal.signal(signal.SIGINT, signal.default_int_handler)
    uri = f"sqlite:///{tmp_path / 'store.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    raw = compose_dict(["key=demo"])
    real_commit = sqlalchemy.orm.Session.commit
    armed = {"on": False}

    def commit_with_ctrl_c(self, *a, **k):
        if armed["on"]:
            armed["on"] = False
            signal.raise_signal(signal.SIGINT)  # lands in the middle of the commit
        return real_commit(self, *a, **k)

    monkeypatch.setattr(sqlalchemy.orm.Session, "commit", commit_with_ctrl_c)
    after = []

    def run(ctx):
        armed["on"] = True
        ctx.tracker.log_metrics({"loss": 0.5}, step=0)
        after.append("returned")  # must not run: the interrupt comes right after the call
        return {}

    try:
        with pytest.raises(KeyboardInterrupt):
            execute("demo_stage", run, raw, Paths(tmp_path, tmp_path), metrics_dir=lambda ctx: tmp_path / "m")
    finally:
        signal.signal(signal.SIGINT, saved)
    assert after == []
    assert not any("failed" in r.getMessage() for r in caplog.records if r.name == "rwip.tracking")
    client = MlflowClient(tracking_uri=uri)
    (r,) = client.search_runs([client.get_experiment_by_name(raw["tracking"]["experiment"]).experiment_id])
    assert r.data.metrics["loss"] == 0.5
    assert r.info.status in ("KILLED", "FAILED")


def test_a_second_ctrl_c_during_a_held_call_interrupts_it_at_once():
    import signal

    from rwip import interrupts

    saved = signal.signal(signal.SIGINT, signal.default_int_handler)
    reached = []
    try:
        with pytest.raises(KeyboardInterrupt):
            with interrupts.deferred():
                signal.raise_signal(signal.SIGINT)
                reached.append(1)  # the first is held
                signal.raise_signal(signal.SIGINT)
                reached.append(2)  # the second is not
        assert reached == [1]
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, saved)
