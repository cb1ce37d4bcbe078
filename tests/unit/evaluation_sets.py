"""Test sets for the evaluation tests, built through the Plant and LQR (no tests here).

The filter stage's real test sets hold OCP optima; here the "reference" trajectories
are closed-loop rollouts of the nominal LQR (per-row plants), written in exactly the
filter's file format, so that the answers are known: replaying their currents or
running the same LQR must give a cost ratio of exactly 1.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from rwip.criteria import trajectory_cost
from rwip.data.trajectories import X0_COLUMNS, params_columns, steps_frame, write_parquet
from rwip.evaluation.data import TEST_META, TEST_STEPS
from rwip.evaluation.rollout import RolloutSettings, rollout
from rwip.plant import Plant, PlantParams
from rwip.policies import lqr_policy

#: On top of the shared shrunk configuration (tests/conftest.py): a 1.5 s horizon, small
#: test sets, no trained models.
EVAL = [
    "ocp.horizon=1.5",
    "evaluate.n_test=6",
    "evaluate.table_n=4",
    "evaluate.policies=[free,lqr,ocp_replay]",
    "evaluate.mpc.n_traj=0",
]


def initial_states(rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
    """States well inside the LQR's region of attraction (rad, rad/s)."""
    return np.column_stack([
        rng.uniform(-0.05, 0.05, (n, 2)) * scale,
        rng.uniform(-0.2, 0.2, (n, 2)) * scale,
        rng.uniform(-20, 20, (n, 2)) * scale,
    ])


def perturbed_params(rng: np.random.Generator, n: int, base: PlantParams | None = None) -> np.ndarray:
    """(n, N_PARAMS) changed-parameter plants of the thesis's ranges (docs/errata.md E6)."""
    base = base or PlantParams()
    return np.stack([
        base.perturbed(rng.uniform(0, 0.3), rng.uniform(0.8, 1.0), rng.uniform(0.8, 1.2), 0.31).to_vector()
        for _ in range(n)
    ])


def write_lqr_set(folder: Path, cfg, x0: np.ndarray, params: np.ndarray, first_id: int = 0) -> None:
    """Write ``test.parquet`` / ``test_meta.parquet`` with nominal-LQR rollouts as reference."""
    settings = RolloutSettings.from_config(cfg)
    nominal = cfg.plant.params.to_params()
    policy = lqr_policy(Plant(nominal), cfg.ocp.Q, cfg.ocp.R, cfg.ocp.dt, i_max=cfg.plant.i_max)
    res = rollout(policy, x0, params, settings)
    ids = np.arange(first_id, first_id + len(x0))
    write_parquet(steps_frame(ids, res.x, res.u, cfg.ocp.dt), Path(folder) / TEST_STEPS)
    cost = trajectory_cost(res.x, res.u, cfg.ocp.Q, cfg.ocp.R, cfg.ocp.dt)
    rows = []
    for b, traj in enumerate(ids):
        rows.append({"traj_id": int(traj), **dict(zip(X0_COLUMNS, x0[b])), **params_columns(params[b]),
                     "cost": float(cost[b]), "success": True, "status": "Solve_Succeeded"})
    write_parquet(pd.DataFrame(rows), Path(folder) / TEST_META)
