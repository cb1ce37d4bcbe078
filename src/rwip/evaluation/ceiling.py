"""The achievable ceiling: can the success criterion be met at all from a state on a plant?

A policy's success rate alone mixes two things: how good the policy is and how hard
the states are. On a soft or heavy plant some initial states cannot be brought to
rest within the 4 s by *any* admissible control (|i| ≤ 3 A, |φ̇| ≤ 300 rad/s). The
ceiling separates the two.

For each state the OCP of the data (same horizon, grid, RK4, Q, R and bounds) is
solved with the success criterion's final window imposed as state bounds
(:class:`rwip.ocp.problem.WindowBox`: |θ| ≤ ``tighten``·θ_max and |θ̇| ≤
``tighten``·θ̇_max on every sample with t ≥ T − window; the same compiled solver,
only the variable bounds change). The verdict:

``achievable``
    IPOPT converged, the shooting gaps and bounds hold to ``GAP_TOL``, and the
    solution's own states meet the (untightened) success criterion: a feasible
    control exists, and the solver shows one.
``infeasible``
    IPOPT reports the problem locally infeasible.
``undecided``
    No verdict within ``robustness.ceiling.max_cpu_time`` (or another failure).

Only ``achievable`` counts towards the ceiling, so the ceiling is a lower bound on what
is achievable: a certificate is a real trajectory, a missing one may be the solver's
fault. Any policy that succeeds from a state proves the state achievable; a state
where a policy succeeds but the ceiling found no certificate is a *ceiling miss*,
counted and reported by :mod:`rwip.evaluation.robustness`.

Why not the thesis's 4 s optimum: without a terminal cost its feedback fades over
the last second, and its state drifts out of the window on states that a slightly
different control settles (measured on mass 0, springs 0.8: 5 of 12 optima settle,
12 of 12 boxed solutions do, at the same cost to 0.1 %).

The solves are sharded like the OCP data (:class:`rwip.data.shards.ShardStore`:
atomic Parquet, resumable) and spread over Dask (:func:`rwip.parallel.map_tasks`).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import pandas as pd

from rwip.criteria import is_success
from rwip.data.shards import ShardStore, shard_ranges
from rwip.data.trajectories import PARAM_COLUMNS, X0_COLUMNS, steps_frame
from rwip.errors import ConfigError
from rwip.evaluation.protocols import KEY_COLUMNS, StateGroup
from rwip.ocp.problem import OcpProblem, WindowBox
from rwip.ocp.solver import cached_solver, solver_settings
from rwip.parallel import map_tasks

log = logging.getLogger(__name__)

#: Largest shooting gap or bound violation of a certificate (rad, rad/s, A).
GAP_TOL = 1e-5
#: IPOPT statuses that prove (local) infeasibility.
INFEASIBLE = ("Infeasible_Problem_Detected",)
VERDICTS = ("achievable", "infeasible", "undecided")


def select_states(groups: list[StateGroup], random_n: int, map_n: int) -> pd.DataFrame:
    """The states whose ceiling is solved: the first ``random_n`` of each random set
    and the first ``map_n`` of each map cell.

    Returns
    -------
    DataFrame
        :data:`rwip.evaluation.protocols.KEY_COLUMNS`, ``x0_*`` and ``p_*``, one row
        per state, in group order; ``ceiling_id`` numbers the rows.
    """
    frames = []
    for g in groups:
        n = random_n if g.protocol == "random" else map_n
        if n:
            f = g.head(min(n, len(g))).frame()
            frames.append(f[[*KEY_COLUMNS, *X0_COLUMNS, *PARAM_COLUMNS]])
    if not frames:
        return pd.DataFrame(columns=["ceiling_id", *KEY_COLUMNS, *X0_COLUMNS, *PARAM_COLUMNS])
    out = pd.concat(frames, ignore_index=True)
    out.insert(0, "ceiling_id", np.arange(len(out), dtype=np.int64))
    return out


@dataclass(frozen=True)
class CeilingSpec:
    """Everything the ceiling solves depend on.

    Attributes
    ----------
    states : DataFrame
        :func:`select_states`.
    problem : OcpProblem
        The data's OCP.
    solver : dict
        Solver settings for :func:`rwip.ocp.solver.cached_solver`.
    box : WindowBox
        The criterion's window as bounds (tightened).
    criterion : dict
        ``window``, ``theta_max``, ``thetadot_max``, ``blowup`` (``evaluate.success``).
    shard_size : int
    """

    states: pd.DataFrame
    problem: OcpProblem
    solver: dict
    box: WindowBox
    criterion: dict
    shard_size: int

    def manifest(self) -> dict[str, Any]:
        """What the shards depend on (not the worker count)."""
        digest = pd.util.hash_pandas_object(self.states, index=False).to_numpy()
        return {"n": int(len(self.states)), "states_hash": ShardStore.fingerprint({"h": digest.tolist()}),
                "problem": list(self.problem.key()), "solver": self.solver,
                "box": [self.box.window, self.box.theta_max, self.box.thetadot_max, self.box.tighten],
                "criterion": self.criterion, "shard_size": self.shard_size}


def ceiling_spec(cfg: Any, groups: list[StateGroup]) -> CeilingSpec:
    """The :class:`CeilingSpec` of a validated configuration (``robustness.ceiling``, ``ocp``
    but ``ocp.terminal``, ``evaluate.success``) for the protocol ``groups``."""
    c = cfg.robustness.ceiling
    crit = cfg.evaluate.success
    ocp = cfg.ocp
    settings = solver_settings(ocp, max_cpu_time=c.max_cpu_time)
    if settings["solver"] == "opti_naive":
        raise ConfigError("ocp.solver", "the ceiling needs ipopt_gn, ipopt_exact or sqp_hpipm (opti_naive, the "
                          "benchmark baseline, takes no window box)")
    return CeilingSpec(
        # Feasibility does not depend on the cost's terminal weight nor on the expert's own
        # weights: the ceiling is a property of the plant, the bounds and the criterion, the
        # same whichever expert made the data, and its cost is the thesis's optimum.
        states=select_states(groups, c.random_n, c.map_n),
        problem=dataclasses.replace(OcpProblem.from_config(ocp), terminal="none", expert_Q=None), solver=settings,
        box=WindowBox(crit.window, crit.theta_max, crit.thetadot_max, tighten=c.tighten,
                      key="robustness.ceiling"),
        criterion=crit.model_dump(), shard_size=c.shard_size)


class _Criterion:
    def __init__(self, d: dict) -> None:
        self.__dict__.update(d)


def verdict(converged: bool, status: str, gap: float, settles: bool) -> str:
    """``achievable``, ``infeasible`` or ``undecided`` (module docstring)."""
    if converged and gap <= GAP_TOL and settles:
        return "achievable"
    if status in INFEASIBLE:
        return "infeasible"
    return "undecided"


def solve_ceiling_shard(index: int, problem: OcpProblem, settings: dict, box: WindowBox, criterion: dict,
                        rows: pd.DataFrame) -> tuple[int, pd.DataFrame, pd.DataFrame]:
    """Solve the boxed OCP for every row of one shard (runs in a Dask worker).

    Returns
    -------
    index : int
    steps : DataFrame
        The solutions, a steps table keyed by ``traj_id`` = ``ceiling_id``.
    meta : DataFrame
        ``ceiling_id``, :data:`KEY_COLUMNS`, ``verdict``, ``achievable``, ``status``,
        ``converged``, ``iterations``, ``solve_time`` (s), ``cost`` (of the boxed
        optimum) and ``constraint_violation``.
    """
    solver = cached_solver(problem, **settings)
    crit = _Criterion(criterion)
    n = problem.n_steps
    xs = np.empty((len(rows), n + 1, 6))
    us = np.empty((len(rows), n, 2))
    out = []
    x0s = rows[list(X0_COLUMNS)].to_numpy(float)
    ps = rows[list(PARAM_COLUMNS)].to_numpy(float)
    for j in range(len(rows)):
        res = solver.solve(x0s[j], ps[j], box=box)
        xs[j], us[j] = res.x, res.u
        settles = bool(is_success(res.x, problem.dt, crit))
        v = verdict(res.success, res.status, res.constraint_violation, settles)
        out.append({"verdict": v, "achievable": v == "achievable", "status": res.status,
                    "converged": res.success, "iterations": res.iterations, "solve_time": res.solve_time,
                    "cost": res.cost, "constraint_violation": res.constraint_violation})
    meta = pd.concat([rows[["ceiling_id", *KEY_COLUMNS]].reset_index(drop=True), pd.DataFrame(out)], axis=1)
    meta["iterations"] = meta["iterations"].astype("int64")
    meta["ceiling_id"] = meta["ceiling_id"].astype("int64")
    steps = steps_frame(rows["ceiling_id"].tolist(), xs, us, problem.dt)
    return index, steps, meta


def solve_ceiling(spec: CeilingSpec, store: ShardStore, client: Any | None = None,
                  on_shard: Callable[[int, pd.DataFrame], None] | None = None,
                  max_shards: int | None = None, overwrite: bool = False) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Solve every unfinished shard of ``spec`` into ``store`` and return all verdicts.

    Parameters
    ----------
    spec : CeilingSpec
    store : ShardStore
        ``data/ceiling`` (resumable; a changed spec starts over).
    client : distributed.Client, optional
    on_shard : callable, optional
        ``on_shard(index, meta)`` after each shard is written.
    max_shards : int, optional
        Stop after this many shards (an interrupted run, in tests).
    overwrite : bool
        ``shards.overwrite``: discard finished shards of another configuration.

    Returns
    -------
    meta : DataFrame
        One row per state of ``spec.states`` (finished shards only, if stopped early).
    run : dict
        ``shards``, ``shards_resumed``, ``solved_this_run``, ``solve_wall_s``.
    """
    with store.writer(spec.manifest()):
        return _solve_locked(spec, store, client, on_shard, max_shards, overwrite)


