"""The report stage: every thesis table from the upstream outputs, thesis values beside.

The upstream outputs are built in a temporary project with the upstream stages' own
writer functions (identification table, evaluation summaries, rig tables, generation
report, filter rules) on small synthetic inputs, written in the stages' file formats.
"""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from rwip.data.filtering import apply_rules
from rwip.evaluation import figures as eval_figures
from rwip.evaluation.run import _finite, _write_table
from rwip.evaluation.stats import wilson_interval
from rwip.evaluation.summary import summarize, thesis_tables
from rwip.ocp.generate import GenerateReport
from rwip.paths import Paths
from rwip.report import render
from rwip.report.build import build_report
from rwip.report.published import load_published
from rwip.report.tables import ci_text
from rwip.rig import trials
from rwip.sysid import fit as sysid_fit, tables as sysid_tables
from rwip.thesis import THESIS_VALUES
from rwip.stages import report as stage
from rwip.stages._app import execute, write_json

THESIS_TABLES = ("4.1", "4.2", "4.3", "4.4", "4.5", "4.6")


# ------------------------------------------------------------ fake upstream
def _identify(paths: Paths, cfg) -> None:
    """``data/identify``: Table 4.1 and Fig 4-2 from a synthetic identification."""
    base = cfg.plant.params.to_params()
    t = np.linspace(0.0, 1.0, 21)
    meas = np.stack([np.stack([0.1 * np.cos(5 * t), 0.01 * t], axis=-1)] * 2)
    free = sysid_fit.FreeFit(
        values={"k1": 12.7, "k2": 6.7, "b1": 0.088, "b2": 0.121, "theta1_0": 0.004, "theta2_0": -0.007},
        stderr={"k1": 0.01, "k2": 0.01, "b1": 1e-3, "b2": 1e-3, "theta1_0": 1e-4, "theta2_0": 1e-4},
        x0=np.zeros((2, 6)), t=t, measured=meas, simulated=meas * 1.01, rms=1e-3, nfev=12)
    spins = [sysid_fit.SpindownFit(w, b, 1e-6, 100.0, b / base.I_w, t, 100 * np.exp(-t), 100 * np.exp(-t), 0.1)
             for w, b in ((0, 1.1e-4), (1, 0.95e-4))]
    values = {**{k: free.values[k] for k in ("k1", "k2", "b1", "b2")}, "b_w1": 1.1e-4, "b_w2": 0.95e-4}
    ident = sysid_fit.Identification(dataclasses.replace(base, **values), free, spins)
    table = sysid_tables.table_4_1(ident, {"k1": 12.9, "k2": 6.6})
    out = paths.identify(write=True)
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / "table_4_1.csv", index=False)
    write_json(out / "table_4_1.json", json.loads(table.to_json(orient="records")))
    sysid_tables.plot_fig_4_2(ident, out / "fig_4_2.png")
    write_json(out / "metrics.json", {"k1": 12.7, "wall_time_s": 2.5})
    write_json(paths.sysid_record(write=True) / "metrics.json", {"n_records": 4, "rig_kind": "twin",
                                                                  "wall_time_s": 4.0})


