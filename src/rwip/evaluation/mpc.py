"""The MPC reference on every core: its episodes run as Dask tasks, one episode each.

MPC is the only expensive policy of the evaluation (thesis scale: 20 + 20 episodes of
400 solves, ~7 of the evaluate stage's ~8 min on one core; the robustness stage runs
10 + 10). Its episodes do not depend on each other, so each is a task for the same Dask
client the OCP data use (:mod:`rwip.parallel`): a worker builds the MPC's solver once
(:func:`rwip.ocp.solver.cached_solver`, the compiled library loads from the cache) and
runs the episode's receding-horizon loop.

Every episode is simulated alone, also without a client, so the rows do not depend on
how many workers there are or on the order they finish in (tested: in-process and a
2-worker LocalCluster give bitwise the same rollouts).
"""

from __future__ import annotations

import contextlib
import uuid
from dataclasses import dataclass
from typing import Any, Iterator

import numpy as np

from rwip.errors import ConfigError
from rwip.evaluation.rollout import RolloutSettings, rollout
from rwip.parallel import map_tasks
from rwip.plant.simulate import SimulationResult


@dataclass(frozen=True)
class MpcSpec:
    """What an MPC episode needs, as plain data a worker can rebuild the solver from.

    Attributes
    ----------
    problem : OcpProblem
        The receding-horizon OCP (``evaluate.mpc.horizon``).
    solver : dict
        :func:`rwip.ocp.solver.solver_settings` of ``ocp``, with ``evaluate.mpc.max_cpu_time``.
    recompute_every : int
        Control periods between re-solves (``evaluate.mpc.recompute_every``).
    """

    problem: Any
    solver: dict
    recompute_every: int


def _grid_multiple(value: float, step: float) -> bool:
    n = round(value / step)
    return n >= 1 and abs(n * step - value) <= 1e-9 * max(1.0, value)


def mpc_spec(cfg: Any) -> MpcSpec:
    """The MPC of ``cfg.evaluate.mpc`` on the ``cfg.ocp`` problem.

    Raises
    ------
    ConfigError
        ``evaluate.mpc.horizon`` is not a multiple of ``ocp.dt``, or the OCP solver is
        not installed (``evaluate.policies``).
    """
    mpc, ocp = cfg.evaluate.mpc, cfg.ocp
    if not _grid_multiple(mpc.horizon, ocp.dt):
        raise ConfigError("evaluate.mpc.horizon", f"({mpc.horizon}) must be a multiple of ocp.dt ({ocp.dt})")
    try:
        from rwip.ocp import OcpProblem
        from rwip.ocp.solver import solver_settings
    except ImportError as exc:
        raise ConfigError("evaluate.policies", f"'mpc' needs the OCP solver (rwip.ocp): {exc}") from None
    return MpcSpec(OcpProblem.from_config(ocp, horizon=mpc.horizon),
                   solver_settings(ocp, max_cpu_time=mpc.max_cpu_time), int(mpc.recompute_every))


def mpc_solver(spec: MpcSpec) -> Any:
    """The spec's solver, built once per process."""
    from rwip.ocp.solver import cached_solver

    return cached_solver(spec.problem, **spec.solver)


def run_episode(spec: MpcSpec, x0: np.ndarray, params: np.ndarray, settings: RolloutSettings,
                model: np.ndarray | None = None) -> tuple[SimulationResult, dict[str, Any]]:
    """One MPC episode (runs in a Dask worker, or here).

    Parameters
    ----------
    x0 : ndarray, (6,)
        rad and rad/s.
    params : ndarray, (N_PARAMS,)
        The episode's true plant.
    model : ndarray, (N_PARAMS,), optional
        The plant the MPC plans on; default ``params`` (the oracle that knows the plant).

    Returns
    -------
    result : SimulationResult
        One episode (B = 1).
    solves : dict
        ``solve_times``, ``wall_times`` (s, one per solve), ``n_failed``.
    """
    from rwip.policies.mpc import MpcPolicy

    p = np.asarray(params, dtype=float)[None]
    planned = p if model is None else np.asarray(model, dtype=float)[None]
    policy = MpcPolicy(mpc_solver(spec), planned, spec.recompute_every)
    result = rollout(policy, np.asarray(x0, dtype=float)[None], p, settings)
    return result, {"solve_times": list(policy.solve_times), "wall_times": list(policy.wall_times),
                    "n_failed": int(policy.n_failed)}


