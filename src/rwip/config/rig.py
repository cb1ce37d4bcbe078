"""Schema of the rig's configuration (``conf/rig/``): the twin, the NI DAQ, safety, system
identification and the trials.

``conf/rig/twin.yaml`` is the default (digital twin); ``conf/rig/daq.yaml`` extends it
with the NI-DAQ wiring (``rig=daq``). The whole of ``rig:`` is validated with the rest of
the configuration by :func:`rwip.config.schema.validate`, so a typo under ``rig.*`` stops
every stage before hours of OCP solving, not only the rig stages.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, field_validator, model_validator

from rwip.config.base import Section


class SafetySection(Section):
    angle_limit: float = Field(gt=0, le=math.pi / 2)
    max_late_ticks: int = Field(ge=1)
    i_max: float = Field(gt=0)
    watchdog_periods: int = Field(ge=1, le=100, description="control periods without a write after which the "
                                                            "independent watchdog zeroes the drives")


class SensorsSection(Section):
    """Calibration shared by the twin (to synthesise raw signals) and the DAQ (to decode them).

    Attributes
    ----------
    encoder_ppr : int
        AMT102 pulses per revolution (DIP switch: 48 ... 2048); X4 decoding gives
        ``4 * encoder_ppr`` counts per revolution.
    gyro_v_per_rad_s : float
        Gyro sensitivity, V per rad/s (VEX yaw-rate gyro: 1.1 mV per deg/s = 0.063).
    gyro_zero_v : list of 2 float
        Zero-rate output of the body-x and body-y gyros, V.
    ai_range : float
        Analog-input range ±ai_range V (PCIe-6259: 0.1, 0.2, 0.5, 1, 2, 5, 10).
    ao_v_per_a : float
        Current set-point scaling of the DEC drives, V per A.
    ao_offset_v : float
        Set-point voltage that means zero current, V.
    ao_range : float
        Analog-output range ±ao_range V (PCIe-6259: 5 or 10).
    wheel_speed_tau : float
        Time constant of the first-order low-pass filter on wheel encoder
        differences, s (0: raw differences).
    gyro_zero_samples : int
        Ticks averaged at rest before a session to re-estimate the gyro zero.
    """

    encoder_ppr: int = Field(ge=48, le=2048)
    gyro_v_per_rad_s: float = Field(gt=0)
    gyro_zero_v: list[float] = Field(min_length=2, max_length=2)
    ai_range: Literal[0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0]
    ao_v_per_a: float = Field(gt=0)
    ao_offset_v: float
    ao_range: Literal[5.0, 10.0]
    wheel_speed_tau: float = Field(ge=0, le=1.0)
    gyro_zero_samples: int = Field(ge=0)


class TruthSection(Section):
    """The twin's "true" parameters that differ from the CAD/config plant (hidden from
    identification); a null one is ``plant.params``'s."""

    k1: float | None = Field(gt=0)
    k2: float | None = Field(gt=0)
    b1: float | None = Field(ge=0)
    b2: float | None = Field(ge=0)
    b_w1: float | None = Field(ge=0)
    b_w2: float | None = Field(ge=0)
    theta1_0: float | None = Field(ge=-0.2, le=0.2)
    theta2_0: float | None = Field(ge=-0.2, le=0.2)

    def overrides(self) -> dict[str, float]:
        return {k: v for k, v in self.model_dump().items() if v is not None}


class TwinSection(Section):
    seed: int = Field(ge=0)
    truth: TruthSection
    gyro_noise: float = Field(ge=0, description="rad/s rms")
    gyro_bias: list[float] = Field(min_length=2, max_length=2, description="rad/s, body x and y")
    adc_bits: int = Field(ge=8, le=24)
    delay_steps: int = Field(ge=0, le=10)
    substeps: int = Field(ge=1, le=20)
    weight_mass: float = Field(gt=0, description="kg per weight")
    weight_radius: float = Field(ge=0, description="m")
    weight_thickness: float = Field(ge=0, description="m per weight")


class EncoderChannel(Section):
    counter: str = Field(min_length=1, description="physical counter, e.g. Dev1/ctr0")
    sign: Literal[-1, 1]