def _solve_locked(spec: CeilingSpec, store: ShardStore, client: Any | None,
                  on_shard: Callable[[int, pd.DataFrame], None] | None,
                  max_shards: int | None, overwrite: bool) -> tuple[pd.DataFrame, dict[str, Any]]:
    n = len(spec.states)
    store.prepare(spec.manifest(), overwrite)
    if n == 0:
        return pd.DataFrame(), {"shards": 0, "shards_resumed": 0, "solved_this_run": 0, "solve_wall_s": 0.0}
    ranges = shard_ranges(n, spec.shard_size)
    store.repair(ranges)
    done = store.finished()
    todo = [i for i in range(len(ranges)) if i not in done]
    log.info("ceiling: %d states in %d shards, %d shards done", n, len(ranges), len(done))
    fingerprint = store.fingerprint(spec.manifest())
    solved = 0
    t0 = time.perf_counter()

    def handle(out: tuple[int, pd.DataFrame, pd.DataFrame]) -> None:
        nonlocal solved
        index, steps, meta = out
        store.write(index, steps, meta.rename(columns={"ceiling_id": "traj_id"}))
        solved += len(meta)
        log.info("ceiling shard %d/%d: %d of %d achievable", index + 1, len(ranges), int(meta["achievable"].sum()),
                 len(meta))
        if on_shard is not None:
            on_shard(index, meta)

    work = ((f"ceiling-{i}-{fingerprint}",
             (i, spec.problem, spec.solver, spec.box, spec.criterion, spec.states.iloc[ranges[i].start:ranges[i].stop]))
            for i in todo)
    map_tasks(solve_ceiling_shard, work, handle, client, max_results=max_shards)
    wall = time.perf_counter() - t0
    complete = len(store.finished()) == len(ranges)
    meta = store.read_meta(expect_n=n if complete else None).rename(columns={"traj_id": "ceiling_id"})
    return meta, {"shards": len(ranges), "shards_resumed": len(done), "solved_this_run": solved,
                  "solve_wall_s": round(wall, 3), "complete": complete}


def ceiling_metrics(meta: pd.DataFrame) -> dict[str, Any]:
    """Verdict counts and solve times, overall and per protocol."""
    out: dict[str, Any] = {"n": int(len(meta))}
    if len(meta) == 0:
        return out
    t = meta["solve_time"].to_numpy(float)
    out.update({v: int((meta["verdict"] == v).sum()) for v in VERDICTS})
    out.update({"solve_time_median_s": float(np.median(t)), "solve_time_p90_s": float(np.percentile(t, 90)),
                "solve_time_total_s": float(t.sum()), "iterations_median": float(meta["iterations"].median())})
    for protocol, part in meta.groupby("protocol", sort=False):
        out[str(protocol)] = {"n": int(len(part)), **{v: int((part["verdict"] == v).sum()) for v in VERDICTS},
                              "solve_time_median_s": float(part["solve_time"].median())}
    return out


__all__ = ["select_states", "CeilingSpec", "ceiling_spec", "solve_ceiling_shard", "solve_ceiling", "ceiling_metrics", "verdict",
           "GAP_TOL", "VERDICTS"]
