"""Typed, immutable plant parameters and their physically consistent perturbations.

The nominal values are Table 4.1 of the thesis with the errata decided in
docs/errata.md (E1, E4, E5):

* wheel spin inertia 7.53e-4 kg m² (Table 4.1's 0.753e-4 is a factor-10 typo) and
  transverse inertia 3.95e-4 kg m²; the motor rotor (181 g cm², §2.3) spins with the
  wheel and is added to the spin inertia;
* k1, b1 act on θ1 and k2, b2 on θ2 (Table 4.1's axis labels disagree with §3.1);
* added mass sits at the mass holder and moves m_p, l_p and I_p together.

The numbers themselves live in ``conf/plant/``; this module only gives them a type.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

#: Order of the flat parameter vector used by every CasADi function and batch.
#: ``I_p`` is stored as its six independent entries (xx, yy, zz, xy, xz, yz).
PARAM_NAMES: tuple[str, ...] = (
    "m_p", "l_p",
    "I_xx", "I_yy", "I_zz", "I_xy", "I_xz", "I_yz",
    "k1", "k2", "theta1_0", "theta2_0",
    "b1", "b2", "b_w1", "b_w2",
    "K", "I_w", "I_wt", "I_rotor", "alpha", "g",
)
N_PARAMS = len(PARAM_NAMES)


def _as_inertia(value: Any) -> np.ndarray:
    """Return a symmetric 3x3 inertia from 3 principal values or a 3x3 nested list."""
    arr = np.asarray(value, dtype=float)
    if arr.shape == (3,):
        arr = np.diag(arr)
    if arr.shape != (3, 3):
        raise ValueError(f"I_p must be 3 principal values or a 3x3 matrix, got shape {arr.shape}")
    if not np.allclose(arr, arr.T, atol=1e-12):
        raise ValueError("I_p must be symmetric")
    return arr


@dataclass(frozen=True)
class PlantParams:
    """Physical parameters of the pendulum with two reaction wheels (SI units).

    Attributes
    ----------
    m_p : float
        Mass of the whole pendulum including wheels and motors, kg.
    l_p : float
        Height of the centre of mass above the pivot (universal joint) in the body
        frame, m.
    I_p : tuple of tuple of float
        3x3 inertia of the pendulum about the pivot in the body frame, kg m². It
        includes the wheels' mass (parallel-axis term) but not the wheels' own
        central inertia, which ``I_w``/``I_wt`` give.
    k1, k2 : float
        Rotational spring stiffness on θ1 and θ2, N m/rad.
    theta1_0, theta2_0 : float
        Spring rest angles (θ₀ of eq 3.5), rad. Zero on the ideal rig.
    b1, b2 : float
        Viscous joint friction on θ1 and θ2, N m s/rad.
    b_w1, b_w2 : float
        Viscous friction between wheel n and the pendulum, N m s/rad.
    K : float
        Motor torque constant, N m/A.
    I_w : float
        Spin inertia of one wheel about its axis, kg m².
    I_wt : float
        Transverse inertia of one wheel about a diameter through its centre, kg m².
    I_rotor : float
        Spin inertia of the motor rotor, which turns with the wheel, kg m².
    alpha : float
        Angle between the two wheel axes about the body z axis, rad.
    g : float
        Gravitational acceleration (magnitude, acting along −z), m/s².
    """

    m_p: float = 1.49
    l_p: float = 0.31
    I_p: tuple[tuple[float, float, float], ...] = ((0.19, 0.0, 0.0), (0.0, 0.19, 0.0), (0.0, 0.0, 0.01))
    k1: float = 12.5
    k2: float = 6.9
    theta1_0: float = 0.0
    theta2_0: float = 0.0
    b1: float = 0.09
    b2: float = 0.12
    b_w1: float = 1.11e-4
    b_w2: float = 0.94e-4
    K: float = 0.130
    I_w: float = 7.53e-4
    I_wt: float = 3.95e-4
    I_rotor: float = 1.81e-5
    alpha: float = math.pi / 2
    g: float = 9.81

    def __post_init__(self) -> None:
        inertia = _as_inertia(self.I_p)
        object.__setattr__(self, "I_p", tuple(tuple(float(v) for v in row) for row in inertia))
        for name in ("m_p", "l_p", "I_w", "I_wt", "K", "g"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"plant.{name} must be > 0, got {getattr(self, name)}")
        for name in ("k1", "k2", "b1", "b2", "b_w1", "b_w2", "I_rotor"):
            if float(getattr(self, name)) < 0:
                raise ValueError(f"plant.{name} must be >= 0, got {getattr(self, name)}")
        if np.linalg.eigvalsh(inertia).min() <= 0:
            raise ValueError("plant.I_p must be positive definite")
        if not 0 < self.alpha < math.pi:
            raise ValueError(f"plant.alpha must lie in (0, pi) rad, got {self.alpha}")

    # ------------------------------------------------------------------ conversion
    @property
    def inertia(self) -> np.ndarray:
        """I_p as a (3, 3) array, kg m²."""
        return np.array(self.I_p, dtype=float)

    def to_vector(self) -> np.ndarray:
        """Flat parameter vector, shape ``(N_PARAMS,)``, in :data:`PARAM_NAMES` order."""
        inertia = self.inertia
        values = {
            "I_xx": inertia[0, 0], "I_yy": inertia[1, 1], "I_zz": inertia[2, 2],
            "I_xy": inertia[0, 1], "I_xz": inertia[0, 2], "I_yz": inertia[1, 2],
        }
        return np.array([values[n] if n in values else getattr(self, n) for n in PARAM_NAMES], dtype=float)

    @classmethod
    def from_vector(cls, vec: np.ndarray) -> "PlantParams":
        """Inverse of :meth:`to_vector`; ``vec`` has shape ``(N_PARAMS,)``."""
        v = dict(zip(PARAM_NAMES, np.asarray(vec, dtype=float).tolist()))
        inertia = (
            (v.pop("I_xx"), v["I_xy"], v["I_xz"]),
            (v.pop("I_xy"), v.pop("I_yy"), v["I_yz"]),
            (v.pop("I_xz"), v.pop("I_yz"), v.pop("I_zz")),
        )
        return cls(I_p=inertia, **v)

    def to_dict(self) -> dict[str, Any]:
        """Plain mapping (I_p as nested lists), as written to YAML."""
        d = dataclasses.asdict(self)
        d["I_p"] = [list(row) for row in self.I_p]
        return d

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> "PlantParams":
        """Build from a mapping such as ``cfg.plant``; unknown keys are an error."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown plant parameter(s): {', '.join(unknown)}")
        kwargs = {k: (v if k == "I_p" else float(v)) for k, v in data.items()}
        return cls(**kwargs)

    # ------------------------------------------------------------- perturbations
    def with_added_mass(
        self, mass: float, height: float, radius: float = 0.0, thickness: float = 0.0
    ) -> "PlantParams":
        """Attach a mass on the body z axis and move m_p, l_p and I_p together.

        Parameters
        ----------
        mass : float
            Added mass, kg (>= 0).
        height : float
            Height of its centre above the pivot, m (the mass holder sits near the
            centre of mass, ``conf/plant`` ``mass_holder_height``).
        radius, thickness : float
            Dimensions of the added solid cylinder (axis along body z), m; zero for a
            point mass. The thesis's weights are 50 g, r = 15 mm, 9 mm thick.

        Returns
        -------
        PlantParams
            The rigid body with the mass attached: ``m' = m + Δm``,
            ``l' = (m l + Δm h) / m'``, ``I' = I + Δm h² diag(1, 1, 0) + I_cyl``.
        """
        if mass < 0:
            raise ValueError(f"added mass must be >= 0 kg, got {mass}")
        if mass == 0:
            return self
        m_new = self.m_p + mass
        l_new = (self.m_p * self.l_p + mass * height) / m_new
        i_trans = mass * (3 * radius**2 + thickness**2) / 12.0
        i_axial = mass * radius**2 / 2.0
        added = np.diag([i_trans + mass * height**2, i_trans + mass * height**2, i_axial])
        return dataclasses.replace(self, m_p=m_new, l_p=l_new, I_p=tuple(map(tuple, self.inertia + added)))

    def with_spring_scale(self, scale: float) -> "PlantParams":
        """Scale both spring constants k1, k2 by ``scale`` (e.g. 0.8 for −20 %)."""
        if scale < 0:
            raise ValueError(f"spring scale must be >= 0, got {scale}")
        return dataclasses.replace(self, k1=self.k1 * scale, k2=self.k2 * scale)

    def with_friction_scale(self, scale: float) -> "PlantParams":
        """Scale both joint friction coefficients b1, b2 by ``scale``."""
        if scale < 0:
            raise ValueError(f"friction scale must be >= 0, got {scale}")
        return dataclasses.replace(self, b1=self.b1 * scale, b2=self.b2 * scale)

    def perturbed(
        self, mass_frac: float, spring_scale: float, friction_scale: float, holder_height: float
    ) -> "PlantParams":
        """The thesis's changed-parameter plant: ``mass_frac · m_p`` added at the holder."""
        return (
            self.with_added_mass(mass_frac * self.m_p, holder_height)
            .with_spring_scale(spring_scale)
            .with_friction_scale(friction_scale)
        )

    def gravity_stiffness(self) -> float:
        """m_p g l_p, N m/rad: the destabilising stiffness the springs must beat."""
        return self.m_p * self.g * self.l_p


def stack_params(params: "PlantParams | list[PlantParams] | np.ndarray", batch: int) -> np.ndarray:
    """Parameter matrix ``(batch, N_PARAMS)`` from one set, a list, or an array.

    A single :class:`PlantParams` (or a ``(N_PARAMS,)`` vector) is broadcast to every
    row; a list or ``(batch, N_PARAMS)`` array gives each row its own plant.
    """
    if isinstance(params, PlantParams):
        return np.broadcast_to(params.to_vector(), (batch, N_PARAMS))
    if isinstance(params, (list, tuple)):
        arr = np.stack([p.to_vector() if isinstance(p, PlantParams) else np.asarray(p, float) for p in params])
    else:
        arr = np.asarray(params, dtype=float)
    if arr.ndim == 1:
        arr = np.broadcast_to(arr, (batch, N_PARAMS))
    if arr.shape != (batch, N_PARAMS):
        raise ValueError(f"parameters must have shape ({batch}, {N_PARAMS}), got {arr.shape}")
    return arr


__all__ = ["PlantParams", "PARAM_NAMES", "N_PARAMS", "stack_params"]