def _data(paths: Paths, cfg, rng) -> None:
    """``data/ocp/<set>`` and ``data/clean/<set>`` metrics (GenerateReport, apply_rules)."""
    for s, n in (("nominal", 80), ("perturbed", 120)):
        ok = rng.random(n) > 0.05
        meta = pd.DataFrame({
            "traj_id": np.arange(n), "success": ok, "status": np.where(ok, "Solve_Succeeded", "Maximum_Iterations"),
            "iterations": rng.integers(5, 40, n), "solve_time": rng.uniform(0.1, 1.0, n),
            "cost": rng.uniform(10, 100, n), "constraint_violation": np.where(ok, 1e-9, 1.0),
        })
        gen = GenerateReport(meta, shards_total=4, shards_resumed=0, solve_wall=12.0, solved_now=n, n_workers=2)
        write_json(paths.ocp(s, write=True) / "metrics.json", {**gen.metrics(), "wall_time_s": 15.0})
        result = apply_rules(meta, rng.random(n) > 0.3, cfg.filter)
        kept = int(result.keep.sum())
        clean = paths.clean(s, write=True)
        clean.mkdir(parents=True, exist_ok=True)
        result.table.to_csv(clean / "rules.csv", index=False)
        write_json(clean / "metrics.json", {
            "n": n, "kept": kept, "kept_fraction": kept / n, "n_train": kept - 20, "n_test": 20,
            "rejected": {r["rule"]: int(r["rejected"]) for r in result.table.to_dict("records")},
            "wall_time_s": 1.5})
    for job, arch, nom, pert in (("fnn_nominal", "fnn", 40, 0), ("rnn_nominal", "rnn", 40, 0),
                                 ("fnn_robust", "fnn", 20, 60), ("lstm_robust", "lstm", 20, 60)):
        write_json(paths.model(job, write=True) / "metrics.json", {
            "arch": arch, "epochs": 3, "best_epoch": 2, "best_val_loss": 0.01, "n_traj_nominal": nom,
            "n_traj_perturbed": pert, "train_time_s": 3.0, "device": "cpu", "parity_onnx": 1e-7,
            "wall_time_s": 5.0})


def _evaluate(paths: Paths, cfg, rng) -> pd.DataFrame:
    """``reports/evaluate``: tables, metrics and two figures from synthetic results."""
    ev = cfg.evaluate
    frames = []
    rates = {"free": 0.1, "lqr": 0.8, "ocp_replay": 1.0, "fnn_nominal": 0.9, "rnn_nominal": 0.85,
             "fnn_robust": 0.95, "lstm_robust": 0.9}
    for policy, p in rates.items():
        for s in ev.sets:
            n = ev.n_test
            ok = rng.random(n) < (p if s == "nominal" else p / 2)
            frames.append(pd.DataFrame({
                "policy": policy, "set": s, "traj_id": np.arange(n), "success": ok,
                "cost_ratio": np.where(ok, rng.uniform(1.0, 1.5, n), np.inf), "blown_up": ~ok,
                "speed_limited": False, "speed_limit_time": 0.0, "saturation_time": 0.1, "max_phidot": 200.0,
                "x0_theta1": rng.uniform(-0.7, 0.7, n), "x0_theta2": rng.uniform(-0.7, 0.7, n)}))
    results = pd.concat(frames, ignore_index=True)
    out = paths.evaluate(write=True)
    meta = {"criterion": ev.success.model_dump(), "n_test": ev.n_test, "table_n": ev.table_n,
            "roles": ev.roles.model_dump(), "sets": list(ev.sets)}
    for name, table in thesis_tables(results, ev.roles, list(ev.sets), ev.table_n).items():
        _write_table(table, out / "tables", name, {"table": name, **meta})
    write_json(out / "metrics.json", _finite({"policies": summarize(results), "n_test": ev.n_test,
                                              "wall_time_s": 30.0}))
    eval_figures.cost_histogram(results, ["fnn_nominal", "fnn_robust"], list(ev.sets), out / "figures" / "fig_4_5.png")
    sub = results[(results.policy == "lqr") & (results.set == "nominal")]
    eval_figures.success_plane(sub, out / "figures" / "plane_lqr_nominal.png", "lqr")
    return results


def _rig(paths: Paths, cfg) -> None:
    """``data/rig_trials``: Tables 4.5 and 4.6 (rig.trials' own table functions)."""
    rows = []
    nominal, robust = cfg.evaluate.roles.nominal_nn, cfg.evaluate.roles.robust_nn
    policies = [nominal, robust, "lqr"]
    for policy in policies:
        for mass in (0, 100, 200, 300):
            for i in range(2):
                ok = mass < 200 or i == 0 and policy == robust
                rows.append({"policy": policy, "mass_g": mass, "position": i, "success": ok,
                             "completed": not (mass == 300 and i == 1), "cost": 2.0 + mass / 100 + i})
    results = pd.DataFrame(rows)
    roles = trials.thesis_roles(cfg)
    out = paths.rig_trials(write=True)
    out.mkdir(parents=True, exist_ok=True)
    for name, df in (("table_4_5", trials.table_4_5(results, policies, roles)),
                     ("table_4_6", trials.table_4_6(results, policies, roles))):
        df.to_csv(out / f"{name}.csv", index=False)
        write_json(out / f"{name}.json", json.loads(df.to_json(orient="records")))
    write_json(out / "metrics.json", {"n_trials": len(results), "wall_time_s": 20.0})


