"""The robustness benchmark's test states: the ``random`` protocol and the parameter ``map``.

Both draw initial states uniformly from the OCP data's sampling box
(``sampling.theta_max``, ``thetadot_max``, ``phidot_max``) and keep every one of them:
no state is filtered through an optimum, so a hard plant stays in the test.

``random``
    ``robustness.random.n`` states per set. The ``nominal`` set runs them on the
    nominal plant, the ``perturbed`` set on a plant per state drawn from
    ``sampling.perturbation`` (mass at the holder, spring and friction scales). Both
    sets use the *same* initial states, so the two columns are paired too.
``map``
    A grid of plants, ``mass_frac × spring_scale × friction_scale × rest_offset``, with
    the same ``robustness.map.n`` initial states in every cell. A cell is *in the
    training box* when its mass, spring and friction factors lie inside
    ``sampling.perturbation`` and its rest offset is zero.

State ``i`` of a stream is drawn from its own generator,
``SeedSequence([robustness.seed, crc32(stream), i])``: the states do not depend on the
batch size, on the policies evaluated, or on how many states are drawn after them.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np
import pandas as pd

from rwip.data.trajectories import PARAM_COLUMNS, X0_COLUMNS
from rwip.plant.params import PlantParams

#: Columns that identify a state and its plant in every robustness table.
KEY_COLUMNS: tuple[str, ...] = ("protocol", "group", "state_id")
#: Plant-perturbation columns of every robustness table.
PLANT_COLUMNS: tuple[str, ...] = ("mass_frac", "spring_scale", "friction_scale", "rest_offset", "in_box")

_TOL = 1e-9


def _rng(seed: int, stream: str, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(stream.encode()), int(index)]))


def initial_states(seed: int, stream: str, n: int, sampling: Any) -> np.ndarray:
    """``n`` initial states uniform in the sampling box, one generator per state.

    Parameters
    ----------
    seed : int
        ``robustness.seed``.
    stream : str
        Name of the stream (``"random"``, ``"map"``): independent draws per stream.
    n : int
        Number of states.
    sampling : SamplingSection
        ``theta_max`` (rad), ``thetadot_max`` (rad/s), ``phidot_max`` (rad/s).

    Returns
    -------
    ndarray, (n, 6)
        ``[θ1, θ2, θ̇1, θ̇2, φ̇1, φ̇2]`` per row; row ``i`` is the same for any ``n > i``.
    """
    hi = np.array([sampling.theta_max] * 2 + [sampling.thetadot_max] * 2 + [sampling.phidot_max] * 2)
    return np.stack([_rng(seed, f"{stream}/x0", i).uniform(-hi, hi) for i in range(n)]) if n else np.zeros((0, 6))


def in_training_box(mass_frac: np.ndarray, spring_scale: np.ndarray, friction_scale: np.ndarray,
                    rest_offset: np.ndarray, perturbation: Any) -> np.ndarray:
    """Whether each plant lies inside ``sampling.perturbation`` (edges included), bool (B,)."""
    def inside(v: np.ndarray, rng: list[float]) -> np.ndarray:
        return (np.asarray(v) >= rng[0] - _TOL) & (np.asarray(v) <= rng[1] + _TOL)

    return (inside(mass_frac, perturbation.mass_frac) & inside(spring_scale, perturbation.spring_scale)
            & inside(friction_scale, perturbation.friction_scale) & (np.abs(np.asarray(rest_offset)) <= _TOL))


@dataclass
class StateGroup:
    """The states of one random set or one map cell, on their plants.

    Duck-types :class:`rwip.evaluation.data.TestSet` where a policy factory needs it
    (``name``, ``params``, ``len``, ``head``).

    Attributes
    ----------
    protocol : str
        ``random`` or ``map``.
    name : str
        The set (``nominal``, ``perturbed``) or the cell label (``m0.30_k0.80_b1.00_o0.000``).
    state_id : ndarray of int64, (B,)
        Index of the initial state in its stream (the same id is the same state in
        every cell of the map).
    x0 : ndarray, (B, 6)
        Initial states, rad and rad/s.
    params : ndarray, (B, N_PARAMS)
        Plant parameter vector of each state.
    plant : DataFrame, B rows
        :data:`PLANT_COLUMNS`.
    """

    protocol: str
    name: str
    state_id: np.ndarray
    x0: np.ndarray
    params: np.ndarray
    plant: pd.DataFrame
    cell: dict[str, float] = field(default_factory=dict)
    #: Per-row group names when several groups are batched together (else ``name``).
    row_groups: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.state_id)

    def rows(self, start: int, stop: int) -> "StateGroup":
        """States ``start`` to ``stop - 1``."""
        return StateGroup(self.protocol, self.name, self.state_id[start:stop], self.x0[start:stop],
                          self.params[start:stop], self.plant.iloc[start:stop].reset_index(drop=True),
                          dict(self.cell), None if self.row_groups is None else self.row_groups[start:stop])

    def head(self, n: int) -> "StateGroup":
        """The first ``n`` states."""
        return self.rows(0, n)

    def frame(self) -> pd.DataFrame:
        """One row per state: :data:`KEY_COLUMNS`, ``x0_*``, ``p_*``, :data:`PLANT_COLUMNS`."""
        head = pd.DataFrame({"protocol": self.protocol,
                             "group": self.name if self.row_groups is None else self.row_groups,
                             "state_id": np.asarray(self.state_id, dtype=np.int64)})
        return pd.concat([head, pd.DataFrame(self.x0, columns=list(X0_COLUMNS)),
                          pd.DataFrame(self.params, columns=list(PARAM_COLUMNS)),
                          self.plant.reset_index(drop=True)], axis=1)


def cell_label(mass_frac: float, spring_scale: float, friction_scale: float, rest_offset: float) -> str:
    """Name of a map cell, e.g. ``m0.30_k0.80_b1.00_o0.000``."""
    return f"m{mass_frac:.2f}_k{spring_scale:.2f}_b{friction_scale:.2f}_o{rest_offset:.3f}"


def _offset(params: PlantParams, offset: float) -> PlantParams:
    import dataclasses

    return dataclasses.replace(params, theta1_0=offset, theta2_0=offset) if offset else params


def random_groups(robustness: Any, sampling: Any, nominal: PlantParams, holder_height: float) -> list[StateGroup]:
    """The ``random`` protocol: one :class:`StateGroup` per entry of ``robustness.random.sets``.

    Parameters
    ----------
    robustness : RobustnessSection
    sampling : SamplingSection
        The box of initial states and ``perturbation`` (the training box; the
        changed-parameter ranges unless ``robustness.random.perturbation`` is set).
    nominal : PlantParams
    holder_height : float
        ``plant.mass_holder_height``, m.
    """
    n = robustness.random.n
    x0 = initial_states(robustness.seed, "random", n, sampling)
    # The evaluation's own distribution, or the training box; in_box always marks the latter.
    pert = robustness.random.perturbation or sampling.perturbation
    groups = []
    for set_name in robustness.random.sets:
        if set_name == "nominal":
            mass, spring, friction = np.zeros(n), np.ones(n), np.ones(n)
        else:
            draws = np.array([_rng(robustness.seed, "random/plant", i).uniform(
                [pert.mass_frac[0], pert.spring_scale[0], pert.friction_scale[0]],
                [pert.mass_frac[1], pert.spring_scale[1], pert.friction_scale[1]]) for i in range(n)]).reshape(n, 3)
            mass, spring, friction = draws.T
        params = np.stack([nominal.perturbed(m, k, b, holder_height).to_vector()
                           for m, k, b in zip(mass, spring, friction)]) if n else np.zeros((0, len(PARAM_COLUMNS)))
        offset = np.zeros(n)
        plant = pd.DataFrame({"mass_frac": mass, "spring_scale": spring, "friction_scale": friction,
                              "rest_offset": offset,
                              "in_box": in_training_box(mass, spring, friction, offset, sampling.perturbation)})
        groups.append(StateGroup("random", set_name, np.arange(n, dtype=np.int64), x0.copy(), params, plant))
    return groups


def map_cells(robustness: Any) -> Iterator[tuple[float, float, float, float]]:
    """``(mass_frac, spring_scale, friction_scale, rest_offset)`` of every cell, in grid order."""
    m = robustness.map
    for offset in m.rest_offset:
        for friction in m.friction_scale:
            for spring in m.spring_scale:
                for mass in m.mass_frac:
                    yield float(mass), float(spring), float(friction), float(offset)


def map_groups(robustness: Any, sampling: Any, nominal: PlantParams, holder_height: float) -> list[StateGroup]:
    """The ``map`` protocol: one :class:`StateGroup` per cell, the same states in each."""
    n = robustness.map.n
    x0 = initial_states(robustness.seed, "map", n, sampling)
    groups = []
    for mass, spring, friction, offset in map_cells(robustness):
        plant = _offset(nominal.perturbed(mass, spring, friction, holder_height), offset)
        params = np.broadcast_to(plant.to_vector(), (n, len(PARAM_COLUMNS))).copy()
        box = bool(in_training_box(np.array([mass]), np.array([spring]), np.array([friction]), np.array([offset]),
                                   sampling.perturbation)[0])
        frame = pd.DataFrame({"mass_frac": np.full(n, mass), "spring_scale": np.full(n, spring),
                              "friction_scale": np.full(n, friction), "rest_offset": np.full(n, offset),
                              "in_box": np.full(n, box)})
        cell = {"mass_frac": mass, "spring_scale": spring, "friction_scale": friction, "rest_offset": offset,
                "in_box": box}
        groups.append(StateGroup("map", cell_label(mass, spring, friction, offset), np.arange(n, dtype=np.int64),
                                 x0.copy(), params, frame, cell))
    return groups


def cells_named(groups: list[StateGroup], prefix: str) -> list[StateGroup]:
    """The map cells whose label starts with ``prefix`` (``m0.30_k0.80``).

    Raises
    ------
    ValueError
        No cell does (the message lists the cells).
    """
    found = [g for g in groups if g.protocol == "map" and g.name.startswith(prefix)]
    if not found:
        raise ValueError(f"no map cell starts with {prefix!r} (cells: "
                         f"{', '.join(g.name for g in groups if g.protocol == 'map')})")
    return found


def all_groups(cfg: Any, nominal: PlantParams) -> list[StateGroup]:
    """Every group of both protocols for a validated configuration."""
    rb, sampling, h = cfg.robustness, cfg.sampling, cfg.plant.mass_holder_height
    return random_groups(rb, sampling, nominal, h) + map_groups(rb, sampling, nominal, h)


__all__ = ["StateGroup", "KEY_COLUMNS", "PLANT_COLUMNS", "initial_states", "in_training_box", "random_groups",
           "map_groups", "map_cells", "cell_label", "cells_named", "all_groups"]
