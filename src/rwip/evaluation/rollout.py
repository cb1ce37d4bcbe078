"""Closed-loop rollouts of any policy over a test set, and their per-trajectory scores.

Every rollout goes through :func:`rwip.plant.simulate.simulate` (the one rollout
loop): RK4 at ``ocp.dt`` with ``ocp.rk4_substeps`` (the OCP's own integrator, so a
replayed optimum reproduces itself), over ``ocp.horizon``, currents saturated at
``plant.i_max`` and no further acceleration of a wheel at ``plant.wheel_speed_max``
(:func:`rwip.plant.simulate.limit_currents`, as the rig's drive does), each
trajectory on its own plant parameters.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from rwip.criteria import blown_up, is_success, window_ok
from rwip.criteria import trajectory_cost
from rwip.data.trajectories import PARAM_COLUMNS, X0_COLUMNS
from rwip.plant.plant import Plant
from rwip.plant.simulate import SimulationResult, simulate
from rwip.policies.base import Policy


@dataclass(frozen=True)
class RolloutSettings:
    """How a closed loop is simulated and scored.

    Attributes
    ----------
    horizon, dt : float
        Horizon and control period, s.
    substeps : int
        RK4 steps per control period.
    i_max : float
        Current saturation, A.
    wheel_speed_max : float or None
        Wheel speed limit, rad/s.
    q_diag, r_diag : tuple of float
        Cost weights (6,) and (2,).
    criterion : object
        Success criterion (``window``, ``theta_max``, ``thetadot_max``, ``blowup``).
    """

    horizon: float
    dt: float
    substeps: int
    i_max: float
    wheel_speed_max: float | None
    q_diag: tuple[float, ...]
    r_diag: tuple[float, ...]
    criterion: Any

    @classmethod
    def from_config(cls, cfg: Any) -> "RolloutSettings":
        """From a validated :class:`rwip.config.RwipConfig`."""
        return cls(
            horizon=cfg.ocp.horizon, dt=cfg.ocp.dt, substeps=cfg.ocp.rk4_substeps, i_max=cfg.plant.i_max,
            wheel_speed_max=cfg.plant.wheel_speed_max, q_diag=tuple(cfg.ocp.Q), r_diag=tuple(cfg.ocp.R),
            criterion=cfg.evaluate.success,
        )

    @property
    def n_steps(self) -> int:
        return int(round(self.horizon / self.dt))


def rollout(policy: Policy, x0: np.ndarray, params: np.ndarray, settings: RolloutSettings,
            plant: Plant | None = None) -> SimulationResult:
    """Simulate ``policy`` from every initial state on its own plant.

    Parameters
    ----------
    policy : Policy
        Any policy; ``reset(B)`` then ``act`` every ``dt``.
    x0 : ndarray, (B, 6)
        Initial states, rad and rad/s.
    params : ndarray, (B, N_PARAMS) or (N_PARAMS,)
        Plant parameters per row (one vector is broadcast).
    settings : RolloutSettings
    plant : Plant, optional
        Reused numeric front end.

    Returns
    -------
    SimulationResult
        ``x`` (B, N + 1, 6), ``u`` applied and ``u_cmd`` requested (B, N, 2), ``speed_limited``.
    """
    # Blown-up runs overflow inside the cost and the policies; they are scored as
    # failures, so the floating-point warnings carry no information.
    with np.errstate(over="ignore", invalid="ignore"):
        return simulate(
            x0, policy, T=settings.horizon, dt=settings.dt, plant=plant or Plant(), params=params,
            i_max=settings.i_max, wheel_speed_max=settings.wheel_speed_max, substeps=settings.substeps,
        )


def score(result: SimulationResult, settings: RolloutSettings, cost_ref: np.ndarray | None = None) -> pd.DataFrame:
    """Per-trajectory scores of a batch of rollouts.

    Parameters
    ----------
    result : SimulationResult
        ``x`` (B, N + 1, 6) etc.
    settings : RolloutSettings
    cost_ref : ndarray, (B,), optional
        Reference cost J_OCP of the same initial states; gives ``cost_ratio``.

    Returns
    -------
    pandas.DataFrame, B rows
        ``success``, ``settled`` (final window), ``blown_up``, ``cost`` (J of the
        applied currents, inf when blown up), ``cost_ratio`` (J / J_OCP), ``max_phidot``
        (max |φ̇| over both wheels, rad/s), ``saturation_time`` (s during which the
        policy asked for more than ``i_max`` on a channel), ``speed_limit_time`` (s during
        which the speed limit cut a current) and ``speed_limited`` (it cut at all).
    """
    x, u = result.x, result.u
    dt = settings.dt
    bad = blown_up(x, settings.criterion.blowup)
    with np.errstate(over="ignore", invalid="ignore"):
        cost = trajectory_cost(x, u, settings.q_diag, settings.r_diag, dt)
    cost = np.where(bad | ~np.isfinite(cost), np.inf, cost)
    with np.errstate(invalid="ignore"):
        saturated = (np.abs(result.u_cmd) > settings.i_max * (1 + 1e-12)).any(axis=2)
        max_phidot = np.nanmax(np.abs(x[:, :, 4:6]), axis=(1, 2))
    cut = result.speed_limited.any(axis=2)
    df = pd.DataFrame({
        "success": is_success(x, dt, settings.criterion),
        "settled": window_ok(x, dt, settings.criterion.window, settings.criterion.theta_max,
                             settings.criterion.thetadot_max, key="evaluate.success.window"),
        "blown_up": bad,
        "cost": cost,
        "max_phidot": max_phidot,
        "saturation_time": saturated.sum(axis=1) * dt,
        "speed_limit_time": cut.sum(axis=1) * dt,
        "speed_limited": cut.any(axis=1),
    })
    if cost_ref is not None:
        df.insert(4, "cost_ocp", np.asarray(cost_ref, dtype=float))
        df.insert(5, "cost_ratio", cost / df["cost_ocp"].to_numpy())
    return df


def evaluate_policy(policy: Policy, test_set: Any, settings: RolloutSettings, plant: Plant | None = None,
                    label: str | None = None) -> tuple[pd.DataFrame, SimulationResult, float]:
    """Roll ``policy`` out over a test set and score it.

    Parameters
    ----------
    policy : Policy
    test_set : TestSet
        ``x0`` (B, 6), ``params`` (B, N_PARAMS), ``cost_ocp`` (B,), ``traj_id`` (B,).
    settings : RolloutSettings
    plant : Plant, optional
    label : str, optional
        Name of the policy in the table (``policy.name`` by default).

    Returns
    -------
    table : pandas.DataFrame, B rows
        ``policy, set, traj_id``, the initial state ``x0_*``, parameters ``p_*`` and
        the columns of :func:`score`.
    result : SimulationResult
    seconds : float
        Wall time of the rollout.
    """
    t0 = time.perf_counter()
    result = rollout(policy, test_set.x0, test_set.params, settings, plant)
    seconds = time.perf_counter() - t0
    return score_table(result, test_set, settings, label or policy.name), result, seconds


def score_table(result: SimulationResult, test_set: Any, settings: RolloutSettings, label: str) -> pd.DataFrame:
    """The rows of :func:`evaluate_policy` for rollouts ``result`` of ``test_set`` (B rows)."""
    scores = score(result, settings, test_set.cost_ocp)
    head = pd.DataFrame({
        "policy": label,
        "set": test_set.name,
        "traj_id": np.asarray(test_set.traj_id, dtype=np.int64),
    })
    x0 = pd.DataFrame(np.asarray(test_set.x0), columns=list(X0_COLUMNS))
    p = pd.DataFrame(np.asarray(test_set.params), columns=list(PARAM_COLUMNS))
    return pd.concat([head, x0, p, scores], axis=1)


__all__ = ["RolloutSettings", "rollout", "score", "score_table", "evaluate_policy"]
