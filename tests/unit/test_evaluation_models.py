"""Trained models in the evaluation: the exported ONNX file evaluates as the model itself.

A tiny FNN is trained and exported through the training engineer's API
(:func:`rwip.training.train_job` on synthetic LQR data), then evaluated as a trained
model name, as its eager PyTorch network and as an exported ``.onnx`` file given in
``evaluate.extra_policies``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("onnxruntime")

from rwip.evaluation import RolloutSettings, evaluate_policy, load_test_set  # noqa: E402
from rwip.evaluation.run import RESULTS, run_evaluation  # noqa: E402
from rwip.paths import Paths  # noqa: E402
from rwip.plant import PlantParams  # noqa: E402
from rwip.policies.exported import load_policy  # noqa: E402

from .evaluation_sets import EVAL, initial_states, perturbed_params, write_lqr_set  # noqa: E402

TRAIN = [
    "train.epochs=3", "train.batch_size=256", "train.device=cpu", "train.num_threads=1",
    "train.jobs.fnn_nominal.nominal=8", "model.fnn.hidden=[32,32]",
]


@pytest.fixture(scope="module")
def trained(tmp_path_factory, small_config):
    """A model folder ``models/fnn_nominal`` trained on 8 LQR trajectories, and test sets."""
    from rwip.training import train_job
    from rwip.training.synthetic import lqr_rollouts, write_clean_set

    root = tmp_path_factory.mktemp("models")
    paths = Paths.tracked(root)
    cfg = small_config([*EVAL, *TRAIN])
    x, u, p = lqr_rollouts(cfg, 10, cfg.ocp.horizon, seed=3)
    write_clean_set(paths.clean("nominal", write=True), x, u, p, cfg.ocp.dt)
    train_job(cfg, "fnn_nominal", paths)
    rng = np.random.default_rng(7)
    n = cfg.evaluate.n_test
    x0 = initial_states(rng, n, scale=3.0)
    write_lqr_set(paths.clean("nominal", write=True), cfg, x0, np.tile(PlantParams().to_vector(), (n, 1)))
    write_lqr_set(paths.clean("perturbed", write=True), cfg, x0, perturbed_params(rng, n), first_id=100)
    return cfg, paths


def test_exported_onnx_evaluates_as_the_model_itself(trained):
    cfg, paths = trained
    folder = paths.model("fnn_nominal")
    settings = RolloutSettings.from_config(cfg)
    ts = load_test_set(paths.clean("perturbed"), "perturbed", cfg.evaluate.n_test, cfg.ocp.n_steps)
    eager, r_eager, _ = evaluate_policy(load_policy(folder, backend="torch"), ts, settings)
    onnx, r_onnx, _ = evaluate_policy(load_policy(folder / "policy.onnx"), ts, settings)
    script, r_script, _ = evaluate_policy(load_policy(folder / "policy.pt"), ts, settings)
    # float32 networks: agreement to float32 rounding of the currents, then the closed
    # loop carries it; the scores must be the same.
    for other, r_other in ((onnx, r_onnx), (script, r_script)):
        np.testing.assert_allclose(r_other.u, r_eager.u, rtol=0, atol=1e-4)
        # The wheel speeds reach ~100 rad/s: float32 rounding of the currents shows there relatively.
        np.testing.assert_allclose(r_other.x, r_eager.x, rtol=1e-6, atol=1e-5)
        assert other["success"].tolist() == eager["success"].tolist()
        np.testing.assert_allclose(other["cost_ratio"], eager["cost_ratio"], rtol=1e-5)


def test_stage_evaluates_a_model_name_and_an_extra_onnx_file_alike(trained, tmp_path, small_config):
    _, paths = trained
    onnx = paths.model("fnn_nominal") / "policy.onnx"
    cfg = small_config([*EVAL, *TRAIN, "evaluate.policies=[free,fnn_nominal]", f"evaluate.extra_policies=[{onnx}]"])
    metrics = run_evaluation(cfg, paths, tmp_path)
    results = pd.read_parquet(tmp_path / RESULTS)
    assert set(results["policy"]) == {"free", "fnn_nominal", "fnn_nominal/policy.onnx"}
    a = results[results["policy"] == "fnn_nominal"].reset_index(drop=True)
    b = results[results["policy"] == "fnn_nominal/policy.onnx"].reset_index(drop=True)
    assert a["success"].tolist() == b["success"].tolist()
    np.testing.assert_allclose(a["cost"], b["cost"], rtol=1e-5)
    assert "fnn_nominal/policy.onnx" in metrics["policies"]
    t44 = pd.read_csv(tmp_path / "tables" / "table_4_4.csv")
    assert set(t44.loc[t44["policy"] == "fnn_nominal", "role"]) == {"nominal_nn"}
    assert set(t44.loc[t44["policy"] == "fnn_nominal/policy.onnx", "role"]) == {"other"}
    figs = {p.name for p in (tmp_path / "figures").glob("*.png")}
    assert {"fig_4_3.png", "fig_4_4.png", "fig_4_5.png", "fig_4_6.png", "fig_4_8.png"} <= figs
