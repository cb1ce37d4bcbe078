"""MLflow tracking in one place: one run per stage run, tagged, params flattened."""

from __future__ import annotations

import pytest

from rwip.config import compose
from rwip.config.load import compose_dict
from rwip.stages._app import execute
from rwip.paths import Paths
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
