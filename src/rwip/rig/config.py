"""Typed schema of the rig's own configuration sections (``conf/rig/``).

:class:`rwip.config.schema.RigSection` validates ``kind``, ``rate_hz`` and ``safety``
for every stage and lets the rest through; this module validates the rest, with the
same one-line errors naming the key (``config error: rig.twin.delay_steps: ...``).
``conf/rig/twin.yaml`` is the default (digital twin); ``conf/rig/daq.yaml`` extends it
with the NI-DAQ wiring (``rig=daq``).
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from rwip.config.schema import RwipConfig, SafetySection, location
from rwip.errors import ConfigError


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SensorsSection(_Section):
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
    ao_offset_v: float = 0.0
    ao_range: Literal[5.0, 10.0]
    wheel_speed_tau: float = Field(ge=0, le=1.0)
    gyro_zero_samples: int = Field(ge=0)


class TruthSection(_Section):
    """The twin's "true" parameters that differ from the CAD/config plant (hidden from
    identification); anything not named here is ``plant.params``."""

    k1: float | None = Field(default=None, gt=0)
    k2: float | None = Field(default=None, gt=0)
    b1: float | None = Field(default=None, ge=0)
    b2: float | None = Field(default=None, ge=0)
    b_w1: float | None = Field(default=None, ge=0)
    b_w2: float | None = Field(default=None, ge=0)
    theta1_0: float | None = Field(default=None, ge=-0.2, le=0.2)
    theta2_0: float | None = Field(default=None, ge=-0.2, le=0.2)

    def overrides(self) -> dict[str, float]:
        return {k: v for k, v in self.model_dump().items() if v is not None}


class TwinSection(_Section):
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


class EncoderChannel(_Section):
    counter: str = Field(min_length=1, description="physical counter, e.g. Dev1/ctr0")
    sign: Literal[-1, 1] = 1


class DaqSection(_Section):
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


class SysidSection(_Section):
    displacement: float = Field(gt=0, le=0.5, description="rad")
    duration: float = Field(gt=0, description="s per free response")
    pulse_current: float = Field(gt=0, description="A")
    pulse_time: float = Field(gt=0, description="s")
    spindown_time: float = Field(gt=0, description="s")
    spindown_min_speed: float = Field(ge=0, description="rad/s, samples below are not fitted")


class TrialsSection(_Section):
    masses_g: list[int] = Field(min_length=1)
    n_positions: int = Field(ge=1)
    policies: list[str] = Field(min_length=1)
    duration: float = Field(gt=0)
    theta_max: float = Field(gt=0, le=0.5, description="rad, initial positions")
    seed: int = Field(ge=0)


class RigConfig(_Section):
    """Everything under ``rig:`` once :mod:`rwip.rig` has validated it."""

    kind: Literal["twin", "daq"]
    rate_hz: float = Field(gt=0, le=10000)
    safety: SafetySection
    sensors: SensorsSection
    twin: TwinSection
    daq: DaqSection | None = None
    sysid: SysidSection
    trials: TrialsSection
    operator: bool = Field(default=False, description="prompt an operator before every record and trial")

    @property
    def period(self) -> float:
        """Control period, s."""
        return 1.0 / self.rate_hz

    def ao_max_current(self) -> float:
        """Largest current magnitude the analog outputs can command, A."""
        s = self.sensors
        return (s.ao_range - abs(s.ao_offset_v)) / s.ao_v_per_a

    @model_validator(mode="after")
    def _consistent(self) -> "RigConfig":
        if self.kind == "daq" and self.daq is None:
            raise ValueError("rig.daq: missing section (rig=daq needs conf/rig/daq.yaml's channel map)")
        if self.sysid.pulse_time >= self.sysid.spindown_time:
            raise ValueError("rig.sysid.pulse_time must be shorter than rig.sysid.spindown_time")
        return self


def rig_config(cfg: RwipConfig) -> RigConfig:
    """Validate ``cfg.rig`` (all of it) and check it against the rest of the config.

    Raises
    ------
    ConfigError
        One line naming the key, e.g. ``config error: rig.trials.masses_g: ...``.
    """
    raw: dict[str, Any] = cfg.rig.model_dump()
    try:
        rc = RigConfig.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = "rig." + (location(err["loc"]) or "")
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            msg = "unknown key (check the spelling against conf/rig/)"
        elif err["type"] == "missing":
            msg = "missing key"
        if msg.startswith("rig."):
            key, msg = msg.split(" ", 1)
            key = key.rstrip(":")
        given = err.get("input")
        shown = "" if err["type"] == "missing" or isinstance(given, dict) else f" (got {given!r})"
        raise ConfigError(key.rstrip('.'), f"{msg}{shown}") from None
    weight_g = rc.twin.weight_mass * 1000.0
    for m in rc.trials.masses_g:
        n = m / weight_g
        if m < 0 or abs(n - round(n)) > 1e-9:
            raise ConfigError(
                "rig.trials.masses_g", f"{m} g is not a whole number of "
                f"{weight_g:g} g weights (rig.twin.weight_mass)")
    if abs(rc.rate_hz * cfg.ocp.dt - 1.0) > 1e-9:
        raise ConfigError(
            "rig.rate_hz", f"{rc.rate_hz} Hz must equal 1/ocp.dt = {1 / cfg.ocp.dt:g} Hz "
            "(policies are trained, and costs computed, on the OCP grid)")
    if rc.safety.i_max > cfg.plant.i_max + 1e-12:
        raise ConfigError(
            "rig.safety.i_max", f"{rc.safety.i_max} A exceeds the drives' plant.i_max = {cfg.plant.i_max} A")
    if rc.sysid.pulse_current > rc.safety.i_max:
        raise ConfigError("rig.sysid.pulse_current", f"{rc.sysid.pulse_current} A exceeds rig.safety.i_max")
    if rc.sysid.displacement >= rc.safety.angle_limit:
        raise ConfigError("rig.sysid.displacement", "must be below rig.safety.angle_limit")
    if rc.trials.theta_max * math.sqrt(2) >= rc.safety.angle_limit:
        raise ConfigError("rig.trials.theta_max", "initial positions would reach rig.safety.angle_limit")
    if rc.ao_max_current() < rc.safety.i_max:
        raise ConfigError(
            "rig.sensors.ao_v_per_a", f"±{rc.safety.i_max} A needs "
            f"{rc.safety.i_max * rc.sensors.ao_v_per_a + abs(rc.sensors.ao_offset_v):.3g} V, more than rig.sensors.ao_range")
    return rc


__all__ = [
    "RigConfig", "SensorsSection", "TwinSection", "TruthSection", "DaqSection", "EncoderChannel",
    "SysidSection", "TrialsSection", "rig_config",
]
