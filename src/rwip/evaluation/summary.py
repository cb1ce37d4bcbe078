"""Per policy × set statistics and the data of the thesis's Tables 4.2, 4.3 and 4.4.

Cost ratios are summarised over the *successful* trajectories (``cost_ratio_mean``,
``_std``, ``_median``): a failed run's cost measures how badly it fell, not how well it
controlled, and a single blow-up would dominate a mean. ``cost_ratio_median_all``
covers every trajectory (failures included) for completeness.

The tables are data only (rows of counts, rates and Wilson 95 % intervals); the report
stage renders them beside the thesis's published numbers.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from rwip.evaluation.stats import ratio_summary, wilson_interval

TABLE_COLUMNS = ("table", "policy", "role", "set", "n", "successes", "failures", "success_rate",
                 "success_ci_low", "success_ci_high", "failure_rate", "failure_ci_low", "failure_ci_high",
                 "cost_ratio_mean", "cost_ratio_std")


def group_stats(df: pd.DataFrame) -> dict[str, Any]:
    """Statistics of one policy on one set.

    Parameters
    ----------
    df : pandas.DataFrame
        Rows of :func:`rwip.evaluation.rollout.evaluate_policy` for one (policy, set).

    Returns
    -------
    dict
        ``n, successes, success_rate, success_ci_low, success_ci_high``,
        ``cost_ratio_{mean,std,median}`` (successful runs), ``cost_ratio_n``,
        ``cost_ratio_median_all``, ``blown_up``, ``speed_limited_traj`` (trajectories where
        the speed limit cut), ``speed_limit_time_mean_s``, ``saturation_time_mean_s``,
        ``max_phidot_max``.
    """
    n = int(len(df))
    k = int(df["success"].sum())
    lo, hi = wilson_interval(k, n)
    ok = ratio_summary(df.loc[df["success"], "cost_ratio"].to_numpy())
    every = df["cost_ratio"].to_numpy(dtype=float)
    return {
        "n": n,
        "successes": k,
        "success_rate": k / n,
        "success_ci_low": lo,
        "success_ci_high": hi,
        "cost_ratio_mean": ok["mean"],
        "cost_ratio_std": ok["std"],
        "cost_ratio_median": ok["median"],
        "cost_ratio_n": ok["n"],
        # A blown-up run's ratio is inf: the median of all still exists while most succeed.
        "cost_ratio_median_all": float(np.median(every)) if n else float("nan"),
        "blown_up": int(df["blown_up"].sum()),
        "speed_limited_traj": int(df["speed_limited"].sum()),
        "speed_limit_time_mean_s": float(df["speed_limit_time"].mean()),
        "saturation_time_mean_s": float(df["saturation_time"].mean()),
        "max_phidot_max": float(df["max_phidot"].max()),
    }


def summarize(results: pd.DataFrame) -> dict[str, dict[str, dict[str, Any]]]:
    """``{policy: {set: group_stats}}`` in the order policies and sets first appear."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for policy in results["policy"].unique():
        sub = results[results["policy"] == policy]
        out[str(policy)] = {str(s): group_stats(sub[sub["set"] == s]) for s in sub["set"].unique()}
    return out


def _row(table: str, policy: str, role: str, set_name: str, df: pd.DataFrame) -> dict[str, Any]:
    n = int(len(df))
    k = int(df["success"].sum())
    s_lo, s_hi = wilson_interval(k, n)
    f_lo, f_hi = wilson_interval(n - k, n)
    cr = ratio_summary(df.loc[df["success"], "cost_ratio"].to_numpy())
    return {
        "table": table, "policy": policy, "role": role, "set": set_name, "n": n, "successes": k,
        "failures": n - k, "success_rate": k / n, "success_ci_low": s_lo, "success_ci_high": s_hi,
        "failure_rate": (n - k) / n, "failure_ci_low": f_lo, "failure_ci_high": f_hi,
        "cost_ratio_mean": cr["mean"], "cost_ratio_std": cr["std"],
    }


def thesis_tables(results: pd.DataFrame, roles: Any, sets: list[str], table_n: int,
                  baselines: tuple[str, ...] = ("free", "lqr", "ocp_replay", "mpc")) -> dict[str, pd.DataFrame]:
    """Rows of Tables 4.2, 4.3 (failures over the first ``table_n``) and 4.4 (successes
    over every evaluated trajectory).

    Parameters
    ----------
    results : pandas.DataFrame
        Per-trajectory results (``policy, set, traj_id, success, cost_ratio`` ...), each
        (policy, set) in test-set order.
    roles : EvaluateRoles
        ``nominal_nn``, ``rnn_nn``, ``robust_nn`` policy names.
    sets : list of str
        Parameter sets in column order (``nominal``, ``perturbed``).
    table_n : int
        Trajectories of Tables 4.2/4.3 (the first ones of each set).
    baselines : tuple of str
        Policies shown as extra ``baseline`` rows.

    Returns
    -------
    dict of str to pandas.DataFrame
        ``table_4_2``, ``table_4_3``, ``table_4_4`` with :data:`TABLE_COLUMNS`; a role
        whose policy was not evaluated has no row (the report says so). Rows with
        ``role`` ``baseline`` (and ``other`` in 4.4: every further evaluated policy) go
        beyond the thesis. A baseline run on fewer trajectories (MPC) shows its own ``n``.
    """
    evaluated = list(results["policy"].unique())

    def rows(table: str, main: list[tuple[str, str]], n_max: int | None, others: bool) -> pd.DataFrame:
        listed = [(p, r) for p, r in main if p in evaluated]
        named = {p for p, _ in listed}
        listed += [(p, "baseline") for p in baselines if p in evaluated and p not in named]
        if others:
            named |= {p for p, _ in listed}
            listed += [(p, "other") for p in evaluated if p not in named]
        out = []
        for policy, role in listed:
            for s in sets:
                df = results[(results["policy"] == policy) & (results["set"] == s)]
                if n_max is not None:
                    df = df.iloc[:n_max]
                if len(df):
                    out.append(_row(table, policy, role, s, df))
        return pd.DataFrame(out, columns=list(TABLE_COLUMNS))

    return {
        "table_4_2": rows("4.2", [(roles.nominal_nn, "nominal_nn")], table_n, others=False),
        "table_4_3": rows("4.3", [(roles.rnn_nn, "rnn_nn")], table_n, others=False),
        "table_4_4": rows("4.4", [(roles.nominal_nn, "nominal_nn"), (roles.robust_nn, "robust_nn")], None, others=True),
    }


__all__ = ["group_stats", "summarize", "thesis_tables", "TABLE_COLUMNS"]
