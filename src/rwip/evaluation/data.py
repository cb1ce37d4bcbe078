"""The held-out test sets: OCP optima to start from and compare against.

``Paths.clean(set)`` holds (filter stage):

* ``test.parquet`` — steps table (:mod:`rwip.data.trajectories`): the OCP optimal
  trajectories, ``i1, i2`` NaN on each final row;
* ``test_meta.parquet`` — one row per ``traj_id``: ``x0_*``, the plant parameters
  ``p_*`` in :data:`rwip.plant.PARAM_NAMES` order and ``cost`` (the optimum's
  :func:`rwip.criteria.trajectory_cost`).

The evaluation uses the first ``n`` trajectories in the metadata's row order.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from rwip.data.trajectories import (
    PARAM_COLUMNS, STEP_COLUMNS, X0_COLUMNS, DataError, params_from_meta, read_parquet, to_arrays,
)

TEST_STEPS = "test.parquet"
TEST_META = "test_meta.parquet"


@dataclass
class TestSet:
    """One parameter set's test trajectories, as arrays.

    Attributes
    ----------
    name : str
        Set name (``nominal``, ``perturbed``).
    traj_id : ndarray of int64, (B,)
    x0 : ndarray, (B, 6)
        Initial states, rad and rad/s.
    params : ndarray, (B, N_PARAMS)
        Plant parameters of each trajectory.
    x_ocp : ndarray, (B, N + 1, 6)
        OCP optimal states.
    u_ocp : ndarray, (B, N, 2)
        OCP optimal currents, A.
    cost_ocp : ndarray, (B,)
        OCP optimal cost J_OCP.
    """

    __test__ = False  # not a pytest class

    name: str
    traj_id: np.ndarray
    x0: np.ndarray
    params: np.ndarray
    x_ocp: np.ndarray
    u_ocp: np.ndarray
    cost_ocp: np.ndarray

    def __len__(self) -> int:
        return int(self.traj_id.shape[0])

    def head(self, n: int) -> "TestSet":
        """The first ``n`` trajectories."""
        return TestSet(self.name, self.traj_id[:n], self.x0[:n], self.params[:n], self.x_ocp[:n],
                       self.u_ocp[:n], self.cost_ocp[:n])


def load_test_set(folder: Path, name: str, n: int, n_steps: int) -> TestSet:
    """Read the first ``n`` test trajectories of one set.

    Parameters
    ----------
    folder : Path
        ``Paths.clean(name)``.
    name : str
        Set name (for labels and messages).
    n : int
        Trajectories to take (``evaluate.n_test``).
    n_steps : int
        Expected intervals per trajectory, N = ``ocp.horizon / ocp.dt``.

    Raises
    ------
    DataError
        Naming the file and the column or key that is wrong.
    """
    meta_path, steps_path = Path(folder) / TEST_META, Path(folder) / TEST_STEPS
    meta = read_parquet(meta_path, required=("traj_id", *X0_COLUMNS, *PARAM_COLUMNS, "cost"))
    if len(meta) < n:
        raise DataError(f"{meta_path}: holds {len(meta)} trajectories but evaluate.n_test is {n}")
    if meta["traj_id"].duplicated().any():
        raise DataError(f"{meta_path}: column traj_id has duplicates")
    meta = meta.iloc[:n]
    ids = meta["traj_id"].to_numpy(dtype=np.int64)
    steps = read_parquet(steps_path, required=STEP_COLUMNS)
    steps = steps[steps["traj_id"].isin(ids)]
    counts = steps.groupby("traj_id").size().reindex(ids)
    if counts.isna().any():
        missing = ids[counts.isna().to_numpy()][:5].tolist()
        raise DataError(f"{steps_path}: no steps for traj_id {missing} listed in {meta_path.name}")
    if (counts != n_steps + 1).any():
        bad = counts[counts != n_steps + 1]
        raise DataError(
            f"{steps_path}: traj_id {int(bad.index[0])} has {int(bad.iloc[0])} rows, expected "
            f"ocp.horizon / ocp.dt + 1 = {n_steps + 1}"
        )
    sorted_ids, x, u = to_arrays(steps)
    # to_arrays sorts by traj_id; put the rows back in the metadata's order.
    order = pd.Index(sorted_ids).get_indexer(ids)
    x, u = x[order], u[order]
    x0 = meta[list(X0_COLUMNS)].to_numpy(dtype=float)
    if not np.allclose(x0, x[:, 0], rtol=1e-9, atol=1e-9):
        b = int(np.nonzero(~np.isclose(x0, x[:, 0], rtol=1e-9, atol=1e-9).all(axis=1))[0][0])
        raise DataError(f"{meta_path}: x0_* of traj_id {ids[b]} differ from its k = 0 row in {steps_path.name}")
    if not np.isfinite(u).all():
        b = int(np.nonzero(~np.isfinite(u).all(axis=(1, 2)))[0][0])
        raise DataError(f"{steps_path}: traj_id {ids[b]} has NaN currents i1/i2 before its final row")
    cost = meta["cost"].to_numpy(dtype=float)
    if not (np.isfinite(cost) & (cost > 0)).all():
        b = int(np.nonzero(~(np.isfinite(cost) & (cost > 0)))[0][0])
        raise DataError(f"{meta_path}: column cost of traj_id {ids[b]} is {cost[b]!r} (needs a finite J_OCP > 0)")
    return TestSet(name=name, traj_id=ids, x0=x0, params=params_from_meta(meta), x_ocp=x, u_ocp=u, cost_ocp=cost)


__all__ = ["TestSet", "load_test_set", "TEST_STEPS", "TEST_META"]
