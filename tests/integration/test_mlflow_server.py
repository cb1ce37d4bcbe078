"""MLflow against a real tracking server on loopback: a stage logs and registers; the
client reads it back; a headless browser finds the runs in the rendered UI."""

from __future__ import annotations

import re
import shutil
import signal
import subprocess

import pytest
import torch

from rwip.config import compose
from rwip.config.load import compose_dict
from rwip.paths import Paths
from rwip.stages._app import execute
from rwip.training.synthetic import lqr_rollouts, write_clean_set

pytestmark = pytest.mark.integration

TINY = [
    "plant.source=config", "train.epochs=2", "train.batch_size=128", "train.num_threads=1", "train.device=cpu",
    "train.drop_final=0", "model.fnn.hidden=[16,16]", "train.jobs.fnn_nominal.nominal=6",
    "train.parallel_jobs=1",  # this one job only: no sibling trained ahead
]


@pytest.fixture(scope="module")
def trained_against_server(mlflow_server, tmp_path_factory):
    """Run the real `train` stage with MLFLOW_TRACKING_URI pointing at the server."""
    from rwip.stages.train import run

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("server_project")
    cfg = compose(TINY)
    x, u, p = lqr_rollouts(cfg, 8, 0.5, seed=0)
    write_clean_set(root / "data/clean/nominal", x, u, p, cfg.ocp.dt)
    x, u, p = lqr_rollouts(cfg, 4, 0.5, seed=1, perturbed=True)
    write_clean_set(root / "data/clean/perturbed", x, u, p, cfg.ocp.dt, first_id=100)
    mp = pytest.MonkeyPatch()
    mp.setenv("MLFLOW_TRACKING_URI", mlflow_server)
    raw = compose_dict(TINY + ["key=fnn_nominal", "tracking.experiment=rwip-server-test"])
    try:
        metrics = execute("train", run, raw, Paths(root, root))
    finally:
        mp.undo()
    return mlflow_server, raw, metrics


def test_runs_metrics_and_registered_model_read_back(trained_against_server):
    from mlflow.tracking import MlflowClient

    url, raw, metrics = trained_against_server
    client = MlflowClient(tracking_uri=url)
    exp = client.get_experiment_by_name("rwip-server-test")
    assert exp is not None
    (run,) = client.search_runs([exp.experiment_id])
    assert run.info.run_name == "train@fnn_nominal"
    assert run.data.tags["rwip.stage"] == "train" and run.data.tags["rwip.git_commit"]
    assert run.data.params["train.lr"] == str(raw["train"]["lr"])
    history = client.get_metric_history(run.info.run_id, "val_loss")
    assert len(history) == raw["train"]["epochs"]
    (version,) = client.search_model_versions("name='rwip-fnn_nominal'")
    assert version.run_id == run.info.run_id
    # The registered model loads and answers like the exported one.
    import mlflow.pytorch
    import numpy as np

    model = mlflow.pytorch.load_model(f"models:/rwip-fnn_nominal/{version.version}")
    out = model(torch.zeros((1, 1, 6), dtype=torch.float32)).detach().numpy()
    assert out.shape[-1] == 2 and np.all(np.abs(out) <= raw["plant"]["i_max"] + 1e-6)


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


def test_mlflow_ui_shows_the_runs_in_a_headless_browser(trained_against_server, tmp_path):
    browser = _chromium()
    if browser is None:
        pytest.skip("headless Chromium not installed (bash scripts/setup.sh --test installs Debian's chromium)")
    from mlflow.tracking import MlflowClient

    from rwip.tracking import ui_url

    url, _, _ = trained_against_server
    exp = MlflowClient(tracking_uri=url).get_experiment_by_name("rwip-server-test")
    # The page `python -m rwip.tracking ui` prints (MLflow 3 opens in GenAI mode, where
    # an experiment's first page is "send your first trace", not its runs).
    page = ui_url(url, exp.experiment_id)
    cmd = [
        browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1400,900",
        "--virtual-time-budget=30000", "--dump-dom", page,
    ]
    dom = ""
    for _ in range(3):  # the single-page app renders asynchronously; give it a few tries
        dom = subprocess.run(cmd, capture_output=True, text=True, timeout=120).stdout
        if "train@fnn_nominal" in dom:
            break
    assert "MLflow" in dom, dom[:500]
    assert "train@fnn_nominal" in dom, "run name not found in the rendered MLflow UI"
    text = re.sub(r"<[^>]+>", " ", dom)
    assert "Run Name" in text and "first trace" not in text  # the runs table, not the GenAI page


def test_a_server_that_dies_in_the_middle_of_a_stage_costs_the_stage_nothing(tmp_path):
    """Measured fault: the tracking server is killed while a stage logs to it. The stage
    warns once, goes on without MLflow, finishes and writes its outputs and metrics."""
    import json
    import os
    import sys
    import time
    from pathlib import Path

    from mlflow.tracking import MlflowClient

    from .conftest import start_mlflow_server, stop_mlflow_server

    repo = Path(__file__).resolve().parents[2]
    project = tmp_path / "project"
    shutil.copytree(repo / "conf", project / "conf")
    cfg = compose(TINY)
    x, u, p = lqr_rollouts(cfg, 8, 0.5, seed=0)
    write_clean_set(project / "data/clean/nominal", x, u, p, cfg.ocp.dt)
    x, u, p = lqr_rollouts(cfg, 4, 0.5, seed=1, perturbed=True)
    write_clean_set(project / "data/clean/perturbed", x, u, p, cfg.ocp.dt, first_id=100)
    server, url = start_mlflow_server(tmp_path / "server")
    env = {**os.environ, "RWIP_ROOT": str(project), "MLFLOW_TRACKING_URI": url, "RWIP_TQDM_DISABLE": "1"}
    cmd = [sys.executable, "-m", "rwip.stages.train", *TINY, "key=fnn_nominal", "tracking.experiment=dies",
           "train.epochs=1500", "train.select.patience=0", "train.select.every=50"]
    proc = subprocess.Popen(cmd, cwd=project, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        client, steps, deadline = MlflowClient(url), 0, time.monotonic() + 180
        while steps < 10 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.5)
            exp = client.get_experiment_by_name("dies")
            runs = client.search_runs([exp.experiment_id]) if exp else []
            steps = len(client.get_metric_history(runs[0].info.run_id, "val_loss")) if runs else 0
        assert steps >= 10 and proc.poll() is None, "the stage must still be running when the server dies"
    finally:
        stop_mlflow_server(server, signal.SIGKILL)
    killed = time.monotonic()
    out, _ = proc.communicate(timeout=600)
    after = time.monotonic() - killed
    assert proc.returncode == 0, out[-3000:]
    assert out.count("the stage goes on without MLflow") == 1, out[-3000:]
    (metrics_file,) = project.glob("outputs/*/*/models/fnn_nominal/metrics.json")
    metrics = json.loads(metrics_file.read_text())
    assert metrics["epochs"] == 1500
    assert (metrics_file.parent / "policy.onnx").exists()
    print(f"server killed after {steps} logged epochs; the stage finished {after:.1f} s later")
