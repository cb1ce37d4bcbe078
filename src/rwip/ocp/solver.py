"""The OCP solvers and their builder: IPOPT and SQP + HPIPM on the compiled transcription.

One solver is built per problem and reused for every solve: parametric in the initial
state, the plant and (``ocp.terminal=lqr``) the terminal weight
(:mod:`rwip.ocp.transcription`), on a cached compiled library (:mod:`rwip.ocp.compiled`).
The common front end (guesses, results, fallbacks) is :class:`rwip.ocp.base.OcpSolver`.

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
``sqp_hpipm``
    SQP with the Gauss–Newton Hessian, each QP solved by HPIPM's Riccati recursion;
    ``ipopt_gn`` finishes the solves it fails (``ocp.fallback``).
``opti_naive``
    The benchmark baseline (:mod:`rwip.ocp.naive`): CasADi ``Opti``, IPOPT defaults, no
    compilation, zero guess.

Every ``solve`` returns an :class:`~rwip.ocp.base.OcpResult` and never raises on a
failed solve. Settings come from the ``ocp`` configuration (``conf/ocp``, the only
place their defaults live).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from rwip.errors import ConfigError
from rwip.ocp.base import OcpSolver
from rwip.ocp.compiled import nlpsol
from rwip.ocp.naive import OptiNaiveSolver
from rwip.ocp.problem import OcpProblem
from rwip.ocp.transcription import (
    NU, NX, Nlp, bounds, gn_hessian, start, structured_exact_hessian, structured_jacobian, unpack,
)

#: The selectable ``ocp.solver`` values, each built by :func:`build_solver`.
SOLVERS: tuple[str, ...] = ("ipopt_gn", "ipopt_exact", "sqp_hpipm", "opti_naive")
#: The ``ocp`` keys a solver is built from.
SETTINGS: tuple[str, ...] = ("solver", "tol", "max_iter", "max_cpu_time", "compile", "guess", "fallback")


class IpoptSolver(OcpSolver):
    """IPOPT on the multiple-shooting NLP (Gauss–Newton or exact Hessian).

    Parameters
    ----------
    problem : OcpProblem
    hessian : {"gauss-newton", "exact"}
    compile : bool
        Generate C for every NLP function and load the cached compiled library.
    tol, max_iter, max_cpu_time : IPOPT termination (``ocp.tol`` …; max_cpu_time in s).
    guess : {"lqr", "zero"}
    fallback : {"exact", "none"}
        ``exact`` (Gauss–Newton only): a solve not converged after ``gn_max_iter``
        iterations is finished with the exact Hessian from its last iterate
        (``ocp.fallback``; ignored with ``hessian="exact"``).
    obj_scale : float
        IPOPT ``obj_scaling_factor``: the cost is O(1e3–1e4); scaling it to O(1)
        balances it against the O(1) shooting gaps (a property of the problem's
        weights, not a configuration key).
    options : dict, optional
        Extra ``ipopt.*`` options (measurement knobs of the benchmark).
    gn_max_iter : int
        Gauss–Newton iterations before the fallback takes over (typical solves: 20–50).
    """

    name = "ipopt"

    def __init__(self, problem: OcpProblem, *, hessian: str, compile: bool, tol: float, max_iter: int,
                 max_cpu_time: float, guess: str, fallback: str, obj_scale: float = 1e-4,
                 options: dict[str, Any] | None = None, gn_max_iter: int = 100) -> None:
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
        self._lbw, self._ubw = bounds(problem)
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

        def derivatives(nlp: Nlp) -> tuple[list[ca.Function], dict[str, Any]]:
            hess = gn_hessian(nlp) if hessian == "gauss-newton" else structured_exact_hessian(problem, nlp)
            return [structured_jacobian(problem, nlp), hess], {"hess_lag": hess}

        self._solver, self.library = nlpsol(problem, "ipopt", f"rwip_ocp_ipopt_{tag}", tag, opts, derivatives, compile)
        self.compiled = self.library is not None

    def _fallback_solver(self) -> "OcpSolver | None":
        if self._fallback_kind == "exact" and self._fallback is None:
            self._fallback = IpoptSolver(self.problem, hessian="exact", fallback="none", **self._fallback_args)
        return self._fallback

    def _solve(self, x0, pvec, gx, gu, box):
        lbw, ubw, w0 = start(self.problem, self._lbw, self._ubw, gx, gu, box)
        sol = self._solver(x0=w0, p=self.parameter(x0, pvec), lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0)
        st = self._solver.stats()
        x, u = unpack(np.asarray(sol["x"]).ravel(), x0, self._n)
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
    sqp_max_iter : int
        SQP iterations before the fallback takes over (converged solves: 3–25).
    """

    name = "sqp_hpipm"

    def __init__(self, problem: OcpProblem, *, compile: bool, tol: float, max_iter: int, max_cpu_time: float,
                 guess: str, fallback: str, options: dict[str, Any] | None = None, sqp_max_iter: int = 50) -> None:
        super().__init__(problem, guess)
        if fallback not in ("exact", "none"):
            raise ConfigError("ocp.fallback", f"must be 'exact' or 'none' (got {fallback!r})")
        self._fallback_kind = fallback
        self._fallback: OcpSolver | None = None
        self._fallback_args = dict(compile=compile, tol=tol, max_iter=max_iter, max_cpu_time=max_cpu_time, guess=guess)
        n = self._n = problem.n_steps
        self._lbw, self._ubw = bounds(problem)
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

        def derivatives(nlp: Nlp) -> tuple[list[ca.Function], dict[str, Any]]:
            g, jac_g = structured_jacobian(problem, nlp)(nlp.w, nlp.p)
            jac_fg = ca.Function("nlp_jac_fg", [nlp.w, nlp.p], [nlp.f, ca.gradient(nlp.f, nlp.w), g, jac_g],
                                 ["x", "p"], ["f", "grad_f_x", "g", "jac_g_x"])
            fg = ca.Function("nlp_fg", [nlp.w, nlp.p], [nlp.f, nlp.g], ["x", "p"], ["f", "g"])
            hess = gn_hessian(nlp, upper=False)  # the "exact" Hessian the SQP asks for is Gauss–Newton's
            return [jac_fg, fg, hess], {"jac_fg": jac_fg, "hess_lag": hess}

        self._solver, self.library = nlpsol(problem, "sqpmethod", "rwip_ocp_sqp_hpipm", "sqp_hpipm", opts,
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
        lbw, ubw, w0 = start(self.problem, self._lbw, self._ubw, gx, gu, box)
        sol = self._solver(x0=w0, p=self.parameter(x0, pvec), lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0)
        st = self._solver.stats()
        success = bool(st.get("success", False))
        # A failed SQP hands its guess, not its iterate, to the fallback (see above).
        x, u = unpack(np.asarray(sol["x"]).ravel() if success else w0, x0, self._n)
        return x, u, str(st.get("return_status", "unknown")), success, int(st.get("iter_count", 0))


class _WholeSolve:
    """A solver's whole ``solve`` (its own fallback included) as another's fallback."""

    def __init__(self, solver: OcpSolver) -> None:
        self.solver = solver

    def _solve(self, x0, pvec, gx, gu, box):
        r = self.solver.solve(x0, pvec, guess=(gx, gu), box=box)
        return r.x, r.u, r.status, r.success, r.iterations


def solver_settings(ocp: Any, **override: Any) -> dict[str, Any]:
    """The solver settings (:data:`SETTINGS`) of ``cfg.ocp`` as plain data
    (shipped to Dask workers, and part of the shards' manifests), with ``override``."""
    settings = {k: getattr(ocp, k) for k in SETTINGS}
    settings.update(override)
    return settings


def _settings(ocp: Any | None, overrides: dict[str, Any]) -> dict[str, Any]:
    """The :data:`SETTINGS` of ``ocp`` with ``overrides``; no defaults (conf/ocp holds them)."""
    base = {} if ocp is None else {k: getattr(ocp, k) for k in SETTINGS}
    base.update(overrides)
    missing = [k for k in SETTINGS if k not in base]
    if missing:
        raise TypeError(f"build_solver: no ocp section and no {', '.join(missing)} (pass cfg.ocp)")
    if base["solver"] not in SOLVERS:
        raise ConfigError("ocp.solver", f"unknown solver {base['solver']!r} (allowed: {', '.join(SOLVERS)})")
    return base


def build_solver(problem: OcpProblem, ocp: Any | None, **overrides: Any) -> OcpSolver:
    """Build the solver ``ocp.solver`` for ``problem`` (once; reuse it for every solve).

    Parameters
    ----------
    problem : OcpProblem
    ocp : OcpSection or None
        The ``ocp`` configuration (its :data:`SETTINGS`: solver, tol, max_iter,
        max_cpu_time, compile, guess, fallback). None: ``overrides`` give all of them
        (the plain data :func:`rwip.ocp.generate.solver_settings` ships to workers).
    **overrides
        Replace any of those settings (e.g. ``solver="ipopt_exact"``). ``opti_naive``
        starts from the zero guess unless ``guess`` is among them.

    Returns
    -------
    OcpSolver
        ``solver.solve(x0, params, guess=None) -> OcpResult``.

    Raises
    ------
    ConfigError
        Unknown ``ocp.solver`` (the message names the key).
    TypeError
        ``ocp`` is None and ``overrides`` lack a setting.
    """
    s = _settings(ocp, overrides)
    common = dict(tol=s["tol"], max_iter=s["max_iter"], max_cpu_time=s["max_cpu_time"])
    if s["solver"] == "ipopt_gn":
        return IpoptSolver(problem, hessian="gauss-newton", compile=s["compile"], guess=s["guess"],
                           fallback=s["fallback"], **common)
    if s["solver"] == "ipopt_exact":
        return IpoptSolver(problem, hessian="exact", compile=s["compile"], guess=s["guess"],
                           fallback=s["fallback"], **common)
    if s["solver"] == "sqp_hpipm":
        return SqpHpipmSolver(problem, compile=s["compile"], guess=s["guess"], fallback=s["fallback"], **common)
    if s["solver"] == "opti_naive":
        return OptiNaiveSolver(problem, guess="zero" if "guess" not in overrides else s["guess"], **common)
    raise ConfigError("ocp.solver", f"{s['solver']!r} is not implemented")  # pragma: no cover


_CACHE: dict[tuple, OcpSolver] = {}


def cached_solver(problem: OcpProblem, **settings: Any) -> OcpSolver:
    """One solver per process for a (problem, settings) pair (what each Dask worker uses).

    ``settings``: all of :data:`SETTINGS` (:func:`rwip.ocp.generate.solver_settings`).
    """
    key = (problem.key(), tuple(sorted(settings.items())))
    solver = _CACHE.get(key)
    if solver is None:
        solver = _CACHE[key] = build_solver(problem, None, **settings)
    return solver
