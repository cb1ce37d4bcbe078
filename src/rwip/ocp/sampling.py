"""Initial states and plants of the OCP data sets (thesis §4.2.1), seeded per trajectory.

Every trajectory draws from its own generator, seeded by
``SeedSequence([sampling.seed, crc32(set name), traj_id])``: trajectory 1234 of the
``perturbed`` set is the same whichever worker solves it, in whatever order, and
whether the run was interrupted or not.

* initial state uniform: θ1, θ2 ∈ [−theta_max, theta_max] rad, θ̇1, θ̇2 ∈
  [−thetadot_max, thetadot_max] rad/s, φ̇1, φ̇2 ∈ [−phidot_max, phidot_max] rad/s;
* perturbed sets also draw ``mass_frac``, ``spring_scale`` and ``friction_scale``
  uniformly in their ranges and use
  ``PlantParams.perturbed(mass_frac, spring_scale, friction_scale, holder_height)``:
  the added mass sits at the mass holder, so m_p, l_p and I_p move together
  (docs/errata.md E5; the thesis's "mass attached at the centre of mass").
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from rwip.errors import ConfigError
from rwip.plant import PlantParams


@dataclass(frozen=True)
class Sample:
    """One trajectory's inputs.

    Attributes
    ----------
    traj_id : int
    x0 : ndarray, (6,)
        Initial state, rad and rad/s.
    params : ndarray, (N_PARAMS,)
        Plant parameter vector.
    mass_frac, spring_scale, friction_scale : float
        The perturbation drawn (0, 1, 1 for a nominal set).
    """

    traj_id: int
    x0: np.ndarray
    params: np.ndarray
    mass_frac: float
    spring_scale: float
    friction_scale: float


def set_seed(seed: int, set_name: str, traj_id: int) -> np.random.SeedSequence:
    """The seed of one trajectory (independent of workers and order)."""
    return np.random.SeedSequence([int(seed), zlib.crc32(set_name.encode()), int(traj_id)])


def sample_trajectory(sampling: Any, set_name: str, traj_id: int, nominal: PlantParams,
                      holder_height: float) -> Sample:
    """Draw trajectory ``traj_id`` of set ``set_name``.

    Parameters
    ----------
    sampling : SamplingSection
        ``cfg.sampling`` (ranges, seed, ``sets``).
    set_name : str
        Key of ``sampling.sets``.
    traj_id : int
        0-based trajectory index within the set.
    nominal : PlantParams
        The nominal plant (``load_plant_params``).
    holder_height : float
        ``plant.mass_holder_height``, m.
    """
    if set_name not in sampling.sets:
        raise ConfigError(
            "key", f"unknown set {set_name!r} (sampling.sets has {', '.join(sorted(sampling.sets))})"
        )
    spec = sampling.sets[set_name]
    rng = np.random.default_rng(set_seed(sampling.seed, set_name, traj_id))
    hi = np.array([sampling.theta_max] * 2 + [sampling.thetadot_max] * 2 + [sampling.phidot_max] * 2)
    x0 = rng.uniform(-hi, hi)
    if spec.perturbed:
        pert = sampling.perturbation
        mass_frac = float(rng.uniform(*pert.mass_frac))
        spring = float(rng.uniform(*pert.spring_scale))
        friction = float(rng.uniform(*pert.friction_scale))
        plant = nominal.perturbed(mass_frac, spring, friction, holder_height=holder_height)
    else:
        mass_frac, spring, friction = 0.0, 1.0, 1.0
        plant = nominal
    return Sample(traj_id=int(traj_id), x0=x0, params=plant.to_vector(), mass_frac=mass_frac,
                  spring_scale=spring, friction_scale=friction)


def sample_set(sampling: Any, set_name: str, traj_ids: Sequence[int], nominal: PlantParams,
               holder_height: float) -> list[Sample]:
    """:func:`sample_trajectory` for each id."""
    return [sample_trajectory(sampling, set_name, i, nominal, holder_height) for i in traj_ids]
