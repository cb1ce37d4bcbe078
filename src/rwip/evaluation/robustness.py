"""The robustness benchmark: every policy on the ``random`` and ``map`` protocols, scored
against the achievable ceiling, with paired tests.

Outputs, under one folder (the stage uses ``Paths.robustness(write=True)``)::

    results.parquet          one row per (protocol, group, state, policy): the state, its
                             plant, success, settling margin, cost, the ceiling verdict
    tables/random.{csv,json} Table 4.4 on the random protocol, with the ceiling
    tables/map.{csv,json}    one row per (map cell, policy)
    tables/paired.{csv,json} exact McNemar tests of robustness.compare
    figures/map_<policy>.png success over mass × springs, ceiling in each cell, training box outlined
    figures/map_ceiling.png  the ceiling itself

and the returned metrics (``metrics.json``): rates with Wilson intervals, the ceiling,
the fraction of it each policy reaches, paired tests, and ``findings``: sentences
written from those numbers.

Scores are those of the ``evaluate`` stage (:func:`rwip.evaluation.rollout.score`, the
success criterion ``evaluate.success``), so a state's result means the same in both.
``ocp_replay`` is left out: an unfiltered state has no stored optimum to replay.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from rwip.criteria import settling_margin
from rwip.data.trajectories import write_parquet
from rwip.errors import ConfigError, DataError
from rwip.evaluation.ceiling import VERDICTS
from rwip.evaluation.policies import PolicyFactory, policy_specs
from rwip.evaluation.protocols import KEY_COLUMNS, StateGroup, all_groups
from rwip.evaluation.mpc import mpc_client, mpc_rollout
from rwip.evaluation.rollout import RolloutSettings, rollout, score
from rwip.evaluation.stats import mcnemar_exact, wilson_interval
from rwip.plant.plant import Plant
from rwip.tracking import Tracker

log = logging.getLogger(__name__)

RESULTS = "results.parquet"
#: Policies that need a stored optimum (only the filtered protocol has one).
NEEDS_OPTIMUM = ("ocp_replay",)
#: Score columns kept per (state, policy).
SCORE_COLUMNS = ("success", "settled", "blown_up", "margin", "cost", "max_phidot", "saturation_time",
                 "speed_limit_time")


#: Largest rollout batch (states), measured with ``benchmarks/robustness.py``.
MAX_BATCH = 1000


def concat_groups(groups: list[StateGroup]) -> StateGroup:
    """Several groups as one batch; each row keeps its group's name in ``frame()``."""
    names = np.concatenate([[g.name] * len(g) for g in groups])
    out = StateGroup(
        protocol=groups[0].protocol, name="+".join(dict.fromkeys(g.name for g in groups)),
        state_id=np.concatenate([g.state_id for g in groups]), x0=np.concatenate([g.x0 for g in groups]),
        params=np.concatenate([g.params for g in groups]),
        plant=pd.concat([g.plant for g in groups], ignore_index=True))
    out.row_groups = names
    return out


def resolve(name: str, roles: Any) -> str:
    """A policy name, or the policy a role (``nominal_nn``, ``robust_nn``, ``rnn_nn``) names."""
    return getattr(roles, name, name) if name in ("nominal_nn", "rnn_nn", "robust_nn") else name


