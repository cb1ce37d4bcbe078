"""A synthetic imitation set: the saturated LQR in closed loop on the plant.

Tests and benchmarks need training data of the real shape without running the OCP:
closed-loop LQR rollouts (:func:`rwip.policies.lqr_policy` on the one plant model,
through :func:`rwip.plant.simulate`) written as clean-set files in the filter stage's
layout. The stage itself never uses this.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from rwip.config.schema import RwipConfig
from rwip.data.trajectories import params_columns, steps_frame, write_parquet
from rwip.plant import Plant, simulate
from rwip.policies.base import lqr_policy
from rwip.training.data import TRAIN_META, TRAIN_STEPS


def lqr_rollouts(cfg: RwipConfig, n: int, horizon: float, seed: int = 0, spread: float = 0.5,
                 perturbed: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-loop LQR trajectories from random initial states.

    Parameters
    ----------
    cfg : RwipConfig
        ``plant.params`` (the nominal plant), ``ocp.Q/R/dt``, ``plant.i_max``.
    n : int
        Trajectories.
    horizon : float
        s (a multiple of ``ocp.dt``).
    seed : int
        Seed of the initial states (and parameter draws).
    spread : float
        Fraction of the sampling ranges (``sampling.theta_max`` …) the initial states use.
    perturbed : bool
        Draw each trajectory's plant from ``sampling.perturbation`` (added mass at the
        holder, spring and friction scales: :meth:`PlantParams.perturbed`); the LQR gain
        stays the nominal one.

    Returns
    -------
    x : ndarray, (n, N + 1, 6)
    u : ndarray, (n, N, 2)
        Applied currents, A.
    p : ndarray, (n, N_PARAMS)
        Plant parameters of each trajectory.
    """
    plant = Plant(cfg.plant.params.to_params())
    policy = lqr_policy(plant, cfg.ocp.Q, cfg.ocp.R, cfg.ocp.dt, cfg.plant.i_max)
    rng = np.random.default_rng(seed)
    s = cfg.sampling
    hi = spread * np.array([s.theta_max, s.theta_max, s.thetadot_max, s.thetadot_max, s.phidot_max, s.phidot_max])
    x0 = rng.uniform(-hi, hi, (n, 6))
    p = np.array(plant.param_matrix(n))
    if perturbed:
        pert, base = s.perturbation, plant.params
        p = np.stack([
            base.perturbed(rng.uniform(*pert.mass_frac), rng.uniform(*pert.spring_scale),
                           rng.uniform(*pert.friction_scale), cfg.plant.mass_holder_height).to_vector()
            for _ in range(n)
        ])
    res = simulate(x0, policy, horizon, cfg.ocp.dt, plant=plant, params=p, i_max=cfg.plant.i_max,
                   wheel_speed_max=cfg.plant.wheel_speed_max)
    return res.x, res.u, p


def write_clean_set(folder: Path, x: np.ndarray, u: np.ndarray, p: np.ndarray, dt: float,
                    first_id: int = 0) -> None:
    """Write ``train.parquet`` and ``train_meta.parquet`` as the filter stage does."""
    ids = np.arange(first_id, first_id + len(x))
    write_parquet(steps_frame(ids, x, u, dt), Path(folder) / TRAIN_STEPS)
    meta = pd.DataFrame([{"traj_id": int(i), **params_columns(row)} for i, row in zip(ids, p)])
    write_parquet(meta, Path(folder) / TRAIN_META)