def _robustness(paths: Paths, small_config) -> None:
    """``data/ceiling`` and ``reports/robustness``: the real stages' library calls at a tiny
    size, with the LQRs standing in for the networks' roles."""
    from rwip.data.shards import ShardStore
    from rwip.evaluation.ceiling import ceiling_metrics, ceiling_spec, solve_ceiling
    from rwip.evaluation.policies import PolicyFactory
    from rwip.evaluation.protocols import all_groups
    from rwip.evaluation.robustness import RobustnessInputs, run_robustness

    cfg = small_config(["robustness.random.n=6", "robustness.map.n=2", "robustness.ceiling.random_n=2",
                   "robustness.ceiling.map_n=1", "robustness.map.mass_frac=[0.0,0.3]",
                   "robustness.map.spring_scale=[1.0,0.7]", "evaluate.policies=[free,lqr,lqr_true]",
                   "evaluate.roles.nominal_nn=lqr", "evaluate.roles.robust_nn=lqr_true"])
    nominal = cfg.plant.params.to_params()
    groups = all_groups(cfg, nominal)
    meta, info = solve_ceiling(ceiling_spec(cfg, groups), ShardStore(paths.ceiling(write=True)), None)
    write_json(paths.ceiling(write=True) / "metrics.json", {**ceiling_metrics(meta), **info})
    out = paths.robustness(write=True)
    m = run_robustness(cfg, paths, out, factory=PolicyFactory(cfg, paths, nominal=nominal),
                       inputs=RobustnessInputs(groups, meta))
    write_json(out / "metrics.json", m)


@pytest.fixture(scope="module")
def project(tmp_path_factory, small_config):
    """A project root with every upstream output of a quick run (synthetic)."""
    root = tmp_path_factory.mktemp("report_project")
    cfg = small_config()
    paths = Paths.tracked(root)
    rng = np.random.default_rng(3)
    _identify(paths, cfg)
    _data(paths, cfg, rng)
    results = _evaluate(paths, cfg, rng)
    _rig(paths, cfg)
    _robustness(paths, small_config)
    return root, cfg, results


def _copy(root: Path, tmp_path: Path) -> Paths:
    dest = tmp_path / "proj"
    shutil.copytree(root, dest)
    return Paths.tracked(dest)


def _table_block(text: str, table: str) -> list[str]:
    """Rows of the Markdown table captioned ``Table <table>…`` (the integration test's rule)."""
    m = re.search(rf"\*\*Table {re.escape(table)}[^\n]*\*\*\n\n(\|.*\n)+", text)
    assert m, f"Table {table} missing from the report"
    return m.group(0).splitlines()[2:]


