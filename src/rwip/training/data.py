"""The imitation data of one training job: the first n trajectories of each clean set.

Reads the filter stage's ``train.parquet`` (steps) and ``train_meta.parquet`` (one row
per trajectory: its plant parameters ``p_*``, for the closed-loop checks of
:mod:`rwip.training.selection`) of ``data/clean/<set>/`` (``Paths.clean``); the test
files are never opened here.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rwip.data.split import TRAIN_META, TRAIN_STEPS  # the filter stage's file names
from rwip.data.trajectories import PARAM_COLUMNS, STEP_COLUMNS, params_from_meta, read_parquet, to_arrays
from rwip.errors import DataError
from rwip.plant.model import INPUT_NAMES, STATE_NAMES

log = logging.getLogger(__name__)


@dataclass
class ImitationSet:
    """Equal-length trajectories from one or more clean sets.

    Attributes
    ----------
    x : ndarray, (B, N + 1, 6)
        States, rad and rad/s.
    u : ndarray, (B, N, 2)
        OCP currents, A.
    traj_id : ndarray, (B,)
        ``traj_id`` within its set.
    source : ndarray of str, (B,)
        The set each trajectory came from (``nominal``, ``perturbed``).
    params : ndarray, (B, N_PARAMS)
        The plant parameters each trajectory was solved on (:data:`rwip.plant.PARAM_NAMES` order).
    """

    x: np.ndarray
    u: np.ndarray
    traj_id: np.ndarray
    source: np.ndarray
    params: np.ndarray

    def __len__(self) -> int:
        return len(self.traj_id)

    def fingerprint(self) -> str:
        """Hash of the data (arrays and provenance): a resume must see the same data."""
        h = hashlib.sha256()
        for arr in (self.x, self.u, self.traj_id, self.source.astype(str), self.params):
            h.update(np.ascontiguousarray(arr).tobytes())
        return h.hexdigest()[:16]

    def head_steps(self, n_steps: int) -> "ImitationSet":
        """The first ``n_steps`` control steps of every trajectory (states 0 … n_steps)."""
        return ImitationSet(self.x[:, : n_steps + 1], self.u[:, :n_steps], self.traj_id, self.source, self.params)

    def subset(self, rows: np.ndarray) -> "ImitationSet":
        return ImitationSet(self.x[rows], self.u[rows], self.traj_id[rows], self.source[rows], self.params[rows])


def read_set(folder: Path, n: int, set_name: str) -> ImitationSet:
    """The first ``n`` trajectories (by ``traj_id``) of one clean set's training split.

    Parameters
    ----------
    folder : Path
        ``data/clean/<set>/``.
    n : int
        How many; with fewer available, a warning and all of them.
    set_name : str
        Label stored in ``source``.

    Raises
    ------
    DataError
        Missing or corrupt file, a missing column, unequal lengths or non-finite values;
        the message names the file (and the column).
    """
    steps_path = Path(folder) / TRAIN_STEPS
    steps = read_parquet(steps_path, required=STEP_COLUMNS)
    meta_path = Path(folder) / TRAIN_META
    meta = read_parquet(meta_path, required=("traj_id", *PARAM_COLUMNS))
    ids = np.sort(steps["traj_id"].unique())
    missing_meta = np.setdiff1d(ids, meta["traj_id"].to_numpy())
    if len(missing_meta):
        raise DataError(f"{meta_path}: no metadata row for traj_id {missing_meta[:5].tolist()}")
    if len(ids) < n:
        log.warning("%s holds %d trajectories, fewer than the %d asked for: using all", steps_path, len(ids), n)
    keep = ids[:n]
    steps = steps[steps["traj_id"].isin(keep)]
    lengths = steps.groupby("traj_id").size()
    if lengths.nunique() != 1:
        raise DataError(f"{steps_path}: trajectories have unequal lengths {sorted(lengths.unique())[:5]} "
                        "(the training windows need one horizon)")
    traj_ids, x, u = to_arrays(steps)
    for j, col in enumerate(STATE_NAMES):
        if not np.isfinite(x[..., j]).all():
            raise DataError(f"{steps_path}: column {col} has non-finite values")
    for j, col in enumerate(INPUT_NAMES):
        if not np.isfinite(u[..., j]).all():
            raise DataError(f"{steps_path}: column {col} has non-finite values before the last step")
    params = params_from_meta(meta.set_index("traj_id").loc[traj_ids].reset_index())
    if not np.isfinite(params).all():
        raise DataError(f"{meta_path}: plant parameter columns p_* have non-finite values")
    return ImitationSet(x, u, np.asarray(traj_ids, dtype=np.int64), np.full(len(traj_ids), set_name), params)


def load_job_data(folders: dict[str, Path], counts: dict[str, int]) -> ImitationSet:
    """Concatenate the first ``counts[set]`` trajectories of each set (sets with 0 skipped).

    Parameters
    ----------
    folders : dict
        Set name -> ``data/clean/<set>/``.
    counts : dict
        Set name -> number of trajectories.
    """
    parts = [read_set(folders[s], n, s) for s, n in counts.items() if n > 0]
    if not parts:
        raise DataError("the training job asks for no trajectories (nominal = perturbed = 0)")
    n1 = {p.x.shape[1] for p in parts}
    if len(n1) != 1:
        raise DataError(f"clean sets have different horizons {sorted(n1)} steps: "
                        f"{', '.join(str(folders[s]) for s in counts if counts[s] > 0)}")
    return ImitationSet(
        x=np.concatenate([p.x for p in parts]), u=np.concatenate([p.u for p in parts]),
        traj_id=np.concatenate([p.traj_id for p in parts]), source=np.concatenate([p.source for p in parts]),
        params=np.concatenate([p.params for p in parts]),
    )
