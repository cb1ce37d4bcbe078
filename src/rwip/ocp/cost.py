"""The thesis's quadratic cost, defined once (eq 4.3 sampled on the OCP grid).

``J = dt · ( Σ_{k=0}^{N-1} (x_k' Q x_k + u_k' R u_k) + x_N' Q x_N )``

The integral of eq 4.3 approximated by the rectangle rule on the control grid, plus the
final state so that the last interval's state is not free. The OCP minimises exactly
this and the evaluation scores every policy with it, so a policy's relative cost
``J_policy / J_OCP`` is exactly 1 when it reproduces the optimum.
"""

from __future__ import annotations

import numpy as np


def trajectory_cost(x: np.ndarray, u: np.ndarray, q_diag, r_diag, dt: float) -> np.ndarray:
    """Cost of trajectories.

    Parameters
    ----------
    x : ndarray, (B, N + 1, 6) or (N + 1, 6)
        States, rad and rad/s.
    u : ndarray, (B, N, 2) or (N, 2)
        Currents, A.
    q_diag, r_diag : array_like, (6,) and (2,)
        Diagonals of Q and R.
    dt : float
        Grid step, s.

    Returns
    -------
    ndarray, (B,) or scalar
    """
    x = np.asarray(x, float)
    u = np.asarray(u, float)
    q = np.asarray(q_diag, float)
    r = np.asarray(r_diag, float)
    stage = (x[..., :-1, :] ** 2 @ q) + (u**2 @ r)
    return dt * (stage.sum(axis=-1) + x[..., -1, :] ** 2 @ q)