class DaqSection(Section):
    """NI-DAQ wiring (two PCIe-6259): every physical channel by name."""

    encoders: dict[Literal["theta1", "theta2", "phi1", "phi2"], EncoderChannel]
    gyros: list[str] = Field(min_length=2, max_length=2, description="AI channels of the body-x, body-y gyros")
    gyro_terminal: Literal["RSE", "NRSE", "DIFF", "DEFAULT"]
    currents: list[str] = Field(min_length=2, max_length=2, description="AO channels of drives 1, 2")
    sample_clock: str = Field(min_length=1, description="terminal the counters and outputs are clocked from")
    timeout: float = Field(gt=0, description="s, longest wait for one sample")
    late_tolerance: float = Field(gt=0, description="fraction of a period a tick may be late in software timing")

    @field_validator("encoders")
    @classmethod
    def _all_encoders(cls, v: dict) -> dict:
        missing = sorted({"theta1", "theta2", "phi1", "phi2"} - set(v))
        if missing:
            raise ValueError(f"missing encoder(s) {', '.join(missing)}")
        return v


class SysidSection(Section):
    displacement: float = Field(gt=0, le=0.5, description="rad")
    duration: float = Field(gt=0, description="s per free response")
    pulse_current: float = Field(gt=0, description="A")
    pulse_time: float = Field(gt=0, description="s")
    spindown_time: float = Field(gt=0, description="s")
    spindown_min_speed: float = Field(ge=0, description="rad/s, samples below are not fitted")


class TrialsSection(Section):
    masses_g: list[int] = Field(min_length=1)
    n_positions: int = Field(ge=1)
    policies: list[str] = Field(min_length=1)
    duration: float = Field(gt=0)
    theta_max: float = Field(gt=0, le=0.5, description="rad, initial positions")
    seed: int = Field(ge=0)


class RigConfig(Section):
    """Everything under ``rig:`` once :mod:`rwip.rig` has validated it."""

    kind: Literal["twin", "daq"]
    period: float = Field(gt=0, description="s, the control period (conf: ${ocp.dt}, the grid the policies "
                                            "were trained on)")
    safety: SafetySection
    sensors: SensorsSection
    twin: TwinSection
    daq: DaqSection | None = Field(description="the NI-DAQ wiring; null for the twin")
    sysid: SysidSection
    trials: TrialsSection
    operator: bool = Field(description="prompt an operator before every record and trial")

    @property
    def rate_hz(self) -> float:
        """Control rate, Hz."""
        return 1.0 / self.period

    def ao_max_current(self) -> float:
        """Largest current magnitude the analog outputs can command, A."""
        s = self.sensors
        return (s.ao_range - abs(s.ao_offset_v)) / s.ao_v_per_a

    @model_validator(mode="after")
    def _consistent(self) -> "RigConfig":
        if self.kind == "daq" and self.daq is None:
            raise ValueError("rig.daq: missing section (rig=daq needs conf/rig/daq.yaml's channel map)")
        if self.sysid.pulse_time >= self.sysid.spindown_time:
            raise ValueError("rig.sysid.pulse_time: must be shorter than rig.sysid.spindown_time")
        weight_g = self.twin.weight_mass * 1000.0
        for m in self.trials.masses_g:
            n = m / weight_g
            if m < 0 or abs(n - round(n)) > 1e-9:
                raise ValueError(f"rig.trials.masses_g: {m} g is not a whole number of {weight_g:g} g weights "
                                 "(rig.twin.weight_mass)")
        if self.sysid.pulse_current > self.safety.i_max:
            raise ValueError(f"rig.sysid.pulse_current: {self.sysid.pulse_current} A exceeds rig.safety.i_max")
        if self.sysid.displacement >= self.safety.angle_limit:
            raise ValueError("rig.sysid.displacement: must be below rig.safety.angle_limit")
        if self.trials.theta_max * math.sqrt(2) >= self.safety.angle_limit:
            raise ValueError("rig.trials.theta_max: initial positions would reach rig.safety.angle_limit")
        if self.ao_max_current() < self.safety.i_max:
            raise ValueError(
                f"rig.sensors.ao_v_per_a: ±{self.safety.i_max} A needs "
                f"{self.safety.i_max * self.sensors.ao_v_per_a + abs(self.sensors.ao_offset_v):.3g} V, more than "
                "rig.sensors.ao_range")
        return self


__all__ = [
    "RigConfig", "SafetySection", "SensorsSection", "TwinSection", "TruthSection", "DaqSection", "EncoderChannel",
    "SysidSection", "TrialsSection",
]
