"""Batched closed-loop rollouts of any policy on the plant."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from rwip.plant.params import PlantParams
from rwip.plant.plant import Plant


class StepPolicy(Protocol):
    """What :func:`simulate` needs of a policy (see :mod:`rwip.policies`)."""

    def reset(self, batch: int) -> None: ...

    def act(self, x: np.ndarray) -> np.ndarray: ...


@dataclass
class SimulationResult:
    """A batch of rollouts.

    Attributes
    ----------
    t : ndarray, (N + 1,)
        Time of every state sample, s.
    x : ndarray, (B, N + 1, 6)
        States; ``x[:, 0]`` is the initial state.
    u : ndarray, (B, N, 2)
        Currents applied on each interval (after saturation and the speed limit), A.
    u_cmd : ndarray, (B, N, 2)
        Currents the policy asked for, A.
    speed_limited : ndarray, (B, N, 2) of bool
        Where the wheel-speed limit cut the current.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    u_cmd: np.ndarray
    speed_limited: np.ndarray


def limit_currents(
    u: np.ndarray, x: np.ndarray, i_max: float, wheel_speed_max: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """Saturate currents at ±``i_max`` and stop wheels accelerating past their limit.

    A current that would drive a wheel already at or beyond ``wheel_speed_max`` (rad/s)
    further in the same direction is set to zero, as the drive of the rig does; braking
    currents pass. Returns the applied currents ``(B, 2)`` and a mask of cuts ``(B, 2)``.
    """
    u = np.clip(np.nan_to_num(u, nan=0.0), -i_max, i_max)
    if wheel_speed_max is None:
        return u, np.zeros(u.shape, dtype=bool)
    w = x[:, 4:6]
    cut = (np.abs(w) >= wheel_speed_max) & (np.sign(u) == np.sign(w)) & (u != 0)
    return np.where(cut, 0.0, u), cut


def simulate(
    x0: np.ndarray,
    policy: StepPolicy,
    T: float,
    dt: float,
    plant: Plant | None = None,
    params: PlantParams | list | np.ndarray | None = None,
    *,
    i_max: float,
    wheel_speed_max: float | None = None,
    substeps: int = 1,
) -> SimulationResult:
    """Roll a policy out from a batch of initial states.

    Parameters
    ----------
    x0 : ndarray, (B, 6) or (6,)
        Initial states.
    policy : StepPolicy
        ``reset(B)`` is called once, then ``act(x) -> u`` (B, 2) every ``dt``.
    T, dt : float
        Horizon and control period, s; ``T`` must be a multiple of ``dt``.
    plant : Plant, optional
        The model (nominal parameters if omitted).
    params : optional
        Per-row parameters (one set, a list of B sets or a (B, N_PARAMS) array).
    i_max : float
        Current saturation, A (keyword only, no default: ``plant.i_max``).
    wheel_speed_max : float, optional
        Wheel speed limit, rad/s (none by default).
    substeps : int
        RK4 steps per control period (zero-order hold on the current).
    """
    plant = plant or Plant()
    n_steps = int(round(T / dt))
    if n_steps <= 0 or abs(n_steps * dt - T) > 1e-9 * max(1.0, T):
        raise ValueError(f"horizon T={T} s must be a positive multiple of dt={dt} s")
    x = np.atleast_2d(np.asarray(x0, dtype=float)).copy()
    batch = x.shape[0]
    p = plant.param_matrix(batch, params)
    xs = np.empty((batch, n_steps + 1, 6))
    us = np.empty((batch, n_steps, 2))
    cmd = np.empty((batch, n_steps, 2))
    cut = np.zeros((batch, n_steps, 2), dtype=bool)
    xs[:, 0] = x
    policy.reset(batch)
    h = dt / substeps
    for k in range(n_steps):
        u_cmd = np.asarray(policy.act(x), dtype=float).reshape(batch, 2)
        u, cut[:, k] = limit_currents(u_cmd, x, i_max, wheel_speed_max)
        for _ in range(substeps):
            x = plant.step(x, u, h, params=p)
        xs[:, k + 1] = x
        us[:, k] = u
        cmd[:, k] = u_cmd
    return SimulationResult(t=np.arange(n_steps + 1) * dt, x=xs, u=us, u_cmd=cmd, speed_limited=cut)
