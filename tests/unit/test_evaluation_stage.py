"""The evaluate stage end to end on small test sets built through the Plant and LQR."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from rwip.errors import ConfigError
from rwip.evaluation.run import RESULTS, run_evaluation
from rwip.evaluation.stats import wilson_interval
from rwip.paths import Paths
from rwip.plant import PlantParams
from rwip.stages import evaluate as stage
from rwip.stages._app import execute

from .evaluation_sets import EVAL, initial_states, perturbed_params, write_lqr_set


def _make_sets(root, cfg, rng):
    n = cfg.evaluate.n_test
    paths = Paths.tracked(root)
    # A few initial states too large for the LQR, so that there are failures to count.
    x0 = np.vstack([initial_states(rng, n - 2), initial_states(rng, 2, scale=16.0)])
    write_lqr_set(paths.clean("nominal", write=True), cfg, x0, np.tile(PlantParams().to_vector(), (n, 1)))
    write_lqr_set(paths.clean("perturbed", write=True), cfg, x0, perturbed_params(rng, n), first_id=1000)
    return paths


def test_stage_writes_results_tables_figures_and_tracks_them(tmp_path, rng, monkeypatch, small_config, small_params):
    raw = small_params(EVAL)
    cfg = small_config(EVAL)
    paths = _make_sets(tmp_path, cfg, rng)
    # MLflow puts a tracking URI's default artifact store under the working directory.
    monkeypatch.chdir(tmp_path)
    metrics = execute("evaluate", stage.run, raw, paths, metrics_dir=lambda ctx: ctx.paths.evaluate(write=True))
    out = paths.evaluate()

    results = pd.read_parquet(out / RESULTS)
    n = cfg.evaluate.n_test
    assert len(results) == 3 * 2 * n
    assert {"x0_theta1", "p_m_p", "success", "cost", "cost_ratio", "max_phidot", "saturation_time",
            "speed_limit_time"} <= set(results.columns)
    # The reference trajectories are nominal-LQR rollouts: replaying them, or running the
    # same LQR, reproduces them exactly.
    for policy in ("ocp_replay", "lqr"):
        ratio = results.loc[results["policy"] == policy, "cost_ratio"].to_numpy()
        np.testing.assert_allclose(ratio, 1.0, rtol=0, atol=1e-9)
    perturbed = results[(results["policy"] == "lqr") & (results["set"] == "perturbed")]
    assert perturbed["traj_id"].tolist() == list(range(1000, 1000 + n))

    on_disk = json.loads((out / "metrics.json").read_text())
    for policy in ("free", "lqr", "ocp_replay"):
        for set_name in ("nominal", "perturbed"):
            sub = results[(results["policy"] == policy) & (results["set"] == set_name)]
            m = on_disk["policies"][policy][set_name]
            k = int(sub["success"].sum())
            assert m["n"] == n and m["successes"] == k
            assert (m["success_ci_low"], m["success_ci_high"]) == pytest.approx(wilson_interval(k, n))
    assert metrics["policies"]["lqr"]["nominal"]["successes"] < n, "the large initial states must fail"

    t44 = pd.read_csv(out / "tables" / "table_4_4.csv")
    assert set(t44["role"]) == {"baseline"}, "no trained model evaluated: baselines only"
    assert (t44["n"] == n).all() and len(t44) == 6
    t42 = json.loads((out / "tables" / "table_4_2.json").read_text())
    assert t42["table_n"] == cfg.evaluate.table_n
    assert all(r["n"] == cfg.evaluate.table_n for r in t42["rows"])
    first = results[(results["policy"] == "free") & (results["set"] == "nominal")].iloc[: cfg.evaluate.table_n]
    free_row = next(r for r in t42["rows"] if r["policy"] == "free" and r["set"] == "nominal")
    assert free_row["failures"] == int((~first["success"]).sum())

    figs = {p.name for p in (out / "figures").glob("*.png")}
    assert "plane_lqr_perturbed.png" in figs and "fig_4_3.png" not in figs
    resp = pd.read_csv(out / "plots" / "response.csv")
    assert len(resp) == cfg.ocp.n_steps + 1 and {"theta1_free", "theta2_lqr", "theta1_ocp"} <= set(resp.columns)

    import mlflow

    runs = mlflow.search_runs(search_all_experiments=True, filter_string="tags.`rwip.stage` = 'evaluate'")
    assert len(runs) == 1
    assert runs.iloc[0]["metrics.policies.lqr.nominal.success_rate"] == pytest.approx(
        metrics["policies"]["lqr"]["nominal"]["success_rate"])


def test_missing_model_folder_is_one_clear_error(tmp_path, rng, small_config):
    cfg = small_config([*EVAL, "evaluate.policies=[free,fnn_nominal]"])
    paths = _make_sets(tmp_path, small_config(EVAL), rng)
    with pytest.raises(ConfigError, match=r"evaluate.policies: 'fnn_nominal'.*models/fnn_nominal"):
        run_evaluation(cfg, paths, tmp_path / "out")


def test_unknown_set_and_missing_extra_file_name_their_keys(tmp_path, rng, small_config):
    paths = _make_sets(tmp_path, small_config(EVAL), rng)
    with pytest.raises(ConfigError, match="evaluate.sets: unknown set 'nominl'"):
        run_evaluation(small_config([*EVAL, "evaluate.sets=[nominl]"]), paths, tmp_path / "out")
    with pytest.raises(ConfigError, match="evaluate.extra_policies: .*nowhere.onnx"):
        run_evaluation(small_config([*EVAL, "evaluate.extra_policies=[nowhere.onnx]"]), paths, tmp_path / "out")


@pytest.mark.parametrize(
    "override, key",
    [
        ("evaluate.table_n=7", "evaluate.table_n"),
        ("evaluate.policies=[free,free]", "evaluate.policies"),
        ("evaluate.success.theta_max=-1", "evaluate.success.theta_max"),
        ("evaluate.response_traj=6", "evaluate.response_traj"),
    ],
)
def test_bad_evaluate_config_names_the_key(override, key, small_config):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        small_config([*EVAL, override])
