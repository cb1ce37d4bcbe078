"""The whole evaluation: every policy on every test set, scored, summarised, drawn.

Outputs, under one folder (the stage uses ``Paths.evaluate(write=True)``)::

    results.parquet      one row per (policy, set, trajectory): see evaluate_policy
    tables/table_4_{2,3,4}.{csv,json}
    figures/fig_4_3.png .. fig_4_9.png, plane_<policy>_<set>.png
    plots/response.csv       t and θ1, θ2 of every policy on the Fig 4-3/4-4 state
    plots/cost_ratio.csv     policy, set, traj_id, cost_ratio, success
    plots/success_plane.csv  policy, set, traj_id, theta1_0, theta2_0, success
    plots/success_rates.csv  policy, set, success_rate and its Wilson interval

and the returned metrics (``metrics.json``): success rates with Wilson 95 % intervals
and cost-ratio statistics per policy × set, rollout times, and the MPC's solver timing.
"""

from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from rwip.data.trajectories import write_parquet
from rwip.errors import ConfigError
from rwip.evaluation import figures
from rwip.evaluation.data import TestSet, load_test_set
from rwip.evaluation.policies import PolicyFactory, policy_specs
from rwip.evaluation.mpc import mpc_client, mpc_rollout
from rwip.evaluation.rollout import RolloutSettings, evaluate_policy, score_table
from rwip.evaluation.summary import summarize, thesis_tables
from rwip.paths import Paths
from rwip.plant.plant import Plant
from rwip.policies.builtin import BUILTIN
from rwip.tracking import Tracker

log = logging.getLogger(__name__)

RESULTS = "results.parquet"


