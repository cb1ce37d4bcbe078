"""Rules that keep an OCP trajectory for training and testing (``conf/filter``).

The thesis filters its 8000 nominal and 15000 perturbed OCP trajectories "with some
threshold" and keeps about 5300 and 8000 (§4.2.1) without saying which. Our rules,
applied in this order (each counted on what the previous ones kept, and also alone):

``converged`` (``filter.require_converged``)
    IPOPT reported convergence (``success``); a non-converged iterate is not an optimum.
``constraints`` (``filter.max_constraint_violation``)
    Largest shooting gap or bound violation ≤ the threshold (rad/s, A units of the
    bounds): the trajectory is one the plant can actually follow.
``final`` (``filter.final``)
    Settled near upright at the end of the horizon: |θ1|, |θ2| ≤ theta_max and
    |θ̇1|, |θ̇2| ≤ thetadot_max on every sample of the final window. This is exactly the
    evaluation's success criterion (:func:`rwip.criteria.window_ok`, the one
    definition of both), so every test initial state is one where the OCP itself
    succeeds and a policy's success is judged by the same rule as the data.
``cost_outlier`` (``filter.cost_outlier_mad``, null to disable)
    log J ≤ median + k·MAD of log J over the trajectories still kept (an upper outlier
    is a local optimum or a near-failure that the previous rules did not catch).

Measured kept fractions are in ``docs/ocp.md``; in our runs the final-state rule does
almost all of the rejecting (while planning, no sampled state was found infeasible).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from rwip.criteria import window_ok
from rwip.errors import DataError

RULES: tuple[str, ...] = ("converged", "constraints", "final", "cost_outlier")

RULE_TEXT: dict[str, str] = {
    "converged": "solver reported convergence",
    "constraints": "max shooting gap / bound violation <= filter.max_constraint_violation",
    "final": "settled in the final window (filter.final, = evaluation success criterion)",
    "cost_outlier": "log cost <= median + filter.cost_outlier_mad * MAD",
}


def settled(x: np.ndarray, dt: float, final: Any) -> np.ndarray:
    """The ``final`` rule on states ``x`` (B, N + 1, 6): bool (B,)."""
    return window_ok(x, dt, final.window, final.theta_max, final.thetadot_max, key="filter.final.window")


@dataclass
class FilterResult:
    """Per-trajectory verdicts and the rules table.

    Attributes
    ----------
    keep : ndarray of bool, (B,)
        In the order of the metadata given.
    passes : DataFrame
        One bool column per rule (the rule alone), indexed like the metadata.
    table : DataFrame
        ``rule, description, enabled, failed_alone, rejected, remaining``: ``rejected``
        counts trajectories removed by the rule after the rules before it.
    """

    keep: np.ndarray
    passes: pd.DataFrame
    table: pd.DataFrame


def apply_rules(meta: pd.DataFrame, settled_flags: np.ndarray, flt: Any) -> FilterResult:
    """Apply the rules of ``flt`` (``cfg.filter``).

    Parameters
    ----------
    meta : DataFrame
        Generation metadata (``success``, ``constraint_violation``, ``cost``).
    settled_flags : ndarray of bool, (B,)
        :func:`settled` of each trajectory, same order as ``meta``.
    flt : FilterSection
    """
    for col in ("success", "constraint_violation", "cost"):
        if col not in meta.columns:
            raise DataError(f"OCP metadata lacks column {col!r}")
    b = len(meta)
    passes = pd.DataFrame(index=meta.index)
    enabled = {
        "converged": bool(flt.require_converged),
        "constraints": True,
        "final": True,
        "cost_outlier": flt.cost_outlier_mad is not None,
    }
    cost = meta["cost"].to_numpy(float)
    passes["converged"] = meta["success"].to_numpy(bool) if enabled["converged"] else np.ones(b, bool)
    viol = meta["constraint_violation"].to_numpy(float)
    passes["constraints"] = np.isfinite(viol) & (viol <= flt.max_constraint_violation) & np.isfinite(cost)
    passes["final"] = np.asarray(settled_flags, bool)
    keep = np.ones(b, bool)
    rejected = {}
    for rule in ("converged", "constraints", "final"):
        new = keep & passes[rule].to_numpy()
        rejected[rule] = int(keep.sum() - new.sum())
        keep = new
    # The outlier rule's statistics come from what the other rules kept.
    if enabled["cost_outlier"] and keep.sum() >= 3:
        logc = np.log(np.maximum(cost, 1e-300))
        med = np.median(logc[keep])
        mad = np.median(np.abs(logc[keep] - med))
        passes["cost_outlier"] = logc <= med + flt.cost_outlier_mad * max(mad, 1e-12)
    else:
        passes["cost_outlier"] = np.ones(b, bool)
    new = keep & passes["cost_outlier"].to_numpy()
    rejected["cost_outlier"] = int(keep.sum() - new.sum())
    keep = new
    remaining = b
    rows = []
    for rule in RULES:
        remaining -= rejected[rule]
        rows.append({
            "rule": rule, "description": RULE_TEXT[rule], "enabled": enabled[rule],
            "failed_alone": int((~passes[rule].to_numpy()).sum()), "rejected": rejected[rule],
            "remaining": remaining,
        })
    return FilterResult(keep=keep, passes=passes, table=pd.DataFrame(rows))
