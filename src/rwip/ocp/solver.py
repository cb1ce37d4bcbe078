"""Solvers for :class:`rwip.ocp.problem.OcpProblem`, built once, parametric in x0 and plant.

Transcription: multiple shooting. The decision vector interleaves the stages,
``w = [u_0, x_1, u_1, x_2, …, u_{N-1}, x_N]`` (8 N entries), so the KKT matrix is
banded; the equality constraints are the shooting gaps
``g_k = F(x_k, u_k, p) − x_{k+1}`` with ``x_0`` the parameter. The NLP parameter is
``[x0 (6), plant parameter vector (N_PARAMS)]``: one solver (one compiled library)
serves every initial state and every nominal or perturbed plant.

Solver configurations (``ocp.solver``), chosen by measurement (``benchmarks/ocp.py``,
``docs/ocp.md``):

``ipopt_gn`` (default)
    IPOPT with the constant Gauss–Newton Hessian ``2 dt·blkdiag(R, Q)`` (the exact
    Hessian of the quadratic objective; the constraints' curvature is dropped), all
    NLP functions generated as C and compiled once into a cached shared library, a
    structured constraint Jacobian, adaptive barrier (probing oracle), objective
    scaling, LQR-rollout initial guess; a solve that has not converged after 100
    iterations is finished with the exact Hessian (``ocp.fallback``).
``ipopt_exact``
    The same with the exact Hessian of the Lagrangian (structured, block diagonal).
``opti_naive``
    The benchmark baseline: CasADi ``Opti``, IPOPT defaults, no compilation, zero guess.

Every ``solve`` returns an :class:`OcpResult` and never raises on a failed solve.
"""

from __future__ import annotations

import hashlib
import logging
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import casadi as ca
import numpy as np

from rwip import interrupts
from rwip.casadi_build import cache_dir, compile_library
from rwip.criteria import trajectory_cost
from rwip.errors import ConfigError
from rwip.ocp.guess import lqr_rollout_guess
from rwip.ocp.problem import OcpProblem, WindowBox
from rwip.plant import N_PARAMS, Plant, PlantParams
from rwip.policies.base import lqr_gain

log = logging.getLogger(__name__)

SOLVERS: tuple[str, ...] = ("ipopt_gn", "ipopt_exact", "sqp_hpipm", "opti_naive")
NX, NU = 6, 2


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
    vec = params.to_vector() if isinstance(params, PlantParams) else np.asarray(params, float).ravel()
    if vec.shape != (N_PARAMS,):
        raise ValueError(f"plant parameter vector must have shape ({N_PARAMS},), got {vec.shape}")
    return vec


def _x0_vector(x0: np.ndarray) -> np.ndarray:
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
        Initial guess used when ``solve`` gets none.
    """

    name = "base"
    #: Whether ``solve`` accepts a :class:`WindowBox`.
    takes_box = True

    def __init__(self, problem: OcpProblem, guess: str = "lqr") -> None:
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
        linearisation at the upright with the stage weights ``dt·Q``, ``dt·R`` (one design
        per distinct plant, cached)."""
        key = np.asarray(pvec, float).tobytes()
        p = self._terminal_cache.get(key)
        if p is None:
            pr = self.problem
            a, b = self._plant.linearize(params=np.asarray(pvec, float))
            _, p = lqr_gain(a, b, pr.dt * np.diag(pr.q_diag), pr.dt * np.diag(pr.r_diag), pr.dt)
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


# ----------------------------------------------------------------- NLP pieces
def _stage_functions(problem: OcpProblem) -> ca.Function:
    """Discrete dynamics ``F(x, u, p)`` with dt fixed (SX, from the plant's RK4)."""
    rk4 = Plant.casadi_rk4(problem.substeps)
    x, u, p = ca.SX.sym("x", 6), ca.SX.sym("u", 2), ca.SX.sym("p", N_PARAMS)
    return ca.Function("rwip_ocp_F", [x, u, p], [rk4(x, u, p, problem.dt)], ["x", "u", "p"], ["x_next"])


@dataclass
class _Nlp:
    w: ca.MX            # (8N,) decision vector
    p: ca.MX            # (6 + N_PARAMS,) parameters
    f: ca.MX            # objective (unscaled, = trajectory_cost)
    g: ca.MX            # (6N,) shooting gaps
    h_diag: np.ndarray  # (8N,) diagonal of the objective Hessian (x_N's 0 with a terminal P)
    terminal: bool = False  # the objective has the parametric terminal block x_N'P x_N


