"""The Rig interface and the state estimator every rig shares.

A rig is anything with a fixed control period that can be read and written::

    m = rig.read()      # blocks until the next tick; raw sensor values (Measurement)
    rig.write(u)        # currents (2,) A, output at the next sample clock
    rig.stop()          # zero current, release the hardware

The NI-DAQ adapter (:mod:`rwip.rig.daq`) and the digital twin (:mod:`rwip.rig.twin`)
implement it; trial and identification code see only this interface (through
:class:`rwip.rig.safety.SafeRig`). Both deliver *raw* signals — encoder angles and
gyro voltages — and the same :class:`StateEstimator` turns them into the state
``x = [θ1, θ2, θ̇1, θ̇2, φ̇1, φ̇2]``, so the twin exercises the real decoding path.

Gyro kinematics: the gyros sit on the link and measure its body-frame angular
velocity. With ``R = Ry(θ1) Rx(θ2)`` the body rate is
``ω_b = [θ̇2, θ̇1 cos θ2, −θ̇1 sin θ2]``, so the body-x gyro gives θ̇2 and the body-y
gyro gives ``θ̇1 = ω_y / cos θ2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from rwip.config.rig import SensorsSection
# Encoder order in :attr:`Measurement.encoders`: the episode log's (its ``enc_*`` columns).
from rwip.data.episodes import ENCODER_NAMES


@dataclass(frozen=True)
class Measurement:
    """Raw sensor values of one tick.

    Attributes
    ----------
    tick : int
        Sample-clock index since the rig started (or since the last placement).
    t : float
        Time of the sample, s (``tick * period``).
    encoders : ndarray, (4,)
        Encoder angles θ1, θ2, φ1, φ2, rad (quantised to ``2π / (4 ppr)``).
    gyro_v : ndarray, (2,)
        Voltages of the body-x and body-y gyros, V.
    late : int
        Sample clocks missed before this one (0: on time).
    true_state : ndarray, (6,), optional
        The twin's true state at the sample (None on real hardware).
    """

    tick: int
    t: float
    encoders: np.ndarray
    gyro_v: np.ndarray
    late: int = 0
    true_state: np.ndarray | None = None

    def finite(self) -> bool:
        """True when every sensor value is a finite number."""
        return bool(np.all(np.isfinite(self.encoders)) and np.all(np.isfinite(self.gyro_v)))


@runtime_checkable
class Rig(Protocol):
    """What trials and identification need of a rig.

    Attributes
    ----------
    period : float
        Fixed control period, s.
    """

    period: float

    def read(self) -> Measurement:
        """Wait for the next sample clock and return its raw sensor values."""

    def write(self, currents: np.ndarray) -> None:
        """Set the drive currents ``(2,)`` A, output at the next sample clock."""

    def stop(self) -> None:
        """Zero current on both drives and release the hardware (idempotent)."""

    def place(self, theta: np.ndarray | None, added_mass_g: int, message: str = "") -> None:
        """Prepare a run: the pendulum at rest at ``theta`` (2,) rad (None: wherever
        its springs hold it) with ``added_mass_g`` grams on the mass holder (the twin
        sets it; on the real rig the operator does, prompted with ``message``)."""


def encoder_resolution(ppr: int) -> float:
    """Angle of one X4 count, rad: ``2π / (4 ppr)``."""
    return 2.0 * math.pi / (4 * ppr)


def body_rates(x: np.ndarray) -> np.ndarray:
    """Body-x and body-y angular velocity of the link, rad/s, ``(..., 6) -> (..., 2)``."""
    x = np.asarray(x, float)
    return np.stack([x[..., 3], x[..., 2] * np.cos(x[..., 1])], axis=-1)


@dataclass
class StateEstimator:
    """Raw measurements -> state, identical on the twin and on the DAQ.

    * θ1, θ2: link encoders (sign and zero in the adapter).
    * θ̇1, θ̇2: gyros, ``ω = (V − V0) / s`` with the calibrated zero ``V0``, then the
      body-to-joint conversion of the module docstring.
    * φ̇1, φ̇2: wheel-encoder differences ``Δφ / T`` through a first-order low-pass,
      ``ŵ_k = ŵ_{k−1} + a (Δφ_k / T − ŵ_{k−1})`` with ``a = T / (τ + T)``
      (``sensors.wheel_speed_tau``). One count per tick is 0.077 rad/s at 2048 PPR
      and 100 Hz; τ = 20 ms averages that to about 0.03 rad/s at a lag of 2 ticks.

    Parameters
    ----------
    sensors : SensorsSection
        Calibration.
    period : float
        Control period, s.
    """

    sensors: SensorsSection
    period: float
    gyro_zero: np.ndarray = field(init=False)
    _prev_phi: np.ndarray | None = field(init=False, default=None)
    _w: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.gyro_zero = np.asarray(self.sensors.gyro_zero_v, float).copy()
        self.reset()

    def reset(self) -> None:
        """Forget the wheel-speed history (call at the start of every run)."""
        self._prev_phi = None
        self._w = np.zeros(2)

    def calibrate_gyro_zero(self, samples: np.ndarray) -> np.ndarray:
        """Set the gyro zero to the mean of ``samples`` (N, 2) V taken at rest; returns it."""
        samples = np.asarray(samples, float)
        if samples.ndim != 2 or samples.shape[1] != 2 or len(samples) == 0 or not np.all(np.isfinite(samples)):
            raise ValueError(f"gyro zero calibration needs finite (N, 2) samples, got shape {samples.shape}")
        self.gyro_zero = samples.mean(axis=0)
        return self.gyro_zero

    def gyro_rates(self, gyro_v: np.ndarray) -> np.ndarray:
        """Body rates (2,) rad/s from gyro voltages (2,) V."""
        return (np.asarray(gyro_v, float) - self.gyro_zero) / self.sensors.gyro_v_per_rad_s

    def update(self, m: Measurement) -> np.ndarray:
        """State estimate ``(6,)`` from one measurement (advances the wheel filter)."""
        th = m.encoders[:2]
        w_body = self.gyro_rates(m.gyro_v)
        c2 = math.cos(float(th[1]))
        thdot = np.array([w_body[1] / c2 if abs(c2) > 1e-6 else np.nan, w_body[0]])
        phi = m.encoders[2:]
        if self._prev_phi is None:
            raw = np.zeros(2)
        else:
            raw = (phi - self._prev_phi) / (self.period * (1 + m.late))
        tau = self.sensors.wheel_speed_tau
        a = 1.0 if tau == 0 or self._prev_phi is None else self.period / (tau + self.period)
        self._w = self._w + a * (raw - self._w)
        self._prev_phi = np.array(phi, float)
        return np.concatenate([th, thdot, self._w])


__all__ = ["Measurement", "Rig", "StateEstimator", "ENCODER_NAMES", "encoder_resolution", "body_rates"]
