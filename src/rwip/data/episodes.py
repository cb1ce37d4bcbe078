"""The episode log: what one run on a rig (a trial or an identification record) leaves.

This is the file format only; running an episode is :func:`rwip.rig.episode.run_episode`,
which writes these logs, and the data stages (``identify``) read them without the rig
layer.

Log file: Parquet (written atomically), one row per tick ``k = 0 … N``:

``k, t`` · estimated state ``theta1 … phi2_dot`` (rad, rad/s) · written currents
``i1, i2`` (A, after the clamp; NaN on the final row) · policy output ``i1_cmd, i2_cmd`` ·
raw signals ``enc_theta1, enc_theta2, enc_phi1, enc_phi2`` (rad), ``gyro_x_v,
gyro_y_v`` (V), ``late`` · the twin's true state ``true_theta1 … true_phi2_dot`` (NaN on
hardware). The run's metadata (reason, tick of the stop, mass, initial position,
policy, config fingerprint …) is JSON in the Parquet key-value metadata ``rwip``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from rwip.errors import DataError
from rwip.plant.model import INPUT_NAMES, STATE_NAMES

#: Encoder order of the raw columns (and of :attr:`rwip.rig.base.Measurement.encoders`).
ENCODER_NAMES: tuple[str, ...] = ("theta1", "theta2", "phi1", "phi2")

RAW_COLUMNS = tuple(f"enc_{n}" for n in ENCODER_NAMES) + ("gyro_x_v", "gyro_y_v", "late")
TRUE_COLUMNS = tuple(f"true_{n}" for n in STATE_NAMES)
CMD_COLUMNS = tuple(f"{n}_cmd" for n in INPUT_NAMES)
LOG_COLUMNS = ("k", "t", *STATE_NAMES, *INPUT_NAMES, *CMD_COLUMNS, *RAW_COLUMNS, *TRUE_COLUMNS)


class DataFileError(DataError):
    """A rig log is missing or malformed; the message names the file (and column)."""


@dataclass
class EpisodeLog:
    """What happened in one run.

    Attributes
    ----------
    frame : DataFrame
        One row per tick, columns :data:`LOG_COLUMNS`.
    meta : dict
        Metadata; ``reason`` is ``completed`` or why the run stopped, ``stop_tick``
        the tick of the stop (None when completed).
    """

    frame: pd.DataFrame
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def reason(self) -> str:
        return str(self.meta.get("reason"))

    @property
    def completed(self) -> bool:
        return self.reason == "completed"

    def states(self) -> np.ndarray:
        """Estimated states ``(N + 1, 6)``."""
        return self.frame[list(STATE_NAMES)].to_numpy(float)

    def currents(self) -> np.ndarray:
        """Written currents ``(N, 2)`` A (the final row has none)."""
        return self.frame[list(INPUT_NAMES)].to_numpy(float)[:-1]


def write_episode(ep: EpisodeLog, path: Path) -> None:
    """Write a log atomically (temporary file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pandas(ep.frame, preserve_index=False)
    table = table.replace_schema_metadata({**(table.schema.metadata or {}), b"rwip": json.dumps(ep.meta, default=float).encode()})
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def read_episode(path: Path, required: tuple[str, ...] = LOG_COLUMNS) -> EpisodeLog:
    """Read a log written by :func:`write_episode`.

    Raises
    ------
    DataFileError
        Naming the file when it is missing, unreadable, or lacks a column.
    """
    path = Path(path)
    if not path.exists():
        raise DataFileError(f"rig log not found: {path}")
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise DataFileError(f"cannot read rig log {path}: {exc}") from None
    missing = [c for c in required if c not in table.column_names]
    if missing:
        raise DataFileError(f"{path}: missing column(s) {', '.join(missing)}")
    raw = (table.schema.metadata or {}).get(b"rwip")
    if raw is None:
        raise DataFileError(f"{path}: no rwip metadata (not written by rwip.rig)")
    return EpisodeLog(table.to_pandas(), json.loads(raw))


__all__ = [
    "EpisodeLog", "write_episode", "read_episode", "DataFileError", "LOG_COLUMNS", "RAW_COLUMNS",
    "TRUE_COLUMNS", "CMD_COLUMNS", "ENCODER_NAMES",
]