def run_policies(cfg: Any, groups: list[StateGroup], factory: PolicyFactory, settings: RolloutSettings,
                 plant: Plant, client: Any | None = None) -> tuple[pd.DataFrame, dict[str, float]]:
    """Roll every configured policy out on every group; one row per (state, policy).

    Every group (a random set, a map cell) is one batch, split into batches of at most
    :data:`MAX_BATCH` states: batching a whole protocol at once (6000 map states) is
    slower, not faster, for the recurrent networks (``benchmarks/robustness.py``). MPC
    runs the first ``robustness.mpc.random_n`` states of each random set and no map cell,
    an episode per task on ``client``'s workers (:mod:`rwip.evaluation.mpc`; None: here).

    Returns
    -------
    results : DataFrame
        :func:`rwip.evaluation.protocols.StateGroup.frame` columns, ``policy`` and
        :data:`SCORE_COLUMNS`.
    seconds : dict
        Rollout wall time per policy, s.
    """
    frames, seconds = [], {}
    by_protocol: dict[str, list[StateGroup]] = {}
    for g in groups:
        by_protocol.setdefault(g.protocol, []).append(g)
    for label, extra in policy_specs(cfg):
        if label in NEEDS_OPTIMUM:
            log.info("robustness: %s needs a stored optimum; it runs on the filtered protocol (evaluate) only", label)
            continue
        t0 = time.perf_counter()
        for protocol, members in by_protocol.items():
            if label == "mpc":
                if protocol != "random" or cfg.robustness.mpc.random_n == 0:
                    continue
                # One MPC policy for all its states: it solves state by state anyway.
                members = [concat_groups([g.head(min(cfg.robustness.mpc.random_n, len(g))) for g in members])]
            for group in members:
                for start in range(0, len(group), MAX_BATCH):
                    batch = group.rows(start, start + MAX_BATCH)
                    if label == "mpc":
                        result, _ = mpc_rollout(factory.mpc_spec(), batch.x0, batch.params, settings, client)
                    else:
                        policy, sub = factory.build(label, batch, extra)
                        result = rollout(policy, sub.x0, sub.params, settings, plant)
                    sc = score(result, settings)
                    sc["margin"] = settling_margin(result.x, settings.dt, settings.criterion)
                    rows = batch.frame()
                    rows.insert(0, "policy", label)
                    frames.append(pd.concat([rows, sc[list(SCORE_COLUMNS)]], axis=1))
        seconds[label] = time.perf_counter() - t0
        log.info("robustness: %s in %.1f s", label, seconds[label])
    if not frames:
        raise ConfigError("evaluate.policies", "nothing to run on the robustness protocols")
    out = pd.concat(frames, ignore_index=True)
    front = ["policy", *KEY_COLUMNS]
    return out[front + [c for c in out.columns if c not in front]], seconds


def attach_ceiling(results: pd.DataFrame, ceiling: pd.DataFrame) -> pd.DataFrame:
    """Add ``ceiling_solved``, ``verdict``, ``achievable`` and ``cost_ceiling`` (the cost of the
    boxed optimum) and ``cost_ratio`` = cost / cost_ceiling to every row."""
    cols = [*KEY_COLUMNS, "verdict", "achievable", "cost"]
    c = ceiling[cols].rename(columns={"cost": "cost_ceiling"}) if len(ceiling) else \
        pd.DataFrame(columns=cols).rename(columns={"cost": "cost_ceiling"})
    out = results.merge(c, on=list(KEY_COLUMNS), how="left", validate="many_to_one")
    out["ceiling_solved"] = out["verdict"].notna()
    out["achievable"] = out["achievable"].astype("boolean")
    with np.errstate(divide="ignore", invalid="ignore"):
        out["cost_ratio"] = out["cost"] / out["cost_ceiling"].astype(float)
    return out


# -------------------------------------------------------------- summaries
def rate(k: int, n: int) -> dict[str, Any]:
    """``k`` of ``n`` with its rate and Wilson 95 % interval (NaN when n = 0)."""
    if n == 0:
        return {"k": 0, "n": 0, "rate": float("nan"), "ci_low": float("nan"), "ci_high": float("nan")}
    lo, hi = wilson_interval(int(k), int(n))
    return {"k": int(k), "n": int(n), "rate": k / n, "ci_low": lo, "ci_high": hi}