def _build_nlp(problem: OcpProblem) -> _Nlp:
    n = problem.n_steps
    F = _stage_functions(problem)
    W = ca.MX.sym("w", NU + NX, n)
    P = ca.MX.sym("p", n_parameters(problem))
    U = W[:NU, :]
    X = W[NU:, :]
    x0 = P[:NX]
    prm = P[NX:NX + N_PARAMS]
    Xprev = ca.horzcat(x0, X[:, : n - 1])
    # A serial map keeps the generated C one loop over N instead of N copies of RK4.
    Fmap = F.map(n, "serial")
    gaps = Fmap(Xprev, U, ca.repmat(prm, 1, n)) - X
    q = ca.DM(problem.Q)
    r = ca.DM(problem.R)
    dt = problem.dt
    f = dt * (ca.dot(x0 * x0, q) + ca.sum2(ca.mtimes((X * X).T, q).T) + ca.sum2(ca.mtimes((U * U).T, r).T))
    h_diag = 2.0 * dt * np.tile(np.concatenate([problem.R, problem.Q]), n)
    if problem.terminal == "lqr":
        xn = X[:, n - 1]
        f = f - dt * ca.dot(xn * xn, q) + ca.bilin(_terminal_matrix(P), xn, xn)
        h_diag[-NX:] = 0.0  # x_N's curvature is the terminal block, added by the Hessians
    return _Nlp(w=ca.vec(W), p=P, f=f, g=ca.vec(gaps), h_diag=h_diag, terminal=problem.terminal == "lqr")


def n_parameters(problem: OcpProblem) -> int:
    """Length of the NLP parameter: x0 (6), the plant vector, and the terminal P (36) for ``lqr``."""
    return NX + N_PARAMS + (NX * NX if problem.terminal == "lqr" else 0)


def _terminal_matrix(p: ca.MX) -> ca.MX:
    """The terminal weight P (6, 6) from the NLP parameter (column-major, last 36 entries)."""
    return ca.reshape(p[NX + N_PARAMS:NX + N_PARAMS + NX * NX], NX, NX)


def _terminal_block(nlp: "_Nlp", lam_f: ca.MX) -> ca.MX | None:
    """``lam_f · 2P`` placed on x_N's 6×6 block of the (8N, 8N) Hessian (None without one)."""
    if not nlp.terminal:
        return None
    m = nlp.w.shape[0]
    pt = _terminal_matrix(nlp.p)
    block = ca.MX(m, m)
    block[m - NX:, m - NX:] = lam_f * (pt + pt.T)
    return block


