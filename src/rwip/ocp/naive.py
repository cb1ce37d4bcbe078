"""The benchmark baseline of the OCP solvers (``ocp.solver: opti_naive``).

The same NLP written the obvious way with CasADi ``Opti`` (x0 a decision variable with
an equality constraint, IPOPT's defaults, the CasADi VM), so that ``benchmarks/ocp.py``
can measure what the chosen solver's transcription, derivatives and compilation gain,
and the tests can check its optimum against a second transcription.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from rwip.ocp.base import OcpSolver
from rwip.ocp.problem import OcpProblem
from rwip.ocp.transcription import NU, NX, n_parameters, stage_functions, terminal_matrix
from rwip.plant import N_PARAMS


class OptiNaiveSolver(OcpSolver):
    """The benchmark baseline: CasADi ``Opti``, multiple shooting, IPOPT defaults.

    No compilation (CasADi virtual machine), exact Hessian, zero initial guess
    (:func:`rwip.ocp.solver.build_solver` passes ``guess="zero"`` unless told
    otherwise), IPOPT's default barrier update and scaling; only IPOPT's bound
    relaxation is off, as in every rwip solver, so that its trajectories meet the
    bounds exactly. Same NLP (same cost, dynamics and bounds), so its optimum must
    equal the fast solver's. Takes no window box.

    Parameters
    ----------
    problem : OcpProblem
    tol, max_iter, max_cpu_time : IPOPT termination (``ocp.tol`` …; max_cpu_time in s).
    guess : {"lqr", "zero"}
    """

    name = "opti_naive"
    takes_box = False

    def __init__(self, problem: OcpProblem, *, tol: float, max_iter: int, max_cpu_time: float,
                 guess: str) -> None:
        super().__init__(problem, guess)
        n = problem.n_steps
        F = stage_functions(problem)
        opti = ca.Opti()
        X = opti.variable(NX, n + 1)
        U = opti.variable(NU, n)
        P = opti.parameter(n_parameters(problem))
        opti.subject_to(X[:, 0] == P[:NX])
        for k in range(n):
            opti.subject_to(X[:, k + 1] == F(X[:, k], U[:, k], P[NX:NX + N_PARAMS]))
        opti.subject_to(opti.bounded(-problem.u_max, ca.vec(U), problem.u_max))
        opti.subject_to(opti.bounded(-problem.phidot_max, ca.vec(X[4:6, 1:]), problem.phidot_max))
        q, r = ca.DM(problem.objective_q), ca.DM(problem.R)
        J = problem.dt * (ca.sum2(ca.mtimes(q.T, X * X)) + ca.sum2(ca.mtimes(r.T, U * U)))
        if problem.terminal == "lqr":
            xn = X[:, n]
            J = J - problem.dt * ca.dot(q, xn * xn) + ca.bilin(terminal_matrix(P), xn, xn)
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