def summarize_rows(df: pd.DataFrame) -> dict[str, Any]:
    """Success, ceiling and fraction of the ceiling of one policy on one set of states.

    ``success`` counts every state; ``ceiling`` counts achievable states among those
    whose ceiling was solved; ``of_ceiling`` is the share of those achievable states
    the policy settles; ``ceiling_misses`` are solved states the policy settles but
    the ceiling found no certificate for.
    """
    ok = df["success"].to_numpy(bool)
    solved = df["ceiling_solved"].to_numpy(bool)
    ach = df["achievable"].fillna(False).to_numpy(bool)
    ratio = df.loc[df["success"] & df["ceiling_solved"], "cost_ratio"].to_numpy(float)
    ratio = ratio[np.isfinite(ratio)]
    return {
        "success": rate(ok.sum(), len(ok)),
        "ceiling": rate((ach & solved).sum(), solved.sum()),
        "success_on_ceiling_states": rate((ok & solved).sum(), solved.sum()),
        "of_ceiling": rate((ok & ach).sum(), ach.sum()),
        "ceiling_misses": int((ok & solved & ~ach).sum()),
        "cost_ratio_mean": float(ratio.mean()) if ratio.size else float("nan"),
        "cost_ratio_median": float(np.median(ratio)) if ratio.size else float("nan"),
        "margin_median": float(np.median(df["margin"].to_numpy(float))) if len(df) else float("nan"),
    }


def _scopes(results: pd.DataFrame) -> list[tuple[str, str, pd.Series]]:
    """``(protocol, scope, row mask)``: each random set, each map cell, map in/out of box."""
    out = []
    for (protocol, group), idx in results.groupby(["protocol", "group"], sort=False).groups.items():
        out.append((str(protocol), str(group), results.index.isin(idx)))
    m = results["protocol"] == "map"
    if m.any():
        out.append(("map", "in_box", (m & results["in_box"]).to_numpy()))
        out.append(("map", "out_of_box", (m & ~results["in_box"]).to_numpy()))
    return out


