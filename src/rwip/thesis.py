"""The thesis's published numbers, read from the project's one hand-typed source,
``src/rwip/report/thesis_values.yaml``, so that no stage, table or report keeps a second
copy of what the thesis printed."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import yaml

#: ``src/rwip/report/thesis_values.yaml``.
THESIS_VALUES = Path(__file__).resolve().parent / "report" / "thesis_values.yaml"

#: Roles of ``evaluate.roles`` that the thesis's rig tables have columns for, and the
#: thesis's figure numbers of their trials (4-10..4-13 and 4-14..4-17 for 0..300 g).
THESIS_ROLES = ("nominal_nn", "robust_nn")


@functools.lru_cache(maxsize=1)
def thesis_values() -> dict[str, Any]:
    """The whole file, parsed (a missing or broken file is an error naming it)."""
    if not THESIS_VALUES.exists():
        raise FileNotFoundError(f"thesis values not found: {THESIS_VALUES}")
    return yaml.safe_load(THESIS_VALUES.read_text())


def table_4_1() -> dict[str, float]:
    """Parameter key -> Table 4.1 value (I_p: the x/y value; I_w: the printed typo)."""
    return {k: float(v[0]) for k, v in thesis_values()["table_4_1"].items()}


def table_4_5() -> dict[str, dict[int, int]]:
    """Role (``nominal_nn``, ``robust_nn``) -> added mass g -> successes out of ``n``."""
    t = thesis_values()["table_4_5"]
    return {role: dict(zip(t["masses_g"], counts)) for role, counts in t["successes"].items()}


def table_4_5_n() -> int:
    """Trials per cell of Table 4.5 (10)."""
    return int(thesis_values()["table_4_5"]["n"])


def table_4_6() -> tuple[dict[str, dict[int, float]], float]:
    """Role -> added mass g -> average cost *as printed*, and the printed scale (1e-4)."""
    t = thesis_values()["table_4_6"]
    return {role: dict(zip(t["masses_g"], v)) for role, v in t["cost"].items()}, float(t["scale"])


__all__ = ["THESIS_VALUES", "thesis_values", "table_4_1", "table_4_5", "table_4_5_n", "table_4_6"]
