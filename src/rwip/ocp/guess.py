"""Initial guesses for the OCP: a saturated-LQR closed-loop rollout through the plant.

A zero guess starts IPOPT far from the optimum (the pendulum falls, the wheels stand
still) and costs hundreds of iterations on hard cases. The discrete LQR of the
plant's own linearisation (per plant, so perturbed plants get their own gain), run in
closed loop through the same RK4 model with the currents saturated and the wheels
kept inside their speed limit, is a dynamically consistent trajectory close to the
optimum for most initial states.
"""

from __future__ import annotations

import numpy as np

from rwip.ocp.problem import OcpProblem
from rwip.plant import Plant, PlantParams
from rwip.policies.base import lqr_gain

#: Fraction of the wheel-speed bound beyond which the guess stops accelerating a wheel:
#: an interior point method wants a starting point strictly inside its bounds.
SPEED_MARGIN = 0.97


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
    a, b = plant.linearize(params=pvec)
    gain, _ = lqr_gain(a, b, np.diag(problem.q_diag), np.diag(problem.r_diag), problem.dt)
    n = problem.n_steps
    h = problem.dt / problem.substeps
    w_lim = SPEED_MARGIN * problem.phidot_max
    xs = np.empty((n + 1, 6))
    us = np.empty((n, 2))
    x = np.asarray(x0, float).copy()
    xs[0] = x
    p_row = pvec.reshape(1, -1)
    for k in range(n):
        u = np.clip(-gain @ x, -problem.u_max, problem.u_max)
        # A wheel at its limit gets no further current in the direction of its spin.
        w = x[4:6]
        u = np.where((np.abs(w) >= w_lim) & (np.sign(u) == np.sign(w)), 0.0, u)
        for _ in range(problem.substeps):
            x = plant.step(x[None], u[None], h, params=p_row)[0]
        if not np.all(np.isfinite(x)):
            # A diverging guess is useless; hold the last finite state instead.
            xs[k + 1:] = xs[k]
            us[k:] = 0.0
            break
        xs[k + 1] = x
        us[k] = u
    xs[:, 4:6] = np.clip(xs[:, 4:6], -w_lim, w_lim)
    xs[0] = x0
    return xs, us