def summarize(results: pd.DataFrame) -> dict[str, dict[str, dict[str, Any]]]:
    """``{protocol: {scope: {policy: summarize_rows}}}``."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for protocol, scope, mask in _scopes(results):
        part = results[mask]
        out.setdefault(protocol, {})[scope] = {
            str(p): summarize_rows(g) for p, g in part.groupby("policy", sort=False)}
    return out


def paired_tests(results: pd.DataFrame, pairs: list[tuple[str, str]]) -> list[dict[str, Any]]:
    """Exact McNemar tests of each pair on every scope where both ran the same states.

    Each row also has ``p_attainable``: the p-value ``a`` would get if it settled every
    state the ceiling settles and every state ``b`` settles, i.e. the smallest p any
    policy can reach against ``b`` on these states. Where it is above a goal's level,
    no policy can meet that goal here (NaN where the ceiling was not solved on every
    common state).
    """
    rows = []
    for protocol, scope, mask in _scopes(results):
        part = results[mask]
        for a, b in pairs:
            pa = part[part["policy"] == a].set_index(list(KEY_COLUMNS))
            pb = part[part["policy"] == b].set_index(list(KEY_COLUMNS))
            common = pa.index.intersection(pb.index)
            if len(common) == 0:
                continue
            sa, sb = pa.loc[common, "success"].to_numpy(bool), pb.loc[common, "success"].to_numpy(bool)
            t = mcnemar_exact(sa, sb)
            attainable = float("nan")
            if {"achievable", "ceiling_solved"} <= set(pb.columns) and pb.loc[common, "ceiling_solved"].all():
                best = pb.loc[common, "achievable"].fillna(False).to_numpy(bool) | sb
                attainable = float(mcnemar_exact(best, sb)["p_value"])
            rows.append({"protocol": protocol, "scope": scope, "a": a, "b": b,
                         "rate_a": float(sa.mean()), "rate_b": float(sb.mean()), **t, "p_attainable": attainable})
    return rows


# ---------------------------------------------------------------- findings
def _p_text(p: float) -> str:
    return "p < 1e-4" if p < 1e-4 else f"p = {p:.2g}"


def _attainable_text(t: dict) -> str:
    p = t.get("p_attainable", math.nan)
    if p is None or not math.isfinite(p):
        return ""
    return (f"; a policy that settled every achievable state and every state the nominal NN settles would reach "
            f"{_p_text(p)} on these states")


def findings(summary: dict, paired: list[dict], names: dict[str, str], alpha: float = 0.05) -> list[str]:
    """Sentences that say, from the numbers, where the robust NN beats the nominal NN.

    Parameters
    ----------
    summary : dict
        :func:`summarize`.
    paired : list of dict
        :func:`paired_tests`.
    names : dict
        ``nominal_nn`` and ``robust_nn`` -> policy names.
    alpha : float
        Significance level of the sentences.
    """
    nom, rob = names.get("nominal_nn"), names.get("robust_nn")
    out: list[str] = []
    if not nom or not rob:
        return out

    def test(protocol: str, scope: str) -> dict | None:
        for r in paired:
            if r["protocol"] == protocol and r["scope"] == scope and {r["a"], r["b"]} == {nom, rob}:
                if r["a"] == rob:
                    return r
                # (p_attainable is the other way round: what the nominal NN could reach)
                return {**r, "a": rob, "b": nom, "a_only": r["b_only"], "b_only": r["a_only"],
                        "rate_a": r["rate_b"], "rate_b": r["rate_a"], "diff": -r["diff"], "p_attainable": math.nan}
        return None

    def verdict_words(t: dict) -> str:
        if t["p_value"] >= alpha:
            return "is not distinguishable from"
        return "beats" if t["diff"] > 0 else "is worse than"

    for scope in ("perturbed", "nominal"):
        t = test("random", scope)
        s = summary.get("random", {}).get(scope, {})
        if t is None or rob not in s:
            continue
        c = s[rob]["ceiling"]
        ceiling = (f"; the ceiling is {100 * c['rate']:.1f} % and it reaches {100 * s[rob]['of_ceiling']['rate']:.1f} % "
                   f"of it" if c["n"] else "")
        plant_words = "changed-parameter plants" if scope == "perturbed" else "the nominal plant"
        out.append(
            f"On random initial states on {plant_words}, the robust NN ({rob}) settles {100 * t['rate_a']:.1f} % "
            f"and the nominal NN ({nom}) {100 * t['rate_b']:.1f} %: the robust NN {verdict_words(t)} the nominal NN "
            f"(exact McNemar on the same {t['n']} states, {t['a_only']} vs {t['b_only']} discordant, "
            f"{_p_text(t['p_value'])}){ceiling}{_attainable_text(t)}.")
    cells = [(r["scope"], r) for r in paired if r["protocol"] == "map" and r["scope"] not in ("in_box", "out_of_box")
             and {r["a"], r["b"]} == {nom, rob}]
    if cells:
        better = worse = 0
        for _, r in cells:
            d = r["diff"] if r["a"] == rob else -r["diff"]
            if r["p_value"] < alpha:
                better += d > 0
                worse += d < 0
        out.append(f"On the parameter map the robust NN is significantly better than the nominal NN in {better} "
                   f"of {len(cells)} cells and significantly worse in {worse} (exact McNemar, p < {alpha}).")
    for scope, words in (("in_box", "inside the training box"), ("out_of_box", "outside the training box")):
        s = summary.get("map", {}).get(scope, {})
        if rob in s and nom in s and s[rob]["of_ceiling"]["n"]:
            out.append(f"Pooled over the map cells {words}, the robust NN reaches {100 * s[rob]['of_ceiling']['rate']:.1f} % "
                       f"of the ceiling and the nominal NN {100 * s[nom]['of_ceiling']['rate']:.1f} % "
                       f"(ceiling {100 * s[rob]['ceiling']['rate']:.1f} % of the solved states).")
    return out


# ---------------------------------------------------------------- tables
def random_table(summary: dict, roles: dict[str, str]) -> pd.DataFrame:
    """Table 4.4 on the random protocol: one row per (policy, set)."""
    rows = []
    for set_name, per in summary.get("random", {}).items():
        for policy, s in per.items():
            rows.append({"policy": policy, "role": roles.get(policy, ""), "set": set_name,
                         "n": s["success"]["n"], "successes": s["success"]["k"], "success_rate": s["success"]["rate"],
                         "ci_low": s["success"]["ci_low"], "ci_high": s["success"]["ci_high"],
                         "ceiling_n": s["ceiling"]["n"], "ceiling_k": s["ceiling"]["k"],
                         "ceiling_rate": s["ceiling"]["rate"], "of_ceiling_n": s["of_ceiling"]["n"],
                         "of_ceiling_k": s["of_ceiling"]["k"],
                         "of_ceiling": s["of_ceiling"]["rate"], "of_ceiling_ci_low": s["of_ceiling"]["ci_low"],
                         "of_ceiling_ci_high": s["of_ceiling"]["ci_high"], "ceiling_misses": s["ceiling_misses"],
                         "cost_ratio_mean": s["cost_ratio_mean"]})
    return pd.DataFrame(rows)


def map_table(results: pd.DataFrame, summary: dict) -> pd.DataFrame:
    """One row per (cell, policy): the cell's factors, success, ceiling, fraction of ceiling."""
    cells = results[results["protocol"] == "map"].drop_duplicates("group").set_index("group")
    rows = []
    for cell, per in summary.get("map", {}).items():
        if cell not in cells.index:
            continue
        c = cells.loc[cell]
        for policy, s in per.items():
            rows.append({"cell": cell, "mass_frac": c["mass_frac"], "spring_scale": c["spring_scale"],
                         "friction_scale": c["friction_scale"], "rest_offset": c["rest_offset"],
                         "in_box": bool(c["in_box"]), "policy": policy, "n": s["success"]["n"],
                         "success_rate": s["success"]["rate"], "ci_low": s["success"]["ci_low"],
                         "ci_high": s["success"]["ci_high"], "ceiling_n": s["ceiling"]["n"],
                         "ceiling_k": s["ceiling"]["k"], "ceiling_rate": s["ceiling"]["rate"], "ceiling_ci_low": s["ceiling"]["ci_low"],
                         "ceiling_ci_high": s["ceiling"]["ci_high"], "of_ceiling": s["of_ceiling"]["rate"],
                         "ceiling_misses": s["ceiling_misses"]})
    return pd.DataFrame(rows)


