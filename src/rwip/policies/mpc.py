"""Receding-horizon MPC with the project's OCP solver: the gold-standard reference.

Every ``recompute_every`` control periods each episode solves the OCP (shorter
horizon, same dynamics, cost and bounds as the data-generating OCP) from its measured
state on its own plant parameters — the MPC knows the true plant, which is what makes
it a reference and not a competitor — and applies the first current(s) of the plan.
The previous plan, shifted by the steps elapsed and with its first state replaced by
the measurement, warm-starts the next solve.

It is slow (one NLP per episode per re-solve); :attr:`MpcPolicy.solve_times` keeps
the solver's timing for the report.
"""

from __future__ import annotations

import time
from typing import Any, Protocol

import numpy as np

from rwip.plant.params import N_PARAMS
from rwip.policies.base import Policy


class _Result(Protocol):
    x: np.ndarray
    u: np.ndarray
    success: bool
    solve_time: float


class OcpSolverLike(Protocol):
    """What :class:`MpcPolicy` needs of a solver (:func:`rwip.ocp.build_solver`)."""

    def solve(self, x0: np.ndarray, params: np.ndarray, guess: Any = None) -> _Result: ...


def shift_plan(x: np.ndarray, u: np.ndarray, steps: int, x_now: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shift a plan by ``steps`` intervals for a warm start.

    Parameters
    ----------
    x : ndarray, (N + 1, 6)
        Planned states.
    u : ndarray, (N, 2)
        Planned currents, A.
    steps : int
        Intervals elapsed since the plan was made (1 <= steps <= N).
    x_now : ndarray, (6,)
        Measured state, which replaces the first planned state.

    Returns
    -------
    x, u : ndarray, (N + 1, 6) and (N, 2)
        The tail of the plan, padded by repeating its last state and current.
    """
    xs = np.concatenate([x[steps:], np.repeat(x[-1:], steps, axis=0)])
    us = np.concatenate([u[steps:], np.repeat(u[-1:], steps, axis=0)])
    xs[0] = x_now
    return xs, us


class MpcPolicy(Policy):
    """Receding-horizon control of B episodes, each on its own plant parameters.

    Parameters
    ----------
    solver : OcpSolverLike
        Built once (``build_solver(OcpProblem.from_config(cfg.ocp, horizon=...), cfg.ocp)``);
        ``solve(x0 (6,), params (N_PARAMS,), guess)`` returns a plan with ``x``
        (N + 1, 6), ``u`` (N, 2), ``success`` and ``solve_time`` (s).
    params : ndarray, (B, N_PARAMS)
        Plant parameters of each episode (the true plant of each test trajectory).
    recompute_every : int
        Control periods between re-solves; in between the plan's next currents are
        applied open loop.
    name : str
        Label in tables.

    Attributes
    ----------
    solve_times : list of float
        Solver-reported time of every solve, s.
    wall_times : list of float
        Wall time of every solve call, s (includes the Python around the solver).
    n_solves, n_failed : int
        Solves made and solves that did not report success (their last iterate is
        still applied: it satisfies the bounds and is the best plan available).
    """

    def __init__(self, solver: OcpSolverLike, params: np.ndarray, recompute_every: int = 1, name: str = "mpc") -> None:
        p = np.asarray(params, dtype=float)
        if p.ndim != 2 or p.shape[1] != N_PARAMS:
            raise ValueError(f"MpcPolicy: params must have shape (B, {N_PARAMS}), got {p.shape}")
        if recompute_every < 1:
            raise ValueError(f"MpcPolicy: recompute_every must be >= 1, got {recompute_every}")
        self.solver = solver
        self.params = p
        self.recompute_every = int(recompute_every)
        self.name = name
        self.solve_times: list[float] = []
        self.wall_times: list[float] = []
        self.n_solves = 0
        self.n_failed = 0
        self._plans: list[tuple[np.ndarray, np.ndarray] | None] = []
        self._k = 0

    def reset(self, batch: int) -> None:
        if batch != self.params.shape[0]:
            raise ValueError(f"MpcPolicy: reset({batch}) but params hold {self.params.shape[0]} episodes")
        super().reset(batch)
        self._plans = [None] * batch
        self._k = 0
        self.solve_times, self.wall_times = [], []
        self.n_solves = self.n_failed = 0

    def _solve(self, b: int, x_now: np.ndarray) -> None:
        plan = self._plans[b]
        guess = None if plan is None else shift_plan(plan[0], plan[1], self.recompute_every, x_now)
        t0 = time.perf_counter()
        res = self.solver.solve(x_now, self.params[b], guess=guess)
        self.wall_times.append(time.perf_counter() - t0)
        self.solve_times.append(float(res.solve_time))
        self.n_solves += 1
        ok = bool(res.success)
        u = np.asarray(res.u, dtype=float)
        x = np.asarray(res.x, dtype=float)
        if not ok:
            self.n_failed += 1
        if not (np.isfinite(u).all() and np.isfinite(x).all()):
            # A solver that returned garbage leaves the previous plan (shifted) in force;
            # with no previous plan there is nothing better than zero current.
            if guess is not None:
                x, u = guess
            else:
                x, u = np.repeat(x_now[None], u.shape[0] + 1, axis=0), np.zeros_like(u)
        self._plans[b] = (x, u)

    def act(self, x: np.ndarray) -> np.ndarray:
        xs = np.atleast_2d(np.asarray(x, dtype=float))
        offset = self._k % self.recompute_every
        out = np.empty((xs.shape[0], 2))
        for b in range(xs.shape[0]):
            # Plans are made at multiples of recompute_every, so the clock's offset is
            # the index into the current plan.
            if offset == 0:
                self._solve(b, xs[b])
            _, u = self._plans[b]
            out[b] = u[min(offset, u.shape[0] - 1)]
        self._k += 1
        return out

    def timing(self) -> dict[str, float | int]:
        """:func:`solve_timing` of this policy's solves."""
        return solve_timing(self.solve_times, self.wall_times, self.n_failed)


def solve_timing(solve_times: list[float], wall_times: list[float], n_failed: int) -> dict[str, float | int]:
    """Solve statistics of an MPC run: count, failures, mean / median / max solver time (s)
    and mean wall time per solve call (s)."""
    t = np.asarray(solve_times) if solve_times else np.array([np.nan])
    w = np.asarray(wall_times) if wall_times else np.array([np.nan])
    return {
        "n_solves": len(solve_times),
        "n_failed": int(n_failed),
        "solve_time_mean_s": float(np.mean(t)),
        "solve_time_median_s": float(np.median(t)),
        "solve_time_max_s": float(np.max(t)),
        "wall_per_solve_mean_s": float(np.mean(w)),
    }


__all__ = ["MpcPolicy", "shift_plan", "solve_timing", "OcpSolverLike"]
