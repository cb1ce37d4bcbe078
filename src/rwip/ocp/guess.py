"""Initial guesses for the OCP: a saturated-LQR closed-loop rollout through the plant.

A zero guess starts IPOPT far from the optimum (the pendulum falls, the wheels stand
still) and costs hundreds of iterations on hard cases. The discrete LQR of the
plant's own linearisation (per plant, so perturbed plants get their own gain), run in
closed loop through the same RK4 model with the currents saturated and the wheels
kept inside their speed limit, is a dynamically consistent trajectory close to the
optimum for most initial states.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from rwip.casadi_build import compiled

from rwip.ocp.problem import OcpProblem
from rwip.plant import N_PARAMS, Plant, PlantParams
from rwip.policies.base import lqr_gain

#: Fraction of the wheel-speed bound beyond which the guess stops accelerating a wheel:
#: an interior point method wants a starting point strictly inside its bounds.
SPEED_MARGIN = 0.97


@functools.lru_cache(maxsize=8)
def _rollout_function(n_steps: int, dt: float, substeps: int, u_max: float, w_lim: float) -> ca.Function:
    """Compiled closed loop ``(x0 (6), K (2x6), p) -> (X (6, N), U (2, N))``.

    One native call instead of N Python-level plant steps (~0.2 ms instead of ~15 ms
    at N = 400, a tenth of a solve).
    """
    x = ca.SX.sym("x", 6)
    gain = ca.SX.sym("K", 2, 6)
    p = ca.SX.sym("p", N_PARAMS)
    rk4 = Plant.casadi_rk4(substeps)
    u = ca.fmin(ca.fmax(-gain @ x, -u_max), u_max)
    w = x[4:6]
    # Same rule as rwip.plant.simulate.limit_currents: no current that drives a
    # wheel at its limit further in the direction of its spin.
    cut = ca.logic_and(ca.fabs(w) >= w_lim, u * w > 0)
    u = ca.if_else(cut, 0, u)
    x_next = rk4(x, u, p, dt)
    step = ca.Function("rwip_guess_step", [x, gain, p], [x_next, u])
    roll = step.mapaccum("rwip_guess_rollout", n_steps, [0], [0])
    tag = f"rwip_lqr_rollout_{n_steps}_{substeps}"
    # MX arguments keep the accumulated map one loop in the generated C (SX ones would
    # inline N copies of RK4).
    x0m, gm, pm = ca.MX.sym("x0", 6), ca.MX.sym("K", 2, 6), ca.MX.sym("p", N_PARAMS)
    xs, us = roll(x0m, gm, pm)
    return compiled(ca.Function(tag, [x0m, gm, pm], [xs, us], ["x0", "K", "p"], ["X", "U"]))


def lqr_rollout_guess(problem: OcpProblem, x0: np.ndarray, params: PlantParams | np.ndarray,
                      plant: Plant | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Closed-loop rollout of the saturated discrete LQR from ``x0``.

    Parameters
    ----------
    problem : OcpProblem
        Grid, weights (the LQR uses the OCP's own Q, R) and bounds.
    x0 : ndarray, (6,)
        Initial state, rad and rad/s.
    params : PlantParams or ndarray, (N_PARAMS,)
        The plant to linearise and simulate.
    plant : Plant, optional
        Reused numeric front end (one per process is enough).

    Returns
    -------
    x : ndarray, (N + 1, 6)
        States of the rollout; wheel speeds clipped inside the bound.
    u : ndarray, (N, 2)
        Currents applied, A, within ±u_max.
    """
    plant = plant or Plant()
    pvec = params.to_vector() if isinstance(params, PlantParams) else np.asarray(params, float)
    x0 = np.asarray(x0, float)
    a, b = plant.linearize(params=pvec)
    gain, _ = lqr_gain(a, b, np.diag(problem.objective_q), np.diag(problem.r_diag), problem.dt)
    w_lim = SPEED_MARGIN * problem.phidot_max
    roll = _rollout_function(problem.n_steps, problem.dt, problem.substeps, problem.u_max, w_lim)
    xs, us = roll(x0, gain, pvec)
    xs = np.vstack([x0, np.asarray(xs).T])
    us = np.asarray(us).T.copy()
    bad = ~np.all(np.isfinite(xs), axis=1)
    if bad.any():
        # A diverging guess is useless past the blow-up; hold the last finite state.
        k = int(np.argmax(bad))
        xs[k:] = xs[k - 1]
        us[k - 1:] = 0.0
    xs[1:, 4:6] = np.clip(xs[1:, 4:6], -w_lim, w_lim)
    return xs, us