# ----------------------------------------------------------------- the run
@dataclass
class RobustnessInputs:
    """The states and the ceiling verdicts the benchmark runs on."""

    groups: list[StateGroup]
    ceiling: pd.DataFrame


def load_ceiling(paths: Any, cfg: Any, groups: list[StateGroup]) -> pd.DataFrame:
    """The ceiling verdicts of ``data/ceiling``, checked against this configuration.

    Raises
    ------
    DataError
        No ceiling, an unfinished one, or one solved for other states or settings.
    """
    from rwip.data.shards import ShardStore
    from rwip.evaluation.ceiling import ceiling_spec

    spec = ceiling_spec(cfg, groups)
    store = ShardStore(paths.ceiling())
    if len(spec.states) == 0:
        return pd.DataFrame(columns=[*KEY_COLUMNS, *VERDICTS])
    manifest = store.manifest()
    if manifest.get("fingerprint") != store.fingerprint(spec.manifest()):
        raise DataError(f"{paths.ceiling()}: solved for another configuration of the states or the OCP; "
                        "run the ceiling stage first (dvc repro ceiling)")
    return store.read_meta(expect_n=len(spec.states)).rename(columns={"traj_id": "ceiling_id"})


def run_robustness(cfg: Any, paths: Any, out_dir: Path, tracker: Tracker | None = None,
                   plant: Plant | None = None, factory: PolicyFactory | None = None,
                   inputs: RobustnessInputs | None = None) -> dict[str, Any]:
    """Run the benchmark and write its outputs (module docstring).

    Parameters
    ----------
    cfg : RwipConfig
    paths : Paths
        Models, the identified plant and the ceiling are read from here.
    out_dir : Path
    tracker : Tracker, optional
    plant : Plant, optional
    factory : PolicyFactory, optional
    inputs : RobustnessInputs, optional
        States and ceiling already at hand (tests); read from ``paths`` otherwise.

    Returns
    -------
    dict
        The metrics (``metrics.json``).
    """
    from rwip.evaluation import figures
    from rwip.evaluation.run import _finite, _write_table, prepare

    out_dir = Path(out_dir)
    tracker, plant, settings, factory = prepare(cfg, paths, tracker, plant, factory)
    if inputs is None:
        groups = all_groups(cfg, factory.nominal())
        inputs = RobustnessInputs(groups, load_ceiling(paths, cfg, groups))
    mpc_n = cfg.robustness.mpc.random_n
    episodes = sum(min(mpc_n, len(g)) for g in inputs.groups if g.protocol == "random") \
        if ("mpc", None) in policy_specs(cfg) else 0
    with mpc_client(cfg.parallel, episodes) as client:
        results, seconds = run_policies(cfg, inputs.groups, factory, settings, plant, client)
    results = attach_ceiling(results, inputs.ceiling)
    write_parquet(results, out_dir / RESULTS)

    r = cfg.evaluate.roles
    names = {"nominal_nn": r.nominal_nn, "robust_nn": r.robust_nn, "rnn_nn": r.rnn_nn}
    roles = r.by_policy(tuple(names))
    evaluated = set(results["policy"])
    pairs = []
    for a, b in cfg.robustness.compare:
        pa, pb = resolve(a, r), resolve(b, r)
        if pa in evaluated and pb in evaluated:
            pairs.append((pa, pb))
        else:
            log.warning("robustness.compare: %s vs %s skipped (%s not evaluated)", a, b,
                        ", ".join(p for p in (pa, pb) if p not in evaluated))
    summary = summarize(results)
    paired = paired_tests(results, pairs)
    found = findings(summary, paired, {k: v for k, v in names.items() if v in evaluated})
    misses = {p: int((g["success"] & g["ceiling_solved"] & ~g["achievable"].fillna(False)).sum())
              for p, g in results.groupby("policy")}
    if any(misses.values()):
        log.warning("robustness: the ceiling found no certificate on states a policy settles: %s", misses)

    meta = {"criterion": cfg.evaluate.success.model_dump(), "roles": names}
    _write_table(random_table(summary, roles), out_dir / "tables", "random", {"table": "random", **meta})
    mt = map_table(results, summary)
    _write_table(mt, out_dir / "tables", "map", {"table": "map", **meta})
    _write_table(pd.DataFrame(paired), out_dir / "tables", "paired", {"table": "paired", **meta})
    fig_dir = out_dir / "figures"
    if len(mt):
        for policy, part in mt.groupby("policy", sort=False):
            figures.map_figure(part, fig_dir / f"map_{str(policy).replace('/', '_')}.png", str(policy))
        figures.map_figure(mt.drop_duplicates("cell"), fig_dir / "map_ceiling.png", "ceiling", value="ceiling_rate")

    ceiling_counts = {str(p): {v: int((g["verdict"] == v).sum()) for v in VERDICTS}
                      for p, g in inputs.ceiling.groupby("protocol")} if len(inputs.ceiling) else {}
    # Per-cell numbers go to tables/map.json; metrics.json (and MLflow) keep the
    # random sets and the pooled map scopes.
    headline = {"random": summary.get("random", {}),
                "map": {k: v for k, v in summary.get("map", {}).items() if k in ("in_box", "out_of_box")}}
    metrics = _finite({
        "summary": headline, "paired": [p for p in paired if p["protocol"] == "random" or p["scope"] in
                                        ("in_box", "out_of_box")], "findings": found, "ceiling": ceiling_counts,
        "ceiling_misses": misses, "rollout_s": seconds, "n_states": {
            g.protocol + "/" + g.name: len(g) for g in inputs.groups},
    })
    for sub in ("tables", "figures"):
        if (out_dir / sub).exists():
            tracker.log_artifact(out_dir / sub, sub)
    tracker.log_artifact(out_dir / RESULTS)
    for line in found:
        log.info("robustness: %s", line)
    return metrics


__all__ = ["run_robustness", "run_policies", "attach_ceiling", "summarize", "summarize_rows", "paired_tests",
           "findings", "random_table", "map_table", "load_ceiling", "RobustnessInputs", "concat_groups", "rate",
           "resolve", "RESULTS"]