def _indexed_episode(b: int, spec: MpcSpec, x0: np.ndarray, params: np.ndarray, settings: RolloutSettings,
                     model: np.ndarray | None) -> tuple[int, SimulationResult, dict[str, Any]]:
    return (b, *run_episode(spec, x0, params, settings, model))


def mpc_rollout(spec: MpcSpec, x0: np.ndarray, params: np.ndarray, settings: RolloutSettings,
                client: Any | None = None, model: np.ndarray | None = None) -> tuple[SimulationResult, dict[str, Any]]:
    """Every MPC episode, on ``client``'s workers (here, one after another, without one).

    Parameters
    ----------
    x0 : ndarray, (B, 6)
    params : ndarray, (B, N_PARAMS)
        The true plant of each episode.
    client : distributed.Client, optional
    model : ndarray, (B, N_PARAMS), optional
        The plant each episode's MPC plans on (a certainty-equivalent controller with a
        wrong model); default ``params``.

    Returns
    -------
    result : SimulationResult
        The B episodes in input order.
    timing : dict
        :func:`rwip.policies.mpc.solve_timing` of all their solves.
    """
    from rwip.policies.mpc import solve_timing

    x0 = np.atleast_2d(np.asarray(x0, dtype=float))
    params = np.atleast_2d(np.asarray(params, dtype=float))
    if len(x0) == 0 or len(x0) != len(params):
        raise ValueError(f"mpc_rollout needs one plant per initial state and at least one episode: "
                         f"got {len(x0)} states and {len(params)} plants")
    if model is not None:
        model = np.atleast_2d(np.asarray(model, dtype=float))
        if model.shape != params.shape:
            raise ValueError(f"mpc_rollout needs one planning model per episode: got {model.shape} for plants "
                             f"of shape {params.shape}")
    if client is not None:
        mpc_solver(spec).warm()  # compile the libraries here once, before any worker loads them
    parts: list[Any] = [None] * len(x0)

    def keep(out: tuple[int, SimulationResult, dict[str, Any]]) -> None:
        parts[out[0]] = out[1:]

    run = uuid.uuid4().hex[:8]  # task keys unique per call: a client may serve several
    tasks = ((f"mpc-{run}-{b}", (b, spec, x0[b], params[b], settings, None if model is None else model[b]))
             for b in range(len(x0)))
    map_tasks(_indexed_episode, tasks, keep, client)
    results = [r for r, _ in parts]
    joined = SimulationResult(
        t=results[0].t, **{f: np.concatenate([getattr(r, f) for r in results]) for f in ("x", "u", "u_cmd",
                                                                                          "speed_limited")})
    solves = {"solve_times": [t for _, s in parts for t in s["solve_times"]],
              "wall_times": [t for _, s in parts for t in s["wall_times"]],
              "n_failed": sum(s["n_failed"] for _, s in parts)}
    return joined, solve_timing(**solves)


@contextlib.contextmanager
def mpc_client(parallel: Any, episodes: int) -> Iterator[Any | None]:
    """The Dask client MPC episodes run on, or None where there is nothing to share out:
    at most one episode, or one local worker (``parallel.n_workers: 1``)."""
    from rwip.parallel import dask_client, default_workers

    local_one = not parallel.scheduler and (parallel.n_workers or default_workers()) == 1
    if episodes <= 1 or local_one:
        yield None
        return
    with dask_client(parallel) as client:
        yield client


__all__ = ["MpcSpec", "mpc_spec", "mpc_solver", "run_episode", "mpc_rollout", "mpc_client"]
