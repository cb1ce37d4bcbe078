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


#: What the rig and the physics allow a perturbation to be: the mass holder takes at most
#: 20 weights of 50 g (1 kg ≈ 0.67 m_p); springs from a tenth to twice their stiffness;
#: joint friction up to five times; spring rest angles within ±0.2 rad.
PERTURBATION_BOUNDS = {"mass_frac": (0.0, 0.7), "spring_scale": (0.1, 2.0), "friction_scale": (0.0, 5.0),
                       "rest_offset": (-0.2, 0.2)}


def bounded(section: str, key: str, values: list[float]) -> None:
    """Every value of ``section.key`` within :data:`PERTURBATION_BOUNDS`."""
    lo, hi = PERTURBATION_BOUNDS[key]
    bad = [v for v in values if not lo <= v <= hi]
    if bad:
        raise ValueError(f"{section}.{key}: values must lie in [{lo}, {hi}] (got {bad})")
