"""What every OCP solver shares: :class:`OcpResult` and the front end :class:`OcpSolver`.

:class:`OcpSolver` checks the inputs, makes the initial guess (LQR rollout or zero),
runs a subclass's ``_solve`` (and its fallback on a failed solve), turns exceptions into
failed results, re-raises signals (:mod:`rwip.interrupts`) and scores the returned
trajectory. The solvers themselves: :mod:`rwip.ocp.solver` (IPOPT, SQP + HPIPM) and
:mod:`rwip.ocp.naive` (the benchmark baseline).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from rwip import interrupts
from rwip.criteria import trajectory_cost
from rwip.errors import ConfigError
from rwip.ocp.guess import lqr_rollout_guess
from rwip.ocp.problem import OcpProblem, WindowBox
from rwip.ocp.transcription import NX
from rwip.plant import N_PARAMS, Plant, PlantParams
from rwip.policies.base import lqr_gain


@dataclass
class OcpResult:
    """One solve.

    Attributes
    ----------
    x : ndarray, (N + 1, 6)
        Optimal states, ``x[0]`` = the initial state; rad, rad/s.
    u : ndarray, (N, 2)
        Optimal currents, A (zero-order hold on each interval).
    cost : float
        ``trajectory_cost(x, u, Q, R, dt)`` of the returned trajectory.
    status : str
        The solver's return status (``Solve_Succeeded``, ``Maximum_Iterations_Exceeded``,
        ``exception: …`` …).
    success : bool
        The solver reports convergence.
    iterations : int
        Solver iterations.
    solve_time : float
        Wall time of the solve including the initial guess, s.
    constraint_violation : float
        Largest shooting gap or bound violation of the returned trajectory.
    fallback : bool
        The Gauss–Newton solve did not converge and the exact-Hessian solve (from its
        last iterate) produced this result; ``iterations`` counts both.
    """

    x: np.ndarray
    u: np.ndarray
    cost: float
    status: str
    success: bool
    iterations: int
    solve_time: float
    constraint_violation: float
    fallback: bool = False


def _param_vector(params: PlantParams | np.ndarray) -> np.ndarray:
    """The plant parameter vector (N_PARAMS,), checked."""
    vec = params.to_vector() if isinstance(params, PlantParams) else np.asarray(params, float).ravel()
    if vec.shape != (N_PARAMS,):
        raise ValueError(f"plant parameter vector must have shape ({N_PARAMS},), got {vec.shape}")
    return vec


def _x0_vector(x0: np.ndarray) -> np.ndarray:
    """The initial state (6,), rad and rad/s, checked."""
    x0 = np.asarray(x0, float).ravel()
    if x0.shape != (NX,):
        raise ValueError(f"x0 must have shape ({NX},), got {x0.shape}")
    return x0


class OcpSolver:
    """Common front end: guesses, results, bookkeeping. Subclasses implement ``_solve``.

    Parameters
    ----------
    problem : OcpProblem
    guess : {"lqr", "zero"}
        Initial guess used when ``solve`` gets none (``ocp.guess``).
    """

    name = "base"
    #: Whether ``solve`` accepts a :class:`WindowBox`.
    takes_box = True

    def __init__(self, problem: OcpProblem, guess: str) -> None:
        if guess not in ("lqr", "zero"):
            raise ConfigError("ocp.guess", f"must be 'lqr' or 'zero' (got {guess!r})")
        self.problem = problem
        self.guess_kind = guess
        self._plant = Plant()
        self._terminal_cache: dict[bytes, np.ndarray] = {}

    # ------------------------------------------------------------------ public
    def initial_guess(self, x0: np.ndarray, params: PlantParams | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The default guess for ``x0``: ``x`` (N + 1, 6), ``u`` (N, 2)."""
        n = self.problem.n_steps
        if self.guess_kind == "zero":
            return np.zeros((n + 1, 6)), np.zeros((n, 2))
        return lqr_rollout_guess(self.problem, x0, params, self._plant)

    def solve(
        self,
        x0: np.ndarray,
        params: PlantParams | np.ndarray,
        guess: tuple[np.ndarray, np.ndarray] | None = None,
        box: WindowBox | None = None,
    ) -> OcpResult:
        """Solve the OCP from ``x0`` for one plant.

        Parameters
        ----------
        x0 : ndarray, (6,)
            Initial state, rad and rad/s.
        params : PlantParams or ndarray, (N_PARAMS,)
            The plant.
        guess : (ndarray (N + 1, 6), ndarray (N, 2)), optional
            Warm start; the configured default guess otherwise.
        box : WindowBox, optional
            Also bound the final window's angles and rates (the same compiled solver:
            only the variable bounds change). An infeasible box gives ``success``
            False with IPOPT's status (e.g. ``Infeasible_Problem_Detected``).

        Returns
        -------
        OcpResult
            Never raises on a failed solve: ``success`` is False and ``status`` says why.
        """
        x0 = _x0_vector(x0)
        pvec = _param_vector(params)
        n = self.problem.n_steps
        if box is not None and not self.takes_box:
            raise ConfigError("ocp.solver", f"{self.name} takes no window box; use ipopt_gn, ipopt_exact or sqp_hpipm")
        t0 = time.perf_counter()
        if guess is None:
            gx, gu = self.initial_guess(x0, pvec)
        else:
            gx, gu = (np.asarray(g, float) for g in guess)
            if gx.shape != (n + 1, 6) or gu.shape != (n, 2):
                raise ValueError(f"guess must be (x ({n + 1}, 6), u ({n}, 2)), got {gx.shape}, {gu.shape}")
        fallback = False
        # CasADi catches a signal's exception inside IPOPT and calls it a failed solve:
        # a signal received during the call is raised again here (rwip.interrupts).
        mark = interrupts.mark()
        try:
            x, u, status, success, iters = self._solve(x0, pvec, gx, gu, box)
            interrupts.raise_since(mark)  # not a failure to retry with the fallback
            if not success and self._fallback_solver() is not None:
                # Gauss-Newton drops the constraints' curvature; near some optima that
                # makes IPOPT cycle at a tiny barrier. The exact Hessian finishes from
                # the last iterate in ~20 iterations (docs/ocp.md).
                fx, fu, status, success, more = self._fallback_solver()._solve(x0, pvec, np.asarray(x),
                                                                               np.asarray(u), box)
                x, u, iters, fallback = fx, fu, iters + more, True
        except Exception as exc:  # noqa: BLE001 - a failed solve is data, not a crash
            x, u = gx.copy(), gu.copy()
            status, success, iters = f"exception: {str(exc).splitlines()[0][:200]}", False, 0
        interrupts.raise_since(mark)
        elapsed = time.perf_counter() - t0
        x = np.asarray(x, float)
        u = np.asarray(u, float)
        x[0] = x0
        return OcpResult(
            x=x, u=u,
            cost=float(trajectory_cost(x, u, self.problem.Q, self.problem.R, self.problem.dt)),
            status=status, success=bool(success), iterations=int(iters), solve_time=elapsed,
            constraint_violation=self.constraint_violation(x, u, pvec, box), fallback=fallback,
        )

    def _fallback_solver(self) -> "OcpSolver | None":
        """The solver that retries failed solves (none by default)."""
        return None

    def terminal_weight(self, pvec: np.ndarray) -> np.ndarray:
        """P (6, 6) of ``ocp.terminal=lqr``: the discrete Riccati solution of the plant's own
        linearisation at the upright with the optimisation's stage weights
        (``dt·objective_q``, ``dt·R``; one design per distinct plant, cached)."""
        key = np.asarray(pvec, float).tobytes()
        p = self._terminal_cache.get(key)
        if p is None:
            pr = self.problem
            a, b = self._plant.linearize(params=np.asarray(pvec, float))
            _, p = lqr_gain(a, b, pr.dt * np.diag(pr.objective_q), pr.dt * np.diag(pr.r_diag), pr.dt)
            if len(self._terminal_cache) > 4096:
                self._terminal_cache.clear()
            self._terminal_cache[key] = p = 0.5 * (p + p.T)
        return p

    def parameter(self, x0: np.ndarray, pvec: np.ndarray) -> np.ndarray:
        """The NLP parameter for one solve: ``[x0, plant vector, vec(P) if ocp.terminal=lqr]``."""
        if self.problem.terminal == "lqr":
            return np.concatenate([x0, pvec, self.terminal_weight(pvec).ravel(order="F")])
        return np.concatenate([x0, pvec])

    def warm(self) -> None:
        """Build everything a solve may need (e.g. a fallback's compiled library) now."""
        self._fallback_solver()

    def constraint_violation(self, x: np.ndarray, u: np.ndarray, params: PlantParams | np.ndarray,
                             box: WindowBox | None = None) -> float:
        """Largest shooting gap ``|F(x_k, u_k) − x_{k+1}|`` or bound violation (``box`` included)."""
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
            return float("inf")
        pr = self.problem
        pvec = _param_vector(params)
        h = pr.dt / pr.substeps
        xn = x[:-1]
        for _ in range(pr.substeps):
            xn = self._plant.step(xn, u, h, params=np.broadcast_to(pvec, (len(u), N_PARAMS)))
        gap = float(np.abs(xn - x[1:]).max(initial=0.0))
        worst = max(gap, pr.bound_violation(x, u))
        if box is not None:
            lo, hi = pr.window_box(box)
            worst = max(worst, float(np.max(np.maximum(x[1:] - hi, lo - x[1:]), initial=0.0)))
        return worst

    def _solve(self, x0, pvec, gx, gu, box):  # pragma: no cover - abstract
        raise NotImplementedError

