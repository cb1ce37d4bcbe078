"""What every section of the configuration schema shares: strict frozen sections and
the small validators several sections use."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict


class Section(BaseModel):
    """A configuration section: unknown keys are errors, values are read-only."""

    model_config = ConfigDict(extra="forbid", frozen=True)


def multiple(value: float, step: float) -> bool:
    """Whether ``value`` is a whole multiple (>= 1) of ``step``, to rounding."""
    n = round(value / step)
    return n >= 1 and abs(n * step - value) <= 1e-9 * max(1.0, value)


def interval(v: list[float]) -> list[float]:
    """``[low, high]`` with ``low <= high``."""
    if len(v) != 2 or v[0] > v[1]:
        raise ValueError(f"must be [low, high] with low <= high, got {v}")
    return v


def location(loc: tuple[Any, ...]) -> str:
    """A pydantic error location as the dotted configuration key."""
    return ".".join(str(p) for p in loc if not str(p).startswith("function-after"))