def _finite(v: Any) -> Any:
    """JSON has no NaN/inf: write them as null."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_finite(x) for x in v]
    return v


def _write_table(df: pd.DataFrame, folder: Path, name: str, meta: dict[str, Any]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    df.to_csv(folder / f"{name}.csv", index=False)
    payload = {**meta, "rows": _finite(df.to_dict(orient="records"))}
    (folder / f"{name}.json").write_text(json.dumps(payload, indent=2) + "\n")


def _torch_threads(cfg: Any) -> None:
    """Apply ``evaluate.torch_threads`` when a network will run on torch.

    Batched rollouts call a small network 400 times on (B, W, F); intra-op threads
    buy nothing there and, on a CPU shared with other work, make each call several
    times slower (``benchmarks/evaluation.py``).
    """
    n = cfg.evaluate.torch_threads
    networks = any(p not in BUILTIN for p in cfg.evaluate.policies) or bool(cfg.evaluate.extra_policies)
    if n > 0 and networks:
        import torch

        torch.set_num_threads(n)


def prepare(cfg: Any, paths: Paths, tracker: Tracker | None, plant: Plant | None,
            factory: PolicyFactory | None) -> tuple[Tracker, Plant, RolloutSettings, PolicyFactory]:
    """What every closed-loop stage starts with: the tracker, the numeric plant, the
    rollout settings and a policy factory whose models were checked to exist (and torch
    threads set for the networks)."""
    tracker = tracker or Tracker(None)
    plant = plant or Plant()
    factory = factory or PolicyFactory(cfg, paths, plant)
    factory.check()
    _torch_threads(cfg)
    return tracker, plant, RolloutSettings.from_config(cfg), factory


def load_sets(cfg: Any, paths: Paths) -> dict[str, TestSet]:
    """The first ``evaluate.n_test`` test trajectories of every set in ``evaluate.sets``."""
    known = set(cfg.sampling.sets)
    out = {}
    for name in cfg.evaluate.sets:
        if name not in known:
            raise ConfigError(
                "evaluate.sets", f"unknown set {name!r} (sampling.sets has {', '.join(sorted(known))})"
            )
        out[name] = load_test_set(paths.clean(name), name, cfg.evaluate.n_test, cfg.ocp.n_steps)
    return out


def run_evaluation(cfg: Any, paths: Paths, out_dir: Path, tracker: Tracker | None = None,
                   plant: Plant | None = None, sets: dict[str, TestSet] | None = None,
                   factory: PolicyFactory | None = None) -> dict[str, Any]:
    """Evaluate every configured policy on every configured test set.

    Parameters
    ----------
    cfg : RwipConfig
        Validated configuration (``evaluate``, ``ocp``, ``plant`` sections).
    paths : Paths
        Inputs (test sets, models, identified plant).
    out_dir : Path
        Output folder (created).
    tracker : Tracker, optional
        MLflow run to log metrics and artifacts to.
    plant : Plant, optional
        Shared numeric front end.
    sets : dict of str to TestSet, optional
        Test sets already loaded (default: :func:`load_sets`).
    factory : PolicyFactory, optional
        Policy builder (default: from ``cfg`` and ``paths``).

    Returns
    -------
    dict
        The metrics written to ``metrics.json``.
    """
    out_dir = Path(out_dir)
    tracker, plant, settings, factory = prepare(cfg, paths, tracker, plant, factory)
    sets = sets if sets is not None else load_sets(cfg, paths)
    ev = cfg.evaluate

    frames: list[pd.DataFrame] = []
    timing: dict[str, dict[str, float]] = {}
    mpc_timing: dict[str, dict[str, Any]] = {}
    responses: dict[str, np.ndarray] = {}
    response_set = ev.sets[0]
    specs = policy_specs(cfg)
    mpc_episodes = sum(min(ev.mpc.n_traj, len(s)) for s in sets.values()) if ("mpc", None) in specs else 0
    # MPC's episodes are shared out over the workers (rwip.evaluation.mpc); the rest is cheap.
    with mpc_client(cfg.parallel, mpc_episodes) as client:
        for label, extra in specs:
            for set_name, test_set in sets.items():
                if label == "mpc":
                    sub = test_set.head(min(ev.mpc.n_traj, len(test_set)))
                    if len(sub) == 0:
                        log.info("mpc on %s: no trajectories (evaluate.mpc.n_traj = 0), skipped", set_name)
                        continue
                    t0 = time.perf_counter()
                    result, solves = mpc_rollout(factory.mpc_spec(), sub.x0, sub.params, settings, client)
                    seconds = time.perf_counter() - t0
                    df = score_table(result, sub, settings, label)
                    mpc_timing[set_name] = {**solves, "n_traj": len(sub), "rollout_s": seconds,
                                            "s_per_step_per_traj": seconds / (len(sub) * settings.n_steps),
                                            "workers": 1 if client is None else len(client.scheduler_info()["workers"])}
                else:
                    policy, sub = factory.build(label, test_set, extra)
                    df, result, seconds = evaluate_policy(policy, sub, settings, plant, label=label)
                frames.append(df)
                timing.setdefault(label, {})[set_name] = seconds
                if set_name == response_set and ev.response_traj < len(sub):
                    responses[label] = result.x[ev.response_traj]
                log.info("%s on %s: %d/%d successful in %.2f s", label, set_name, int(df["success"].sum()),
                         len(df), seconds)
    if not frames:
        raise ConfigError("evaluate.policies", "nothing was evaluated "
                          "(only mpc, with evaluate.mpc.n_traj = 0)")
    results = pd.concat(frames, ignore_index=True)
    write_parquet(results, out_dir / RESULTS)

    stats = summarize(results)
    for label, per_set in stats.items():
        for set_name, s in per_set.items():
            s["rollout_s"] = timing[label][set_name]
    tables = thesis_tables(results, ev.roles, list(sets), ev.table_n)
    meta = {"criterion": ev.success.model_dump(), "n_test": ev.n_test, "table_n": ev.table_n,
            "roles": ev.roles.model_dump(), "sets": list(sets)}
    for name, table in tables.items():
        _write_table(table, out_dir / "tables", name, {"table": name, **meta})

    _plots(results, stats, responses, sets[response_set] if response_set in sets else None, settings, ev,
           out_dir / "plots")
    _figures(results, responses, sets.get(response_set), settings, ev, list(sets), out_dir / "figures")

    metrics = _finite({
        "policies": stats,
        "mpc_timing": mpc_timing,
        "n_test": ev.n_test,
        "criterion": ev.success.model_dump(),
    })
    for sub_dir in ("tables", "figures", "plots"):
        tracker.log_artifact(out_dir / sub_dir, sub_dir)
    tracker.log_artifact(out_dir / RESULTS)
    return metrics


def _plots(results: pd.DataFrame, stats: dict, responses: dict[str, np.ndarray], ref_set: TestSet | None,
           settings: RolloutSettings, ev: Any, folder: Path) -> None:
    """CSV data for ``dvc plots``."""
    folder.mkdir(parents=True, exist_ok=True)
    t = np.arange(settings.n_steps + 1) * settings.dt
    resp = {"t": t}
    for label, x in responses.items():
        resp[f"theta1_{label}"] = x[:, 0]
        resp[f"theta2_{label}"] = x[:, 1]
    if ref_set is not None and ev.response_traj < len(ref_set):
        resp["theta1_ocp"] = ref_set.x_ocp[ev.response_traj, :, 0]
        resp["theta2_ocp"] = ref_set.x_ocp[ev.response_traj, :, 1]
    pd.DataFrame(resp).to_csv(folder / "response.csv", index=False)
    cols = ["policy", "set", "traj_id", "cost_ratio", "success"]
    results[cols].replace([np.inf, -np.inf], np.nan).to_csv(folder / "cost_ratio.csv", index=False)
    plane = results[["policy", "set", "traj_id", "x0_theta1", "x0_theta2", "success"]].rename(
        columns={"x0_theta1": "theta1_0", "x0_theta2": "theta2_0"})
    plane.to_csv(folder / "success_plane.csv", index=False)
    rates = [{"policy": p, "set": s, "success_rate": v["success_rate"], "ci_low": v["success_ci_low"],
              "ci_high": v["success_ci_high"], "n": v["n"]} for p, per in stats.items() for s, v in per.items()]
    pd.DataFrame(rates).to_csv(folder / "success_rates.csv", index=False)


def _figures(results: pd.DataFrame, responses: dict[str, np.ndarray], ref_set: TestSet | None,
             settings: RolloutSettings, ev: Any, sets: list[str], folder: Path) -> None:
    """Figs 4-3..4-9 for the roles that were evaluated (a missing role is logged)."""
    roles = ev.roles
    t = np.arange(settings.n_steps + 1) * settings.dt
    nn = roles.nominal_nn
    if nn in responses and "free" in responses:
        traces = {f"NN ({nn})": responses[nn], "free response": responses["free"]}
        ref = ref_set.x_ocp[ev.response_traj] if ref_set is not None else None
        for axis, fig_name in ((0, "fig_4_3"), (1, "fig_4_4")):
            figures.response_figure(t, traces, axis, folder / f"{fig_name}.png",
                                    f"Fig {fig_name[4:].replace('_', '-')}: NN vs free response, θ{axis + 1}",
                                    reference=ref)
    else:
        log.warning("Figs 4-3/4-4 need policies %s and free evaluated; not drawn", nn)
    evaluated = set(results["policy"])
    hist = [p for p in (roles.nominal_nn, roles.robust_nn) if p in evaluated]
    if hist:
        figures.cost_histogram(results, hist, sets, folder / "fig_4_5.png")
    else:
        log.warning("Fig 4-5 needs %s or %s evaluated; not drawn", roles.nominal_nn, roles.robust_nn)
    thesis_planes = {
        (roles.nominal_nn, "nominal"): "fig_4_6", (roles.robust_nn, "nominal"): "fig_4_7",
        (roles.nominal_nn, "perturbed"): "fig_4_8", (roles.robust_nn, "perturbed"): "fig_4_9",
    }
    for (policy, set_name), df in results.groupby(["policy", "set"], sort=False):
        fig_name = thesis_planes.get((policy, set_name))
        title = f"{policy}, {figures.SET_TITLES.get(set_name, set_name)}"
        name = fig_name or f"plane_{str(policy).replace('/', '_')}_{set_name}"
        if fig_name:
            title = f"Fig {fig_name[4:].replace('_', '-')}: {title}"
        figures.success_plane(df, folder / f"{name}.png", title)


__all__ = ["run_evaluation", "load_sets", "prepare", "RESULTS"]
