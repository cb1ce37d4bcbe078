"""What a trajectory is judged by: the success criterion and the cost, defined once.

Every floor that scores a trajectory imports this module: the filter (``filter.final``),
the training's closed-loop selection, the evaluation and the robustness benchmark
(``evaluate.success``), the rig trials and the report. It depends on nothing in rwip
but :mod:`rwip.errors`.

**Success.** All bounds inclusive::

    window samples  W = { k : t_k >= T - window }    (the last floor(window/dt) + 1 samples)
    settled         |θ1|, |θ2| <= theta_max  and  |θ̇1|, |θ̇2| <= thetadot_max  on every k in W
    blown up        any state NaN/inf anywhere, or |θ1|, |θ2|, |θ̇1|, |θ̇2| > blowup anywhere
    success         settled and not blown up

The evaluation's criterion (``evaluate.success``) has ``blowup``; the filter's
(``filter.final``) is the same window, so a clean OCP trajectory and a successful
closed-loop run mean the same thing. The blow-up bound applies to the pendulum's angles
and rates only: the wheel speeds start anywhere in ±300 rad/s by design (thesis §4.2.1),
so a bound of 100 on them would fail runs that never misbehaved; they are held at their
limit by the drive.

**Cost** (eq 4.3 sampled on the OCP grid)::

    J = dt · ( Σ_{k=0}^{N-1} (x_k' Q x_k + u_k' R u_k) + x_N' Q x_N )

The integral of eq 4.3 by the rectangle rule on the control grid, plus the final state
so that the last interval's state is not free. The OCP minimises exactly this and every
policy is scored with it, so a policy's relative cost ``J_policy / J_OCP`` is exactly 1
when it reproduces the optimum.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rwip.errors import ConfigError

#: Columns of x holding the pendulum's angles and angular rates.
_ANGLES = slice(0, 2)
_RATES = slice(2, 4)


def window_length(n_samples: int, dt: float, window: float, key: str = "window") -> int:
    """Number of final samples inside a window of ``window`` s on a ``dt`` grid.

    Parameters
    ----------
    n_samples : int
        Samples per trajectory, N + 1.
    dt : float
        Sample interval, s.
    window : float
        Window length, s (> 0, at most the horizon).
    key : str
        Configuration key named in the error.

    Returns
    -------
    int
        ``floor(window / dt) + 1`` (the sample at ``T - window`` is inside).
    """
    if not window > 0:
        raise ConfigError(key, f"must be > 0 s (got {window!r})")
    # The small tolerance keeps 0.5 / 0.01 = 49.999... from losing a sample.
    n = int(np.floor(window / dt + 1e-9)) + 1
    if n > n_samples:
        raise ConfigError(
            key, f"{window} s is longer than the trajectories ({(n_samples - 1) * dt:g} s)"
        )
    return n


def window_peaks(x: np.ndarray, dt: float, window: float, key: str = "window") -> tuple[np.ndarray, np.ndarray]:
    """Largest |θ| and |θ̇| of each trajectory over its final window.

    Parameters
    ----------
    x : ndarray, (B, N + 1, 6) or (N + 1, 6)
        States on the grid ``t_k = k dt``, rad and rad/s.
    dt : float
        Grid step, s.
    window : float
        Final window, s.
    key : str
        Configuration key of ``window`` for error messages.

    Returns
    -------
    theta, rate : ndarray, (B,) or scalar
        max |θ1|, |θ2| (rad) and max |θ̇1|, |θ̇2| (rad/s) over the window's samples; NaN
        where the window holds a NaN.
    """
    x = np.asarray(x, dtype=float)
    tail = x[..., -window_length(x.shape[-2], dt, window, key):, :]
    return np.abs(tail[..., _ANGLES]).max(axis=(-2, -1)), np.abs(tail[..., _RATES]).max(axis=(-2, -1))


def window_ok(x: np.ndarray, dt: float, window: float, theta_max: float, thetadot_max: float,
              key: str = "window") -> np.ndarray:
    """Whether each trajectory is settled over its final window.

    Parameters
    ----------
    x : ndarray, (B, N + 1, 6) or (N + 1, 6)
        States on the grid ``t_k = k dt``, rad and rad/s.
    dt : float
        Grid step, s.
    window : float
        Final window, s.
    theta_max : float
        Bound on |θ1|, |θ2| over the window, rad (inclusive).
    thetadot_max : float
        Bound on |θ̇1|, |θ̇2| over the window, rad/s (inclusive).
    key : str
        Configuration key of ``window`` for error messages.

    Returns
    -------
    ndarray of bool, (B,) or scalar
        NaN anywhere in the window counts as not settled.
    """
    theta, rate = window_peaks(x, dt, window, key)
    with np.errstate(invalid="ignore"):
        return (theta <= theta_max) & (rate <= thetadot_max)


def settling_margin(x: np.ndarray, dt: float, criterion: Any, key: str = "window") -> np.ndarray:
    """How far each trajectory is from the settling bounds over its final window.

    Parameters
    ----------
    x, dt, key
        As :func:`window_peaks`.
    criterion : object
        ``window``, ``theta_max``, ``thetadot_max`` (as :func:`is_success`).

    Returns
    -------
    ndarray, (B,) or scalar
        ``max(|θ| / theta_max, |θ̇| / thetadot_max)`` over the window's samples and both
        angles: at most 1 exactly when :func:`window_ok` holds; inf where the window
        holds a NaN or inf.
    """
    theta, rate = window_peaks(x, dt, criterion.window, key)
    peak = np.maximum(theta / criterion.theta_max, rate / criterion.thetadot_max)
    return np.where(np.isnan(peak), np.inf, peak)


def blown_up(x: np.ndarray, blowup: float | None) -> np.ndarray:
    """Whether each trajectory has a non-finite state, or a pendulum state beyond ``blowup``.

    Parameters
    ----------
    x : ndarray, (B, N + 1, 6) or (N + 1, 6)
        States, rad and rad/s.
    blowup : float or None
        Bound on |θ|, |θ̇| anywhere (exclusive: exactly ``blowup`` is fine); ``None``
        checks finiteness only.

    Returns
    -------
    ndarray of bool, (B,) or scalar
    """
    x = np.asarray(x, dtype=float)
    bad = ~np.isfinite(x).all(axis=(-2, -1))
    if blowup is not None:
        with np.errstate(invalid="ignore"):
            bad |= (np.abs(x[..., :4]) > blowup).any(axis=(-2, -1))
    return bad


def is_success(x: np.ndarray, dt: float, criterion: Any, key: str = "evaluate.success") -> np.ndarray:
    """The success criterion of the module docstring.

    Parameters
    ----------
    x : ndarray, (B, N + 1, 6) or (N + 1, 6)
        States on the grid ``t_k = k dt``, rad and rad/s.
    dt : float
        Grid step, s.
    criterion : object
        Anything with ``window``, ``theta_max``, ``thetadot_max`` and optionally
        ``blowup`` (``cfg.evaluate.success``, ``cfg.filter.final``).
    key : str
        Configuration section named in error messages.

    Returns
    -------
    ndarray of bool, (B,) or scalar
    """
    ok = window_ok(x, dt, criterion.window, criterion.theta_max, criterion.thetadot_max, key=f"{key}.window")
    return ok & ~blown_up(x, getattr(criterion, "blowup", None))


__all__ = ["window_length", "window_peaks", "window_ok", "settling_margin", "blown_up", "is_success"]


# ---------------------------------------------------------------------- cost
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