# -------------------------------------------------------------------- tests
def test_report_has_all_six_tables_with_numbers_and_figures(project, tmp_path):
    root, cfg, _ = project
    result = build_report(cfg, Paths.tracked(root), tmp_path / "out")
    text = result.markdown.read_text()
    for table in THESIS_TABLES:
        body = _table_block(text, table)[2:]
        assert any(re.search(r"\d", row) for row in body), f"Table {table} has no numbers"
    m = result.metrics
    assert m["tables_with_numbers"] == 6 and m["tables_complete"] is True, m["tables"]
    assert m["inputs_missing"] == 0
    for caption in ("Data:", "OCP solver statistics", "Filter rules", "Training:", "Relative cost", "Wall time",
                    "Table 4.4 on random initial conditions", "Paired comparisons", "The parameter map",
                    "The achievable ceiling"):
        assert f"**{caption}" in text, caption
    # The robustness benchmark leads, with the thesis's Table 4.4 beside its random protocol.
    assert re.search(r"^## (.+)$", text, re.M).group(1).startswith("Robustness")
    t44r = result.built["4.4_random"].table.frame
    assert {"free", "lqr", "lqr_true"} <= set(t44r["policy"])
    thesis = load_published().table_4_4()[1]["nominal_nn"]  # lqr stands in for the nominal NN here
    assert set(t44r.loc[t44r["policy"] == "lqr", "thesis successes"]) == set(thesis.values())
    # Baselines are extra rows of Tables 4.2-4.4 (and lqr of 4.5).
    t44 = result.built["4.4"].table.frame
    assert {"free", "lqr", "ocp_replay"} <= set(t44["policy"]) and "baseline" in set(t44["role"])
    assert "lqr" in set(result.built["4.5"].table.frame["policy"])
    # Figures: referenced relative to the report (they stay in their stages' folders) and
    # embedded in the HTML.
    assert "![Fig 4-2" in text and "](../proj" not in text
    fig_ref = re.search(r"!\[Fig 4-5[^\]]*\]\(([^)]+)\)", text).group(1)
    assert (result.markdown.parent / fig_ref).resolve() == (root / "reports/evaluate/figures/fig_4_5.png").resolve()
    page = result.html.read_text()
    # Fig 4-2, 4-5, one plane; the maps of lqr and lqr_true (the stand-in roles) and the ceiling.
    assert page.count("data:image/png;base64,") == m["figures_embedded"] == 6
    assert "Parameter map, nominal LQR (lqr)" in text and "Parameter map: the achievable ceiling" in text
    assert "Not drawn" in text and "Fig 4-3" in text  # the figures the fake evaluation did not draw
    # Methods come from the configuration.
    assert f"{cfg.evaluate.success.theta_max:g} rad" in text and "J = dt" in text
    assert "Wheel inertia (erratum E1)" in text and f"{cfg.plant.params.I_w:g}" in text


def test_thesis_columns_come_from_the_thesis_values_file(project, tmp_path):
    root, cfg, _ = project
    paths = Paths.tracked(root)
    pub = load_published()
    a = build_report(cfg, paths, tmp_path / "a")
    t44 = a.built["4.4"].table.frame
    row = t44[(t44.role == "nominal NN") & (t44.parameters == "nominal parameters")].iloc[0]
    assert row["thesis successes"] == pub.table_4_4()[1]["nominal_nn"]["nominal"]

    values = yaml.safe_load(THESIS_VALUES.read_text())
    values["table_4_4"]["successes"]["nominal_nn"]["nominal"] = 123
    values["table_4_1"]["k1"][0] = 99.5
    values["cost_ratio_mean"]["robust_nn"] = 7.25
    changed = tmp_path / "thesis_values.yaml"
    changed.write_text(yaml.safe_dump(values))
    b = build_report(cfg, paths, tmp_path / "b", thesis_path=changed)
    t44 = b.built["4.4"].table.frame
    row = t44[(t44.role == "nominal NN") & (t44.parameters == "nominal parameters")].iloc[0]
    assert row["thesis successes"] == 123
    assert row["thesis 95 % CI"] == ci_text(123, pub.table_4_4()[0])
    t41 = b.built["4.1"].table.frame.set_index("symbol")
    assert t41.loc["k_1", "thesis"] == 99.5
    assert t41.loc["k_1", "ours / thesis"] == pytest.approx(12.7 / 99.5)
    cr = b.built["cost_ratio"].table.frame
    assert set(cr.loc[cr.role == "robust NN", "thesis mean"]) == {7.25}
    assert a.markdown.read_text() != b.markdown.read_text()
    assert "99.5" in b.markdown.read_text() and "99.5" not in a.markdown.read_text()


