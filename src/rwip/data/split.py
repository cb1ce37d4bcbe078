"""The train/test split of a clean set and the files of ``Paths.clean(set)``.

Files (all Parquet, written atomically)::

    train.parquet       steps table of the training trajectories (rwip.data.trajectories)
    train_meta.parquet  their metadata (x0_*, p_*, status, cost, …), sorted by traj_id
    test.parquet        steps of the held-out test trajectories (thesis: 500 per set)
    test_meta.parquet   their metadata, sorted by traj_id
    rules.csv           kept / rejected counts per filter rule
    metrics.json        counts and kept fraction beside the thesis's

The test set is ``filter.test_size`` clean trajectories drawn without replacement by
``numpy.random.default_rng(filter.seed)`` from the sorted clean ids; the rest train.
Clean trajectories only, so every test initial state has an OCP optimum to compare
against (docs/errata.md E6).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from rwip.data.trajectories import write_parquet
from rwip.errors import ConfigError

TRAIN_STEPS = "train.parquet"
TRAIN_META = "train_meta.parquet"
TEST_STEPS = "test.parquet"
TEST_META = "test_meta.parquet"
RULES_TABLE = "rules.csv"


def split_ids(clean_ids: np.ndarray, test_size: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Split clean trajectory ids into (train, test), both sorted.

    Parameters
    ----------
    clean_ids : ndarray of int, (B,)
    test_size : int
        ``filter.test_size``; must leave at least one training trajectory.
    seed : int
        ``filter.seed``.

    Raises
    ------
    ConfigError
        Fewer clean trajectories than ``test_size + 1`` (names the key).
    """
    ids = np.sort(np.asarray(clean_ids, dtype=np.int64))
    if test_size >= len(ids):
        raise ConfigError(
            "filter.test_size", f"{test_size} test trajectories need more than the "
            f"{len(ids)} clean ones (generate more, or lower filter.test_size)"
        )
    rng = np.random.default_rng(seed)
    test = np.sort(rng.choice(ids, size=test_size, replace=False))
    train = np.setdiff1d(ids, test)
    return train, test


def write_clean(folder: Path, steps: pd.DataFrame, meta: pd.DataFrame, train_ids: np.ndarray,
                test_ids: np.ndarray, rules: pd.DataFrame) -> dict[str, Path]:
    """Write the split's files into ``folder``; returns them by name."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for name, ids, steps_name, meta_name in (("train", train_ids, TRAIN_STEPS, TRAIN_META),
                                              ("test", test_ids, TEST_STEPS, TEST_META)):
        s = steps[steps["traj_id"].isin(ids)].sort_values(["traj_id", "k"], kind="stable")
        m = meta[meta["traj_id"].isin(ids)].sort_values("traj_id", kind="stable")
        write_parquet(s.reset_index(drop=True), folder / steps_name)
        write_parquet(m.reset_index(drop=True), folder / meta_name)
        out[name] = folder / steps_name
        out[name + "_meta"] = folder / meta_name
    tmp = folder / f".{RULES_TABLE}.tmp"
    rules.to_csv(tmp, index=False)
    tmp.replace(folder / RULES_TABLE)
    out["rules"] = folder / RULES_TABLE
    return out
