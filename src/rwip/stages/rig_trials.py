"""Stage ``rig_trials``: policies on the rig with added masses (Tables 4.5, 4.6, Figs 4-10..4-17).

Reads the trained models ``models/<policy>`` (``rig.trials.policies``; ``lqr`` and
``free`` are built in) and the nominal plant (``plant.source``); runs every trial on
the rig (the twin by default; ``rig=daq`` prompts the operator between trials) and
writes to ``data/rig_trials``: ``logs/<policy>/m<mass>g_p<i>.parquet``,
``results.csv``, ``table_4_5.csv/.json``, ``table_4_6.csv/.json``, ``figures/*.png``
(Figs 4-10..4-17) and ``metrics.json``. A killed run resumes: finished trial logs with the same
fingerprint are kept.
"""

from __future__ import annotations

import json
import logging
import os
from typing import Any

from rwip.config import load_plant_params
from rwip.rig.session import rig_session
from rwip.rig.trials import (
    build_policy, initial_positions, plot_trials, run_trials, table_4_5, table_4_6, thesis_roles,
)
from rwip.staging import adopt, publish
from rwip.stages._app import StageContext, launch, write_json
from rwip.tracking import params_hash

STAGE = "rig_trials"
log = logging.getLogger(__name__)


def run(ctx: StageContext) -> dict[str, Any]:
    cfg = ctx.cfg
    rc = cfg.rig
    tr = rc.trials
    nominal = load_plant_params(cfg, ctx.paths)
    policies = {name: build_policy(name, cfg, ctx.paths, nominal) for name in tr.policies}
    positions = initial_positions(tr.n_positions, tr.theta_max, tr.seed)
    out = ctx.paths.rig_trials(write=True)
    out.mkdir(parents=True, exist_ok=True)
    # Trial logs go to the work folder (a killed session resumes at the next trial) and
    # are published at the end (rwip.staging).
    work = ctx.paths.work(STAGE)
    adopt(out / "logs", work / "logs")
    work.mkdir(parents=True, exist_ok=True)
    rig_fp = params_hash({
        "rig": rc.model_dump(exclude={"trials", "sysid"}), "plant": cfg.plant.model_dump(),
        "success": cfg.evaluate.success.model_dump(),
    })

    def progress(row: dict[str, Any]) -> None:
        log.info("trial %s %d g #%d: %s, success=%s, cost=%.4g", row["policy"], row["mass_g"], row["position"],
                 row["reason"], row["success"], row["cost"])

    with rig_session(cfg, rc) as (rig, estimator):
        results = run_trials(
            rig, estimator, policies, tr.masses_g, positions, tr.duration, work, cfg.evaluate.success,
            cfg.ocp.Q, cfg.ocp.R, rig_fp, prompt=rc.operator, on_trial=progress,
        )
    if (work / "logs").exists():
        publish(work / "logs", out / "logs", keep=True)
    roles = thesis_roles(cfg)
    t45 = table_4_5(results, tr.policies, roles)
    t46 = table_4_6(results, tr.policies, roles)
    for name, df in (("results", results), ("table_4_5", t45), ("table_4_6", t46)):
        tmp = out / f".{name}.csv.{os.getpid()}.tmp"
        df.to_csv(tmp, index=False)
        tmp.replace(out / f"{name}.csv")
        if name != "results":
            write_json(out / f"{name}.json", json.loads(df.to_json(orient="records")))
    figs = plot_trials(results, out, out / "figures", tr.policies, tr.masses_g, cfg.evaluate.success, roles)
    for p in (out / "table_4_5.csv", out / "table_4_6.csv", out / "results.csv", *figs):
        ctx.tracker.log_artifact(p, "rig_trials")

    metrics: dict[str, Any] = {"n_trials": int(len(results)), "rig_kind": rc.kind,
                               "n_aborted": int((~results.completed).sum())}
    for r in t45.itertuples():
        metrics[f"successes.{r.policy}.{r.mass_g}g"] = int(r.successes)
    for r in t46.itertuples():
        metrics[f"mean_cost.{r.policy}.{r.mass_g}g"] = float(r.mean_cost)
    for reason, n in results.reason.value_counts().items():
        metrics[f"reason.{reason}"] = int(n)
    return metrics


def main() -> None:
    launch(STAGE, run, metrics_dir=lambda ctx: ctx.paths.rig_trials(write=True))


if __name__ == "__main__":
    main()