def test_rates_carry_wilson_intervals(project, tmp_path):
    root, cfg, results = project
    result = build_report(cfg, Paths.tracked(root), tmp_path / "out")
    sub = results[(results.policy == "fnn_robust") & (results.set == "perturbed")]
    k, n = int(sub.success.sum()), len(sub)
    lo, hi = wilson_interval(k, n)
    t44 = result.built["4.4"].table.frame
    row = t44[(t44.policy == "fnn_robust") & (t44.parameters == "changed parameters")].iloc[0]
    assert row["95 % CI"] == f"[{100 * lo:.1f}, {100 * hi:.1f}] %"
    assert row["successes"] == k and row["n"] == n
    # Tables 4.2/4.3 count failures over the first table_n.
    t42 = result.built["4.2"].table.frame
    first = results[(results.policy == "fnn_nominal") & (results.set == "nominal")].iloc[: cfg.evaluate.table_n]
    row = t42[(t42.policy == "fnn_nominal") & (t42.parameters == "nominal parameters")].iloc[0]
    assert row["failures"] == int((~first.success).sum()) and row["thesis failures"] == "2 / 2"
    assert row["95 % CI"] == ci_text(row["failures"], cfg.evaluate.table_n)
    for key, col in (("4.2", "95 % CI"), ("4.3", "95 % CI"), ("4.4", "95 % CI"), ("4.5", "95 % CI"),
                     ("data", "kept 95 % CI")):
        cells = result.built[key].table.frame[col]
        assert all(re.fullmatch(r"\[\d+\.\d, \d+\.\d\] %", c) for c in cells), (key, list(cells))
    # Table 4.5: our counts out of the trials, the thesis's out of its 10.
    t45 = result.built["4.5"].table.frame
    row = t45[(t45.policy == "fnn_nominal") & (t45["added mass [g]"] == 100)].iloc[0]
    assert row["successes"] == 2 and row["thesis successes"] == 6 and row["thesis 95 % CI"] == ci_text(6, 10)


def test_missing_upstream_outputs_become_notes(project, tmp_path):
    root, cfg, _ = project
    paths = _copy(root, tmp_path)
    shutil.rmtree(paths.evaluate())
    (paths.rig_trials() / "table_4_6.json").write_text("{ not json")
    result = build_report(cfg, paths, tmp_path / "out")
    text = result.markdown.read_text()
    assert "**Table 4.4** is not available: `reports/evaluate/tables/table_4_4.json` not found" in text
    assert "`dvc repro evaluate`" in text
    assert "**Table 4.6** is not available: `data/rig_trials/table_4_6.json` could not be read" in text
    m = result.metrics
    assert m["tables_with_numbers"] == 2 and m["tables_complete"] is False
    assert not m["tables"]["4.2"]["has_numbers"] and m["tables"]["4.1"]["complete"]
    assert m["inputs_missing"] >= 5
    assert "Tables with numbers: 2 of 6; without: 4.2, 4.3, 4.4, 4.6" in text
    # Nothing at all upstream: still a report, every section saying what it lacks.
    empty = build_report(cfg, Paths.tracked(tmp_path / "empty"), tmp_path / "empty_out")
    assert empty.metrics["tables_with_numbers"] == 0
    assert empty.markdown.read_text().count("is not available") >= 6


def test_stage_writes_report_metrics_and_logs_to_mlflow(project, tmp_path, monkeypatch, small_params):
    root, _, _ = project
    paths = _copy(root, tmp_path)
    raw = small_params()
    monkeypatch.chdir(tmp_path)  # MLflow's default artifact store is under the working directory
    metrics = execute("report", stage.run, raw, paths, metrics_dir=lambda ctx: ctx.paths.report(write=True))
    out = paths.report()
    assert (out / "report.md").is_file() and (out / "report.html").is_file()
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["tables_complete"] is True and on_disk["tables_with_numbers"] == 6
    assert on_disk["wall_time_s"] == metrics["wall_time_s"]

    import mlflow

    run = mlflow.search_runs(experiment_names=[raw["tracking"]["experiment"]], output_format="list")[0]
    assert run.data.tags["rwip.stage"] == "report"
    assert run.data.metrics["tables_with_numbers"] == 6
    client = mlflow.MlflowClient()
    logged = {a.path for a in client.list_artifacts(run.info.run_id, "report")}
    assert {"report/report.md", "report/report.html", "report/figures"} <= logged
    figs = {a.path for a in client.list_artifacts(run.info.run_id, "report/figures")}
    assert "report/figures/fig_4_2.png" in figs