def _bounds(problem: OcpProblem, box: WindowBox | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of ``w = [u_0, x_1, …, u_{N-1}, x_N]``, each (8N,)."""
    n = problem.n_steps
    ul, uu = problem.u_bounds()
    if box is None:
        xl, xu = problem.x_bounds()
        return np.tile(np.concatenate([ul, xl]), n), np.tile(np.concatenate([uu, xu]), n)
    xl, xu = problem.window_box(box)
    lo = np.hstack([np.tile(ul, (n, 1)), xl]).ravel()
    hi = np.hstack([np.tile(uu, (n, 1)), xu]).ravel()
    return lo, hi


def _start(problem: OcpProblem, lbw: np.ndarray, ubw: np.ndarray, gx: np.ndarray, gu: np.ndarray,
           box: WindowBox | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Variable bounds (the box's, if any) and the guess packed and clipped into them:
    started inside the bounds (an interior point would push it anyway, less gently)."""
    if box is not None:
        lbw, ubw = _bounds(problem, box)
    return lbw, ubw, np.clip(_pack(gx, gu), lbw, ubw)


def _pack(gx: np.ndarray, gu: np.ndarray) -> np.ndarray:
    return np.concatenate([gu, gx[1:]], axis=1).ravel()


def _unpack(w: np.ndarray, x0: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    wm = np.asarray(w, float).reshape(n, NU + NX)
    return np.vstack([x0, wm[:, NU:]]), wm[:, :NU].copy()


def _structured_jacobian(problem: OcpProblem, nlp: _Nlp) -> ca.Function:
    """``nlp_jac_g`` assembled from per-stage Jacobians of the RK4 step.

    CasADi's automatic Jacobian of the mapped gaps seeds the whole map once per
    colour (~15 directional derivatives of every stage), 25× the cost of the gaps
    themselves. The stage Jacobians ``[∂F/∂x, ∂F/∂u]`` computed symbolically on the SX
    RK4 expression (shared subexpressions, one call per stage) and placed into the
    known banded pattern cost ~4× the gaps.

    Pattern (column-major, the order CasADi stores nonzeros in): the columns of
    ``u_k`` hold ``∂F_k/∂u`` in rows ``6k..6k+5``; the columns of ``x_{k+1}`` hold
    ``−1`` on row ``6k + c`` and ``∂F_{k+1}/∂x`` in rows ``6(k+1)..6(k+1)+5`` (k + 1 < N).
    """
    n = problem.n_steps
    F = _stage_functions(problem)
    x, u, p = ca.SX.sym("x", 6), ca.SX.sym("u", 2), ca.SX.sym("p", N_PARAMS)
    xn = F(x, u, p)
    jx = ca.densify(ca.jacobian(xn, x))
    ju = ca.densify(ca.jacobian(xn, u))
    stage = ca.Function("rwip_ocp_FJ", [x, u, p], [xn, jx, ju])
    W = ca.reshape(nlp.w, NU + NX, n)
    U, X = W[:NU, :], W[NU:, :]
    x0, prm = nlp.p[:NX], nlp.p[NX:NX + N_PARAMS]
    Xprev = ca.horzcat(x0, X[:, : n - 1])
    Fn, Jx, Ju = stage.map(n, "serial")(Xprev, U, ca.repmat(prm, 1, n))  # (6, N), (6, 6N), (6, 2N)
    g = ca.vec(Fn - X)

    # One source vector [vec(Ju) (12N), vec(Jx) (36N), −1] and one gather: a single
    # node in the expression graph (slicing per stage would be 8N nodes and minutes
    # of code generation).
    src = ca.vertcat(ca.vec(Ju), ca.vec(Jx), ca.MX(ca.DM(-1.0)))
    off_x = 12 * n
    minus_one = 48 * n
    rows: list[int] = []
    cols: list[int] = []
    idx: list[int] = []
    for k in range(n):
        base_col = k * (NU + NX)
        for c in range(NU):  # column c of ∂F_k/∂u: vec(Ju) holds it at 6(2k + c)
            rows.extend(range(6 * k, 6 * k + 6))
            cols.extend([base_col + c] * 6)
            idx.extend(range(6 * (2 * k + c), 6 * (2 * k + c) + 6))
        for c in range(NX):
            rows.append(6 * k + c)
            cols.append(base_col + NU + c)
            idx.append(minus_one)
            if k + 1 < n:  # column c of ∂F_{k+1}/∂x
                rows.extend(range(6 * (k + 1), 6 * (k + 1) + 6))
                cols.extend([base_col + NU + c] * 6)
                start = off_x + 6 * (6 * (k + 1) + c)
                idx.extend(range(start, start + 6))
    sp = ca.Sparsity.triplet(6 * n, 8 * n, rows, cols)
    # triplet() stores column-major with rows ascending; the listing above already is.
    r_sorted = np.lexsort((np.array(rows), np.array(cols)))
    if not np.array_equal(r_sorted, np.arange(len(rows))):
        raise AssertionError("Jacobian pattern not listed in column-major order")
    jac = ca.MX(sp, src[idx])
    return ca.Function("nlp_jac_g", [nlp.w, nlp.p], [g, jac], ["x", "p"], ["g", "jac_g_x"])


def _structured_exact_hessian(problem: OcpProblem, nlp: _Nlp) -> ca.Function:
    """``nlp_hess_l`` with the exact Hessian of the Lagrangian, block by block.

    ``∇²L = σ·2dt·blkdiag(R, Q, …) + Σ_k ∇²_{(x_k, u_k)} λ_k'F(x_k, u_k, p)`` (the
    ``−x_{k+1}`` part of each gap is linear). In the interleaved order ``[u_0, x_1, u_1,
    …]`` the pair ``(x_k, u_k)`` is the contiguous slice ``[8k−6, 8k+2)``, so the
    Hessian is block diagonal: a 2×2 block for ``u_0`` (``x_0`` is a parameter), 8×8
    blocks for k = 1..N−1 and the objective's diagonal for ``x_N``. Each block is the
    symbolic (SX) Hessian of one RK4 step, mapped over the stages: far smaller code
    than CasADi's Hessian of the whole mapped graph.
    """
    n = problem.n_steps
    F = _stage_functions(problem)
    x, u, p, lam = ca.SX.sym("x", 6), ca.SX.sym("u", 2), ca.SX.sym("p", N_PARAMS), ca.SX.sym("lam", 6)
    z = ca.vertcat(x, u)
    hz = ca.densify(ca.hessian(ca.dot(lam, F(x, u, p)), z)[0])
    stage = ca.Function("rwip_ocp_stage_hess", [x, u, p, lam], [hz])
    W = ca.reshape(nlp.w, NU + NX, n)
    U, X = W[:NU, :], W[NU:, :]
    Xprev = ca.horzcat(nlp.p[:NX], X[:, : n - 1])
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", nlp.g.shape[0])
    Hs = stage.map(n, "serial")(Xprev, U, ca.repmat(nlp.p[NX:NX + N_PARAMS], 1, n), ca.reshape(lam_g, 6, n))  # (8, 8N)
    src = ca.vertcat(ca.vec(Hs), ca.MX(ca.DM(0.0)))
    zero = 64 * n
    obj = ca.vertcat(lam_f * ca.DM(nlp.h_diag), ca.MX(ca.DM(0.0)))
    no_obj = 8 * n
    rows, cols, i_src, i_obj = [], [], [], []

    def add_block(k: int, start: int, local: range) -> None:
        for jj, j in enumerate(local):
            for ii, i in enumerate(local[: jj + 1]):
                rows.append(start + ii)
                cols.append(start + jj)
                i_src.append(64 * k + 8 * j + i)
                i_obj.append(start + ii if ii == jj else no_obj)

    add_block(0, 0, range(6, 8))                       # u_0
    for k in range(1, n):
        add_block(k, 8 * k - 6, range(0, 8))          # (x_k, u_k)
    for c in range(8 * n - 6, 8 * n):                  # x_N: objective only
        rows.append(c)
        cols.append(c)
        i_src.append(zero)
        i_obj.append(c)
    order = np.lexsort((np.array(rows), np.array(cols)))
    rows = [rows[i] for i in order]
    cols = [cols[i] for i in order]
    i_src = [i_src[i] for i in order]
    i_obj = [i_obj[i] for i in order]
    sp = ca.Sparsity.triplet(8 * n, 8 * n, rows, cols)
    h = ca.MX(sp, src[i_src] + obj[i_obj])
    term = _terminal_block(nlp, lam_f)
    if term is not None:
        h = h + ca.triu(term)
    return ca.Function("nlp_hess_l", [nlp.w, nlp.p, lam_f, lam_g], [h],
                       ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])


def _gn_hessian(nlp: _Nlp, upper: bool = True) -> ca.Function:
    """``nlp_hess_l`` with the Gauss–Newton (objective-only) Hessian: its upper triangle
    (IPOPT) or, ``upper=False``, the whole symmetric matrix (CasADi's SQP)."""
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", nlp.g.shape[0])
    h = lam_f * ca.diag(ca.DM(nlp.h_diag))
    term = _terminal_block(nlp, lam_f)
    if term is not None:
        h = h + term
    if upper:
        return ca.Function("nlp_hess_l", [nlp.w, nlp.p, lam_f, lam_g], [ca.triu(h)],
                           ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
    return ca.Function("nlp_hess_l", [nlp.w, nlp.p, lam_f, lam_g], [h], ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])


def _compiled_oracle(name: str, template: ca.Function, nlp: _Nlp, extra: list[ca.Function],
                     flags: tuple[str, ...]) -> Path | None:
    """Generate C for the NLP and the derivative functions ``template`` uses; compile (cached).

    The library is keyed by the hash of its C code (:func:`rwip.casadi_build.compile_library`),
    so every process and Dask worker loads the same ``.so`` and only the first one compiles.
    """
    oracle = ca.Function("nlp", [nlp.w, nlp.p], [nlp.f, nlp.g], ["x", "p"], ["f", "g"])
    funcs = [oracle]
    have = {f.name() for f in extra}
    for fname in ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l", "nlp_grad"):
        if fname in have:
            continue
        try:
            funcs.append(template.get_function(fname))
        except RuntimeError:
            continue
    funcs.extend(extra)

    def generate(path: str) -> None:
        p = Path(path)
        cg = ca.CodeGenerator(p.name, {"with_header": False})
        for fn in funcs:
            cg.add(fn)
        cg.generate(str(p.parent) + "/")

    return compile_library(generate, name, flags)


def _recipe_key(problem: OcpProblem, tag: str, flags: tuple[str, ...]) -> str | None:
    """Hash of everything the generated C depends on: the problem's numbers, the
    Hessian kind, compiler flags, the CasADi version and the source of the modules that
    write the model and the NLP (an edit to any of them gives a new key)."""
    import inspect

    from rwip.plant import model as _model, params as _params

    parts = [repr(problem.key()), tag, " ".join(flags), ca.__version__]
    try:
        for mod in (_model, _params, sys.modules[__name__]):
            parts.append(inspect.getsource(mod))
    except (OSError, TypeError):  # no source (frozen install): always regenerate
        return None
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def _index_path(name: str, recipe: str) -> Path:
    return cache_dir() / f"{name}_{recipe}.recipe"


def _known_library(name: str, recipe: str | None) -> Path | None:
    """The cached library compiled from ``recipe``, if it is still there."""
    if recipe is None:
        return None
    path = _index_path(name, recipe)
    if not path.exists():
        return None
    lib = Path(path.read_text().strip())
    return lib if lib.exists() else None


def _remember_library(name: str, recipe: str | None, lib: Path) -> None:
    if recipe is None:
        return
    path = _index_path(name, recipe)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(str(lib) + "\n")
    os.replace(tmp, path)


def _nlpsol(problem: OcpProblem, plugin: str, name: str, tag: str, opts: dict[str, Any],
            derivatives: Callable[[_Nlp], tuple[list[ca.Function], dict[str, Any]]],
            compile: bool) -> tuple[ca.Function, Path | None]:
    """The NLP solver ``plugin`` on the compiled library of ``problem``'s functions.

    A known recipe loads the cached library without rebuilding the symbolic NLP or
    generating its C (seconds per process, per Dask worker). Otherwise the NLP is built,
    ``derivatives(nlp)`` gives the structured derivative functions to compile with it
    and the solver options that use them uncompiled; without a compiler (or with
    ``RWIP_COMPILE=0``) the CasADi VM runs the same numbers, slower.

    Returns
    -------
    solver : casadi.Function
    library : Path or None
        The loaded library (None: the VM).
    """
    flags = ("-O3",)
    recipe = _recipe_key(problem, tag, flags)
    lib = _known_library(name, recipe) if compile else None
    if lib is not None:
        return ca.nlpsol("rwip_ocp", plugin, str(lib), opts), lib
    nlp = _build_nlp(problem)
    extra, vm_opts = derivatives(nlp)
    template = ca.nlpsol("rwip_ocp", plugin, {"x": nlp.w, "p": nlp.p, "f": nlp.f, "g": nlp.g}, {**opts, **vm_opts})
    if compile:
        lib = _compiled_oracle(name, template, nlp, extra, flags)
    if lib is None:
        return template, None
    _remember_library(name, recipe, lib)
    return ca.nlpsol("rwip_ocp", plugin, str(lib), opts), lib


class IpoptSolver(OcpSolver):
    """IPOPT on the multiple-shooting NLP (Gauss–Newton or exact Hessian).

    Parameters
    ----------
    problem : OcpProblem
    hessian : {"gauss-newton", "exact"}
    compile : bool
        Generate C for every NLP function and load the cached compiled library.
    tol, max_iter, max_cpu_time : IPOPT termination (``ocp.tol`` …).
    guess : {"lqr", "zero"}
    obj_scale : float
        IPOPT ``obj_scaling_factor``: the cost is O(1e3–1e4); scaling it to O(1)
        balances it against the O(1) shooting gaps.
    options : dict, optional
        Extra ``ipopt.*`` options (measurement knobs of the benchmark).
    """

    name = "ipopt"

    def __init__(self, problem: OcpProblem, hessian: str = "gauss-newton", compile: bool = True,
                 tol: float = 1e-6, max_iter: int = 500, max_cpu_time: float = 120.0, guess: str = "lqr",
                 obj_scale: float = 1e-4, options: dict[str, Any] | None = None, fallback: str = "none",
                 gn_max_iter: int = 100) -> None:
        super().__init__(problem, guess)
        if fallback not in ("exact", "none"):
            raise ConfigError("ocp.fallback", f"must be 'exact' or 'none' (got {fallback!r})")
        self.hessian = hessian
        self._fallback_kind = fallback if hessian == "gauss-newton" else "none"
        self._fallback: OcpSolver | None = None
        self._fallback_args = dict(compile=compile, tol=tol, max_iter=max_iter, max_cpu_time=max_cpu_time,
                                   guess=guess, obj_scale=obj_scale, options=options)
        if self._fallback_kind == "exact":
            # With a fallback, a Gauss-Newton solve that has not converged in
            # gn_max_iter iterations (typical: 20-50) is handed over instead of cycling.
            max_iter = min(max_iter, gn_max_iter)
        self._n = problem.n_steps
        self._lbw, self._ubw = _bounds(problem)
        ipopt = {
            "tol": tol, "max_iter": max_iter, "max_cpu_time": max_cpu_time, "print_level": 0,
            "sb": "yes", "obj_scaling_factor": obj_scale, "linear_solver": "mumps",
            # Measured (docs/ocp.md): the adaptive barrier with Mehrotra's probing
            # oracle needs ~20 % fewer iterations than the monotone update; IPOPT's
            # gradient-based NLP scaling does not help once the objective is scaled.
            "mu_strategy": "adaptive", "mu_oracle": "probing", "nlp_scaling_method": "none",
            # IPOPT relaxes every bound by 1e-8 relative (3e-6 rad/s at 300 rad/s) and
            # projects the result back onto them, which left shooting gaps of 3e-6 on the
            # active wheel-speed bounds. Without the relaxation the gaps are ~1e-9, with
            # the same iterations and the same optimum to 1e-8 (measured, docs/ocp.md).
            "bound_relax_factor": 0.0,
        }
        if hessian not in ("gauss-newton", "exact"):
            raise ConfigError("ocp.solver", f"unknown Hessian {hessian!r}")
        if hessian == "gauss-newton":
            ipopt["hessian_constant"] = "yes"
        ipopt.update(options or {})
        opts: dict[str, Any] = {"print_time": False, "error_on_fail": False, "ipopt": ipopt}
        tag = "gn" if hessian == "gauss-newton" else "exact"

        def derivatives(nlp: _Nlp) -> tuple[list[ca.Function], dict[str, Any]]:
            hess = _gn_hessian(nlp) if hessian == "gauss-newton" else _structured_exact_hessian(problem, nlp)
            return [_structured_jacobian(problem, nlp), hess], {"hess_lag": hess}

        self._solver, self.library = _nlpsol(problem, "ipopt", f"rwip_ocp_ipopt_{tag}", tag, opts, derivatives, compile)
        self.compiled = self.library is not None

    def _fallback_solver(self) -> "OcpSolver | None":
        if self._fallback_kind == "exact" and self._fallback is None:
            self._fallback = IpoptSolver(self.problem, hessian="exact", **self._fallback_args)
        return self._fallback

    def _solve(self, x0, pvec, gx, gu, box):
        lbw, ubw, w0 = _start(self.problem, self._lbw, self._ubw, gx, gu, box)
        sol = self._solver(x0=w0, p=self.parameter(x0, pvec), lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0)
        st = self._solver.stats()
        x, u = _unpack(np.asarray(sol["x"]).ravel(), x0, self._n)
        return x, u, str(st.get("return_status", "unknown")), bool(st.get("success", False)), int(st.get("iter_count", 0))


class SqpHpipmSolver(OcpSolver):
    """SQP with the Gauss–Newton Hessian, each QP solved by HPIPM's Riccati-based
    interior point (CasADi's ``sqpmethod`` with ``qpsol=hpipm``).

    The multiple-shooting variables ``[u_0, x_1, u_1, …, x_N]`` are already HPIPM's
    stage order (stage 0 has no state: x_0 is a parameter), and the gaps
    ``F(x_k, u_k) − x_{k+1}`` give the ``[A B −I]`` rows it expects, so the QP is passed
    as N + 1 stages of 6 states and 2 inputs without reordering. A Gauss–Newton SQP
    converges in 4–6 iterations where IPOPT needs ~25; each QP is itself an interior
    point of ~10–20 Riccati sweeps (measured in ``benchmarks/ocp.py``).

    Parameters
    ----------
    problem : OcpProblem
    compile : bool
        Generate C for the NLP functions and load the cached compiled library.
    tol : float
        SQP primal and dual infeasibility tolerances (``ocp.tol``).
    max_iter : int
        SQP iterations; with the fallback at most ``sqp_max_iter``.
    max_cpu_time : float
        Passed to the IPOPT fallback only (the SQP is bounded by its iterations).
    guess : {"lqr", "zero"}
    fallback : {"exact", "none"}
        ``exact``: a failed SQP is solved again by the default path (``ipopt_gn`` with
        its exact-Hessian fallback) from the same guess: measured, an SQP that fails
        leaves an iterate from which IPOPT does not converge either.
    options : dict, optional
        Extra ``sqpmethod`` options (measurement knobs of the benchmark).
    """

    name = "sqp_hpipm"

    def __init__(self, problem: OcpProblem, compile: bool = True, tol: float = 1e-6, max_iter: int = 500,
                 max_cpu_time: float = 120.0, guess: str = "lqr", fallback: str = "none",
                 options: dict[str, Any] | None = None, sqp_max_iter: int = 50) -> None:
        super().__init__(problem, guess)
        if fallback not in ("exact", "none"):
            raise ConfigError("ocp.fallback", f"must be 'exact' or 'none' (got {fallback!r})")
        self._fallback_kind = fallback
        self._fallback: OcpSolver | None = None
        self._fallback_args = dict(compile=compile, tol=tol, max_iter=max_iter, max_cpu_time=max_cpu_time, guess=guess)
        n = self._n = problem.n_steps
        self._lbw, self._ubw = _bounds(problem)
        # A QP that stops at HPIPM's iteration limit still gives a usable step (the SQP's
        # line search judges it); with error_on_fail it aborted the whole solve. Infinite
        # bounds become ±1e4 (rad, rad/s on a step: never reached) instead of CasADi's
        # 1e8, which slowed the interior point down (measured ~1.3× per QP).
        qp = {"N": n, "nx": [0] + [NX] * n, "nu": [NU] * n + [0], "ng": [0] * (n + 1), "print_problem": False,
              "error_on_fail": False, "inf": 1e4, "hpipm": {"mode": "speed", "iter_max": 100, "warm_start": 0}}
        opts: dict[str, Any] = {
            "qpsol": "hpipm", "qpsol_options": qp, "hessian_approximation": "exact",
            "max_iter": min(max_iter, sqp_max_iter) if fallback == "exact" else max_iter,
            "tol_pr": tol, "tol_du": tol, "min_step_size": 1e-12,
            "print_header": False, "print_iteration": False, "print_status": False, "print_time": False,
            "error_on_fail": False,
        }
        opts.update(options or {})

        def derivatives(nlp: _Nlp) -> tuple[list[ca.Function], dict[str, Any]]:
            g, jac_g = _structured_jacobian(problem, nlp)(nlp.w, nlp.p)
            jac_fg = ca.Function("nlp_jac_fg", [nlp.w, nlp.p], [nlp.f, ca.gradient(nlp.f, nlp.w), g, jac_g],
                                 ["x", "p"], ["f", "grad_f_x", "g", "jac_g_x"])
            fg = ca.Function("nlp_fg", [nlp.w, nlp.p], [nlp.f, nlp.g], ["x", "p"], ["f", "g"])
            hess = _gn_hessian(nlp, upper=False)  # the "exact" Hessian the SQP asks for is Gauss–Newton's
            return [jac_fg, fg, hess], {"jac_fg": jac_fg, "hess_lag": hess}

        self._solver, self.library = _nlpsol(problem, "sqpmethod", "rwip_ocp_sqp_hpipm", "sqp_hpipm", opts,
                                             derivatives, compile)
        self.compiled = self.library is not None

    def _fallback_solver(self) -> "OcpSolver | None":
        if self._fallback_kind == "exact" and self._fallback is None:
            self._fallback = _WholeSolve(IpoptSolver(self.problem, hessian="gauss-newton", fallback="exact",
                                                     **self._fallback_args))
        return self._fallback

    def warm(self) -> None:
        fallback = self._fallback_solver()
        if fallback is not None:
            fallback.solver.warm()

    def last_stats(self) -> dict[str, Any]:
        """CasADi's statistics of the last SQP (time in QPs, in derivatives, iterations)."""
        return dict(self._solver.stats())

    def _solve(self, x0, pvec, gx, gu, box):
        lbw, ubw, w0 = _start(self.problem, self._lbw, self._ubw, gx, gu, box)
        sol = self._solver(x0=w0, p=self.parameter(x0, pvec), lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0)
        st = self._solver.stats()
        success = bool(st.get("success", False))
        # A failed SQP hands its guess, not its iterate, to the fallback (see above).
        x, u = _unpack(np.asarray(sol["x"]).ravel() if success else w0, x0, self._n)
        return x, u, str(st.get("return_status", "unknown")), success, int(st.get("iter_count", 0))


class _WholeSolve:
    """A solver's whole ``solve`` (its own fallback included) as another's fallback."""

    def __init__(self, solver: OcpSolver) -> None:
        self.solver = solver

    def _solve(self, x0, pvec, gx, gu, box):
        r = self.solver.solve(x0, pvec, guess=(gx, gu), box=box)
        return r.x, r.u, r.status, r.success, r.iterations


class OptiNaiveSolver(OcpSolver):
    """The benchmark baseline: CasADi ``Opti``, multiple shooting, IPOPT defaults.

    No compilation (CasADi virtual machine), exact Hessian, zero initial guess unless
    one is passed, IPOPT's default barrier update and scaling; only IPOPT's bound
    relaxation is off, as in every rwip solver, so that its trajectories meet the
    bounds exactly. Same NLP (same cost,
    dynamics and bounds), so its optimum must equal the fast solver's.
    """

    name = "opti_naive"
    takes_box = False

    def __init__(self, problem: OcpProblem, tol: float = 1e-6, max_iter: int = 3000,
                 max_cpu_time: float = 1e6, guess: str = "zero") -> None:
        super().__init__(problem, guess)
        n = problem.n_steps
        F = _stage_functions(problem)
        opti = ca.Opti()
        X = opti.variable(NX, n + 1)
        U = opti.variable(NU, n)
        P = opti.parameter(n_parameters(problem))
        opti.subject_to(X[:, 0] == P[:NX])
        for k in range(n):
            opti.subject_to(X[:, k + 1] == F(X[:, k], U[:, k], P[NX:NX + N_PARAMS]))
        opti.subject_to(opti.bounded(-problem.u_max, ca.vec(U), problem.u_max))
        opti.subject_to(opti.bounded(-problem.phidot_max, ca.vec(X[4:6, 1:]), problem.phidot_max))
        q, r = ca.DM(problem.Q), ca.DM(problem.R)
        J = problem.dt * (ca.sum2(ca.mtimes(q.T, X * X)) + ca.sum2(ca.mtimes(r.T, U * U)))
        if problem.terminal == "lqr":
            xn = X[:, n]
            J = J - problem.dt * ca.dot(q, xn * xn) + ca.bilin(_terminal_matrix(P), xn, xn)
        opti.minimize(J)
        opti.solver("ipopt", {"print_time": False},
                    {"print_level": 0, "sb": "yes", "tol": tol, "max_iter": max_iter, "max_cpu_time": max_cpu_time,
                     "bound_relax_factor": 0.0})
        self._opti, self._X, self._U, self._P = opti, X, U, P

    def _solve(self, x0, pvec, gx, gu, box):
        opti = self._opti
        opti.set_value(self._P, self.parameter(x0, pvec))
        opti.set_initial(self._X, gx.T)
        opti.set_initial(self._U, gu.T)
        try:
            sol = opti.solve()
            x, u = sol.value(self._X), sol.value(self._U)
        except RuntimeError:
            x, u = opti.debug.value(self._X), opti.debug.value(self._U)
        st = opti.stats()
        return (np.asarray(x).T, np.asarray(u).reshape(NU, -1).T, str(st.get("return_status", "unknown")),
                bool(st.get("success", False)), int(st.get("iter_count", 0)))


def _settings(ocp: Any | None, overrides: dict[str, Any]) -> dict[str, Any]:
    base = {"solver": "ipopt_gn", "tol": 1e-6, "max_iter": 500, "max_cpu_time": 120.0,
            "compile": True, "guess": "lqr", "fallback": "exact"}
    if ocp is not None:
        for k in base:
            base[k] = getattr(ocp, k, base[k])
    base.update(overrides)
    if base["solver"] not in SOLVERS:
        raise ConfigError("ocp.solver", f"unknown solver {base['solver']!r} (allowed: {', '.join(SOLVERS)})")
    return base


def build_solver(problem: OcpProblem, ocp: Any | None = None, **overrides: Any) -> OcpSolver:
    """Build the solver ``ocp.solver`` for ``problem`` (once; reuse it for every solve).

    Parameters
    ----------
    problem : OcpProblem
    ocp : OcpSection, optional
        The ``ocp`` configuration (solver, tol, max_iter, max_cpu_time, compile,
        guess, fallback); library defaults if omitted.
    **overrides
        Replace any of those settings (e.g. ``solver="ipopt_exact"``).

    Returns
    -------
    OcpSolver
        ``solver.solve(x0, params, guess=None) -> OcpResult``.

    Raises
    ------
    ConfigError
        Unknown ``ocp.solver`` (the message names the key).
    """
    s = _settings(ocp, overrides)
    common = dict(tol=s["tol"], max_iter=s["max_iter"], max_cpu_time=s["max_cpu_time"])
    if s["solver"] == "ipopt_gn":
        return IpoptSolver(problem, hessian="gauss-newton", compile=s["compile"], guess=s["guess"],
                           fallback=s["fallback"], **common)
    if s["solver"] == "ipopt_exact":
        return IpoptSolver(problem, hessian="exact", compile=s["compile"], guess=s["guess"], **common)
    if s["solver"] == "sqp_hpipm":
        return SqpHpipmSolver(problem, compile=s["compile"], guess=s["guess"], fallback=s["fallback"], **common)
    if s["solver"] == "opti_naive":
        return OptiNaiveSolver(problem, guess="zero" if "guess" not in overrides else s["guess"], **common)
    raise ConfigError("ocp.solver", f"{s['solver']!r} is not implemented")  # pragma: no cover


_CACHE: dict[tuple, OcpSolver] = {}


def cached_solver(problem: OcpProblem, **settings: Any) -> OcpSolver:
    """One solver per process for a (problem, settings) pair (what each Dask worker uses)."""
    key = (problem.key(), tuple(sorted(settings.items())))
    solver = _CACHE.get(key)
    if solver is None:
        solver = _CACHE[key] = build_solver(problem, None, **settings)
    return solver
