"""The parametric optimal control problem and its solvers (thesis §4.2.1).

>>> problem = OcpProblem.from_config(cfg.ocp)        # doctest: +SKIP
>>> solver = build_solver(problem, cfg.ocp)           # doctest: +SKIP
>>> res = solver.solve(x0, params)                    # doctest: +SKIP
"""

from rwip.ocp.base import OcpResult, OcpSolver
from rwip.ocp.guess import lqr_rollout_guess
from rwip.ocp.problem import OcpProblem
from rwip.ocp.solver import SOLVERS, build_solver, cached_solver

__all__ = [
    "OcpProblem", "OcpResult", "OcpSolver", "build_solver", "cached_solver", "SOLVERS",
    "lqr_rollout_guess",
]