def test_render_keeps_code_spans_and_points_at_outside_figures(tmp_path):
    fig = tmp_path / "data" / "f.png"
    fig.parent.mkdir()
    fig.write_bytes(b"\x89PNG\r\n\x1a\n")
    sections = [render.Section("S", "see `wall_time_s` and _this_", [render.Figure("Fig", fig)])]
    md, page = render.write_report(tmp_path / "reports" / "report", "T", "intro", sections)
    assert "![Fig](../../data/f.png)" in md.read_text()
    html = page.read_text()
    assert "<code>wall_time_s</code>" in html and "<i>this</i>" in html


def test_methods_name_the_expert_that_made_the_data_and_the_aggregation():
    from rwip.config import compose
    from rwip.report.methods import methods_text

    cfg = compose(["plant.source=config", "train.jobs.fnn_robust.aggregate=true", "train.jobs.lstm_robust.aggregate=true"])
    default, agg = methods_text(cfg), cfg.train.aggregate
    assert "the stabilising expert, `ocp.terminal: lqr`" in default
    assert (f"**Closed-loop aggregation** (`train.aggregate`, `fnn_robust`, `lstm_robust`): {agg.rounds} round(s) of "
            f"{agg.rollouts} rollouts") in default and f"every {agg.label_every}th visited state" in default
    assert "its labels weighted" not in default  # the default weight of 1 needs no words
    heavier = methods_text(compose(["plant.source=config", "train.jobs.lstm_robust.aggregate=true",
                                    "train.aggregate.weight=4"]))
    assert "its labels weighted 4 × an OCP trajectory step" in heavier
    off = methods_text(compose(["plant.source=config", "train.jobs.fnn_robust.aggregate=false",
                                "train.jobs.lstm_robust.aggregate=false"]))
    assert "**Closed-loop aggregation** (`train.aggregate`): off." in off
    thesis = methods_text(compose(["plant.source=config", "ocp=thesis_4s", "train.aggregate.rounds=0"]))
    assert "the thesis's exact problem, `ocp.terminal: none`" in thesis and "stabilising" not in thesis
    assert "**Closed-loop aggregation** (`train.aggregate`): off." in thesis
    assert "ocp.expert_Q" not in thesis and "ocp.window_box" not in thesis
    mined = methods_text(compose(["plant.source=config", "train.jobs.fnn_robust.aggregate=true",
                                  "train.aggregate.candidates=4000"]))
    assert f"{agg.rollouts} rollouts of the network from random states (the least settled of 4000 rolled out)" in mined
    plain = methods_text(compose(["plant.source=config", "train.jobs.fnn_robust.aggregate=true",
                                  "train.aggregate.candidates=null"]))
    assert "least settled" not in plain
    fast = methods_text(compose(["plant.source=config", "ocp.expert_Q=[1e6,1e6,1e4,2e3,0.01,0.01]"]))
    assert "`ocp.expert_Q` = diag(1e+06, 1e+06, 10000, 2000, 0.01, 0.01)" in fast


def test_methods_say_which_network_stands_in_each_role_where_it_is_not_the_thesis_s():
    from rwip.config import compose
    from rwip.report.methods import methods_text

    fnn = methods_text(compose(["plant.source=config", "evaluate.roles.robust_nn=fnn_robust"]))
    assert "robust NN = `fnn_robust` (an FNN; the thesis's is an LSTM)" in fnn
    assert "nominal NN = `fnn_nominal`," in fnn  # the thesis's architecture: named plainly
    lstm = methods_text(compose(["plant.source=config", "evaluate.roles.robust_nn=lstm_robust"]))
    assert "robust NN = `lstm_robust`." in lstm and "the thesis's is" not in lstm
    builtin = methods_text(compose(["plant.source=config", "evaluate.roles.robust_nn=lqr_true"]))
    assert "robust NN = `lqr_true`." in builtin  # not a training job
