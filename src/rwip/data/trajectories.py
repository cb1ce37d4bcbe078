"""Trajectory tables: one row per time step, plus one metadata row per trajectory.

Steps table columns: ``traj_id`` (int64), ``k`` (int32, step index), ``t`` (s), the six
state columns of :data:`rwip.plant.STATE_NAMES` at step k, and the currents ``i1, i2``
applied on [t_k, t_k+1) (NaN on the final row k = N, which has no interval).

Metadata table: ``traj_id`` plus anything per trajectory (initial state ``x0_*``,
plant parameters ``p_*`` in :data:`rwip.plant.PARAM_NAMES` order, solver ``status``,
``success``, ``iterations``, ``solve_time``, ``cost``, ...).

Files are written atomically (temporary file, then rename), so a killed writer never
leaves a half-written file under the final name.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from rwip.errors import DataError
from rwip.plant.model import INPUT_NAMES, STATE_NAMES
from rwip.plant.params import N_PARAMS, PARAM_NAMES, PlantParams

STEP_COLUMNS: tuple[str, ...] = ("traj_id", "k", "t", *STATE_NAMES, *INPUT_NAMES)
X0_COLUMNS: tuple[str, ...] = tuple(f"x0_{n}" for n in STATE_NAMES)
PARAM_COLUMNS: tuple[str, ...] = tuple(f"p_{n}" for n in PARAM_NAMES)


def steps_frame(traj_ids: Sequence[int], x: np.ndarray, u: np.ndarray, dt: float) -> pd.DataFrame:
    """Build a steps table from arrays.

    Parameters
    ----------
    traj_ids : sequence of int, length B
    x : ndarray, (B, N + 1, 6)
        States, rad and rad/s.
    u : ndarray, (B, N, 2)
        Currents, A.
    dt : float
        Step, s.
    """
    b, n1, _ = x.shape
    u_full = np.concatenate([u, np.full((b, 1, 2), np.nan)], axis=1)
    data = {
        "traj_id": np.repeat(np.asarray(traj_ids, dtype=np.int64), n1),
        "k": np.tile(np.arange(n1, dtype=np.int32), b),
        "t": np.tile(np.arange(n1) * dt, b),
    }
    for j, name in enumerate(STATE_NAMES):
        data[name] = x[:, :, j].ravel()
    for j, name in enumerate(INPUT_NAMES):
        data[name] = u_full[:, :, j].ravel()
    return pd.DataFrame(data)


def to_arrays(steps: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`steps_frame` for equal-length trajectories.

    Returns ``traj_ids (B,)``, ``x (B, N + 1, 6)``, ``u (B, N, 2)``, sorted by traj_id.
    """
    steps = steps.sort_values(["traj_id", "k"], kind="stable")
    ids = steps["traj_id"].unique()
    n1 = len(steps) // len(ids)
    x = steps[list(STATE_NAMES)].to_numpy().reshape(len(ids), n1, 6)
    u = steps[list(INPUT_NAMES)].to_numpy().reshape(len(ids), n1, 2)[:, :-1]
    return ids, x, u


def params_from_meta(meta: pd.DataFrame) -> np.ndarray:
    """Per-trajectory parameter matrix ``(B, N_PARAMS)`` from ``p_*`` columns."""
    missing = [c for c in PARAM_COLUMNS if c not in meta.columns]
    if missing:
        raise DataError(f"metadata lacks parameter columns {missing[:3]}...")
    return meta[list(PARAM_COLUMNS)].to_numpy(dtype=float)


def params_columns(params: PlantParams | np.ndarray) -> dict[str, float]:
    """``{"p_m_p": ..., ...}`` for one parameter set."""
    vec = params.to_vector() if isinstance(params, PlantParams) else np.asarray(params, float)
    assert vec.shape == (N_PARAMS,)
    return dict(zip(PARAM_COLUMNS, vec.tolist()))


def write_parquet(df: pd.DataFrame, path: Path) -> None:
    """Write ``df`` to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    pq.write_table(pa.Table.from_pandas(df, preserve_index=False), tmp)
    os.replace(tmp, path)


def read_parquet(path: Path, columns: Iterable[str] | None = None, required: Iterable[str] = ()) -> pd.DataFrame:
    """Read a Parquet file or folder of shards; a missing/corrupt file or column raises
    :class:`DataError` naming it."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"data file not found: {path}")
    try:
        if path.is_dir():
            files = sorted(p for p in path.glob("*.parquet"))
            if not files:
                raise DataError(f"no Parquet shards in {path}")
            frames = []
            for f in files:
                frames.append(_read_one(f, columns))
            df = pd.concat(frames, ignore_index=True)
        else:
            df = _read_one(path, columns)
    except DataError:
        raise
    missing = [c for c in required if c not in df.columns]
    if missing:
        raise DataError(f"{path}: missing column(s) {', '.join(missing)}")
    return df


def _read_one(path: Path, columns: Iterable[str] | None) -> pd.DataFrame:
    try:
        return pq.read_table(path, columns=list(columns) if columns else None).to_pandas()
    except (pa.ArrowInvalid, OSError, KeyError) as exc:
        raise DataError(f"cannot read {path}: {exc}") from None
