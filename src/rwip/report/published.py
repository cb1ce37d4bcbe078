"""The thesis's published numbers, read from ``thesis_values.yaml`` (the one hand-typed source).

Unlike :mod:`rwip.thesis` (cached, fixed path: what the rig's tables use), this
loader takes a path, so a test can point the report at a changed copy and see the
report change; the default is the same file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from rwip.thesis import THESIS_VALUES

#: Top-level sections the report reads; a file without one of them is rejected at once,
#: naming the key, instead of failing halfway through a table.
REQUIRED = ("table_4_1", "table_4_2", "table_4_3", "table_4_4", "table_4_5", "table_4_6",
            "cost_ratio_mean", "cost_ratio_std", "data_counts", "training")


@dataclass(frozen=True)
class Published:
    """The parsed thesis values with typed accessors.

    Attributes
    ----------
    data : dict
        The whole YAML file.
    path : Path
        Where it was read from.
    """

    data: dict[str, Any]
    path: Path

    # ------------------------------------------------------------ Table 4.1
    def table_4_1(self) -> dict[str, tuple[float, str]]:
        """Parameter key -> (value, unit) as printed (``I_w`` keeps the printed typo)."""
        return {k: (float(v[0]), str(v[1])) for k, v in self.data["table_4_1"].items()}

    # ------------------------------------------------------- Tables 4.2, 4.3
    def failures(self, table: str) -> tuple[int, dict[str, list[int]]]:
        """Trajectories per run and set -> failures of every printed run (``table_4_2``/``table_4_3``)."""
        t = self.data[table]
        return int(t["n"]), {s: [int(f) for f in runs] for s, runs in t["failures"].items()}

    # ------------------------------------------------------------ Table 4.4
    def table_4_4(self) -> tuple[int, dict[str, dict[str, int]]]:
        """Trajectories per cell, and role -> set -> successes."""
        t = self.data["table_4_4"]
        return int(t["n"]), {r: {s: int(k) for s, k in per.items()} for r, per in t["successes"].items()}

    def cost_ratio(self) -> tuple[dict[str, float], float]:
        """Role -> mean relative cost (Fig 4-5 text), and the common standard deviation."""
        return {r: float(v) for r, v in self.data["cost_ratio_mean"].items()}, float(self.data["cost_ratio_std"])

    # ------------------------------------------------------- Tables 4.5, 4.6
    def table_4_5(self) -> tuple[int, dict[str, dict[int, int]]]:
        """Trials per cell, and role -> added mass (g) -> successes."""
        t = self.data["table_4_5"]
        return int(t["n"]), {r: dict(zip(map(int, t["masses_g"]), map(int, v))) for r, v in t["successes"].items()}

    def table_4_6(self) -> tuple[float, dict[str, dict[int, float]]]:
        """The printed scale (cost = printed × scale), and role -> mass (g) -> cost as printed."""
        t = self.data["table_4_6"]
        return float(t["scale"]), {r: dict(zip(map(int, t["masses_g"]), map(float, v))) for r, v in t["cost"].items()}

    # --------------------------------------------------------- data, training
    def data_counts(self) -> tuple[dict[str, dict[str, int]], int]:
        """Set -> ``{generated, kept}``, and test trajectories per set."""
        d = self.data["data_counts"]
        sets = {s: {k: int(v) for k, v in per.items()} for s, per in d.items() if isinstance(per, dict)}
        return sets, int(d["test_per_set"])

    def training(self) -> dict[str, dict[str, int]]:
        """Role -> what the thesis states about its training (trajectories per set, epochs)."""
        return {r: {k: int(v) for k, v in per.items()} for r, per in self.data["training"].items()}


def load_published(path: Path | None = None) -> Published:
    """Read the thesis values (default: ``src/rwip/report/thesis_values.yaml``).

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    ValueError
        If it is not a mapping or lacks a section of :data:`REQUIRED` (named).
    """
    path = Path(path) if path is not None else THESIS_VALUES
    if not path.exists():
        raise FileNotFoundError(f"thesis values not found: {path}")
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of thesis values")
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise ValueError(f"{path}: missing section(s) {', '.join(missing)}")
    return Published(data, path)


__all__ = ["Published", "load_published", "REQUIRED"]
