"""The multiple-shooting transcription of :class:`rwip.ocp.problem.OcpProblem` and its
structured derivatives: what every compiled solver library is generated from.

Decision vector: the stages interleaved, ``w = [u_0, x_1, u_1, x_2, …, u_{N-1}, x_N]``
(8 N entries), so the KKT matrix is banded. Equality constraints: the shooting gaps
``g_k = F(x_k, u_k, p) − x_{k+1}`` (6 N entries) with ``x_0`` the parameter. NLP
parameter: ``[x0 (6), plant parameter vector (N_PARAMS), vec(P) (36, ocp.terminal=lqr
only)]``, so one solver (one compiled library) serves every initial state and every
nominal or perturbed plant. States in rad and rad/s, currents in A.

The derivatives CasADi would build automatically for the whole mapped graph are large
and slow; the ones here are assembled from one RK4 stage's symbolic derivatives placed
into the known banded pattern (:func:`structured_jacobian`,
:func:`structured_exact_hessian`, :func:`gn_hessian`).

An edit here changes the generated C: this module's source is part of the compiled
library's recipe (:data:`rwip.ocp.compiled.RECIPE_MODULES`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from rwip.ocp.problem import OcpProblem, WindowBox
from rwip.plant import N_PARAMS, Plant

#: State and input dimensions.
NX, NU = 6, 2


def stage_functions(problem: OcpProblem) -> ca.Function:
    """Discrete dynamics ``F(x, u, p)`` with dt fixed (SX, from the plant's RK4)."""
    rk4 = Plant.casadi_rk4(problem.substeps)
    x, u, p = ca.SX.sym("x", 6), ca.SX.sym("u", 2), ca.SX.sym("p", N_PARAMS)
    return ca.Function("rwip_ocp_F", [x, u, p], [rk4(x, u, p, problem.dt)], ["x", "u", "p"], ["x_next"])


@dataclass
class Nlp:
    """The symbolic NLP of one problem (CasADi MX).

    Attributes
    ----------
    w : MX, (8N,)
        Decision vector ``[u_0, x_1, …, u_{N-1}, x_N]``.
    p : MX, (n_parameters(problem),)
        NLP parameter ``[x0, plant vector, vec(P) if ocp.terminal=lqr]``.
    f : MX, scalar
        Objective (unscaled; :func:`rwip.criteria.trajectory_cost`, or the terminal-weighted one).
    g : MX, (6N,)
        Shooting gaps.
    h_diag : ndarray, (8N,)
        Diagonal of the objective Hessian in ``w``'s order (x_N's entries 0 with a
        terminal P: its block is added by the Hessians).
    terminal : bool
        The objective has the parametric terminal block ``x_N'P x_N``.
    """

    w: ca.MX
    p: ca.MX
    f: ca.MX
    g: ca.MX
    h_diag: np.ndarray
    terminal: bool


def build_nlp(problem: OcpProblem) -> Nlp:
    """The multiple-shooting NLP of ``problem`` (symbolic; see the module docstring)."""
    n = problem.n_steps
    F = stage_functions(problem)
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
    q = ca.DM(problem.objective_q)
    r = ca.DM(problem.R)
    dt = problem.dt
    f = dt * (ca.dot(x0 * x0, q) + ca.sum2(ca.mtimes((X * X).T, q).T) + ca.sum2(ca.mtimes((U * U).T, r).T))
    h_diag = 2.0 * dt * np.tile(np.concatenate([problem.R, problem.objective_q]), n)
    if problem.terminal == "lqr":
        xn = X[:, n - 1]
        f = f - dt * ca.dot(xn * xn, q) + ca.bilin(terminal_matrix(P), xn, xn)
        h_diag[-NX:] = 0.0  # x_N's curvature is the terminal block, added by the Hessians
    return Nlp(w=ca.vec(W), p=P, f=f, g=ca.vec(gaps), h_diag=h_diag, terminal=problem.terminal == "lqr")


def n_parameters(problem: OcpProblem) -> int:
    """Length of the NLP parameter: x0 (6), the plant vector, and the terminal P (36) for ``lqr``."""
    return NX + N_PARAMS + (NX * NX if problem.terminal == "lqr" else 0)


def terminal_matrix(p: ca.MX) -> ca.MX:
    """The terminal weight P (6, 6) from the NLP parameter (column-major, last 36 entries)."""
    return ca.reshape(p[NX + N_PARAMS:NX + N_PARAMS + NX * NX], NX, NX)


def _terminal_block(nlp: Nlp, lam_f: ca.MX) -> ca.MX | None:
    """``lam_f · 2P`` placed on x_N's 6×6 block of the (8N, 8N) Hessian (None without one)."""
    if not nlp.terminal:
        return None
    m = nlp.w.shape[0]
    pt = terminal_matrix(nlp.p)
    block = ca.MX(m, m)
    block[m - NX:, m - NX:] = lam_f * (pt + pt.T)
    return block


def bounds(problem: OcpProblem, box: WindowBox | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of ``w = [u_0, x_1, …, u_{N-1}, x_N]``, each (8N,): A and rad, rad/s (±inf
    where unbounded), with ``box`` imposed on the final window's states."""
    n = problem.n_steps
    ul, uu = problem.u_bounds()
    if box is None:
        xl, xu = problem.x_bounds()
        return np.tile(np.concatenate([ul, xl]), n), np.tile(np.concatenate([uu, xu]), n)
    xl, xu = problem.window_box(box)
    lo = np.hstack([np.tile(ul, (n, 1)), xl]).ravel()
    hi = np.hstack([np.tile(uu, (n, 1)), xu]).ravel()
    return lo, hi


def start(problem: OcpProblem, lbw: np.ndarray, ubw: np.ndarray, gx: np.ndarray, gu: np.ndarray,
          box: WindowBox | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Variable bounds (the box's, if any) and the guess packed and clipped into them:
    started inside the bounds (an interior point would push it anyway, less gently).

    ``lbw``, ``ubw`` (8N,) are the bounds without a box (:func:`bounds`), ``gx``
    (N + 1, 6) and ``gu`` (N, 2) the guess; returns the bounds and ``w0``, each (8N,).
    """
    if box is not None:
        lbw, ubw = bounds(problem, box)
    return lbw, ubw, np.clip(_pack(gx, gu), lbw, ubw)


def _pack(gx: np.ndarray, gu: np.ndarray) -> np.ndarray:
    """States (N + 1, 6) and currents (N, 2) as ``w`` (8N,) (``x_0`` dropped)."""
    return np.concatenate([gu, gx[1:]], axis=1).ravel()


def unpack(w: np.ndarray, x0: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``w`` (8N,) as states ``x`` (N + 1, 6), ``x[0] = x0``, and currents ``u`` (N, 2)."""
    wm = np.asarray(w, float).reshape(n, NU + NX)
    return np.vstack([x0, wm[:, NU:]]), wm[:, :NU].copy()


def structured_jacobian(problem: OcpProblem, nlp: Nlp) -> ca.Function:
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
    F = stage_functions(problem)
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


def structured_exact_hessian(problem: OcpProblem, nlp: Nlp) -> ca.Function:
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
    F = stage_functions(problem)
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


def gn_hessian(nlp: Nlp, upper: bool = True) -> ca.Function:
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

