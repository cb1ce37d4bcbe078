"""Digital twin: the plant plus what a real rig adds (``rig=twin``, the default).

The dynamics are :meth:`rwip.plant.Plant.step` (the one derivation) with the twin's
"true" parameters — ``plant.params`` (CAD) overridden by ``rig.twin.truth``, hidden
from identification — and, on top:

* spring rest offsets θ1₀, θ2₀ (``truth.theta*_0``);
* added masses: ``n`` weights of ``twin.weight_mass`` at ``plant.mass_holder_height``
  (a stacked cylinder, :meth:`PlantParams.with_added_mass`);
* one-sample actuation delay (``twin.delay_steps``): a current written at tick k
  acts on [t_{k+d}, t_{k+d+1}) — computation plus the DAQ's update at the next clock;
* current saturation and the wheel-speed limit of the drives
  (:func:`rwip.plant.simulate.limit_currents`, evaluated at every substep);
* encoder quantisation (X4, ``sensors.encoder_ppr``), gyro noise and bias, 16-bit
  ADC quantisation of the gyro voltages over ±``sensors.ai_range``.

Time is simulated: :meth:`DigitalTwin.read` advances one period. Faults for tests are
injected with :class:`Faults`.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.optimize

from rwip.config.schema import RwipConfig
from rwip.plant.params import PlantParams
from rwip.plant.plant import Plant
from rwip.plant.simulate import limit_currents
from rwip.policies.base import Policy
from rwip.rig.base import Measurement, body_rates, encoder_resolution
from rwip.config.rig import RigConfig, SensorsSection, TwinSection


@dataclass
class Faults:
    """Faults to inject into the twin's signals (fault-injection tests).

    Attributes
    ----------
    nan_gyro_tick : int, optional
        From this tick on the gyro voltages read NaN (a broken wire / failed read).
    late_ticks : set of int
        Ticks reported late (one missed sample clock each).
    encoder_jump : tuple (tick, rad), optional
        From ``tick`` on the θ1 encoder reads ``rad`` more (a slipped coupling).
    """

    nan_gyro_tick: int | None = None
    late_ticks: set[int] = field(default_factory=set)
    encoder_jump: tuple[int, float] | None = None


def equilibrium(params: PlantParams, guess: np.ndarray | None = None) -> np.ndarray:
    """Upright rest angles (2,) rad where springs balance gravity (G(q) = 0).

    Solved on the derivation's generalized forces (:meth:`Plant.terms`), so it holds
    for any rest offsets and added mass.
    """
    plant = Plant(params)

    def g(th: np.ndarray) -> np.ndarray:
        return plant.terms(np.array([th[0], th[1], 0, 0, 0, 0]))["G"][:2]

    sol = scipy.optimize.fsolve(g, np.zeros(2) if guess is None else guess, full_output=True, xtol=1e-12)
    if sol[2] != 1:
        raise RuntimeError(f"no upright equilibrium found for the twin's parameters: {sol[3]}")
    return sol[0]


class DigitalTwin:
    """A simulated rig implementing :class:`rwip.rig.base.Rig`.

    Parameters
    ----------
    truth : PlantParams
        The twin's true plant without added mass.
    sensors : SensorsSection
        Calibration used to synthesise raw signals.
    twin : TwinSection
        Noise, delay, weights, seed.
    period : float
        Control period, s.
    i_max, wheel_speed_max : float
        Drive current limit (A) and wheel speed limit (rad/s).
    holder_height : float
        Height of the mass holder above the pivot, m.
    faults : Faults, optional
        Injected faults.
    """

    def __init__(
        self,
        truth: PlantParams,
        sensors: SensorsSection,
        twin: TwinSection,
        period: float,
        i_max: float,
        wheel_speed_max: float,
        holder_height: float,
        faults: Faults | None = None,
    ) -> None:
        self.truth = truth
        self.sensors = sensors
        self.cfg = twin
        self.period = period
        self.i_max = i_max
        self.wheel_speed_max = wheel_speed_max
        self.holder_height = holder_height
        self.faults = faults or Faults()
        self.plant = Plant(truth)
        self.res = encoder_resolution(sensors.encoder_ppr)
        self.lsb = 2 * sensors.ai_range / 2 ** twin.adc_bits
        self.applied: list[np.ndarray] = []
        self.stopped = False
        self._watchdogs: list[Any] = []
        self._missed = 0
        self.added_mass_g = 0
        self.params = truth
        self._x = np.zeros(6)
        self._phi = np.zeros(2)
        self._seed_run(0, np.zeros(2))
        self._reset_run(np.concatenate([equilibrium(truth), np.zeros(4)]))

    # ----------------------------------------------------------- configuration
    @classmethod
    def from_config(cls, cfg: RwipConfig, rc: RigConfig, faults: Faults | None = None) -> "DigitalTwin":
        """The twin of ``cfg``: CAD plant with ``rig.twin.truth`` overrides."""
        truth = dataclasses.replace(cfg.plant.params.to_params(), **rc.twin.truth.overrides())
        return cls(
            truth, rc.sensors, rc.twin, rc.period, cfg.plant.i_max, cfg.plant.wheel_speed_max,
            cfg.plant.mass_holder_height, faults,
        )

    def params_with_mass(self, added_mass_g: int) -> PlantParams:
        """True parameters with ``added_mass_g`` grams of weights on the holder."""
        n = added_mass_g / (self.cfg.weight_mass * 1000.0)
        if added_mass_g < 0 or abs(n - round(n)) > 1e-9:
            raise ValueError(f"added mass {added_mass_g} g is not a whole number of {self.cfg.weight_mass * 1000:g} g weights")
        n = int(round(n))
        return self.truth.with_added_mass(
            n * self.cfg.weight_mass, self.holder_height, self.cfg.weight_radius, n * self.cfg.weight_thickness
        )

    # -------------------------------------------------------------- Rig protocol
    def place(self, theta: np.ndarray | None, added_mass_g: int, message: str = "") -> None:
        """Put the pendulum at rest at ``theta`` (2,) rad (None: its equilibrium) with
        ``added_mass_g`` on the holder; wheels at rest; the tick count restarts."""
        self.added_mass_g = added_mass_g
        self.params = self.params_with_mass(added_mass_g)
        self.plant = Plant(self.params)
        th = equilibrium(self.params) if theta is None else np.asarray(theta, float).reshape(2)
        self._seed_run(added_mass_g, th)
        self._reset_run(np.concatenate([th, np.zeros(4)]))

    def read(self) -> Measurement:
        """Advance one period (except right after placement) and return the signals;
        ``late`` counts the sample clocks a slow controller let pass (:meth:`elapse`)."""
        if self._fresh:
            self._fresh = False
        else:
            self._advance()
        return self._measure()

    # ------------------------------------------------------- simulated time
    def now(self) -> float:
        """Simulated time of the run, s (the clock of the rig's watchdog)."""
        return self._tick * self.period

    def attach_watchdog(self, watchdog: Any) -> None:
        """Check ``watchdog`` (``check(now)``) at every sample clock that passes while a
        controller computes (:meth:`elapse`): the twin's stand-in for the watchdog
        thread of real hardware."""
        self._watchdogs.append(watchdog)

    def elapse(self, seconds: float) -> int:
        """A controller computes for ``seconds`` of simulated time before its next write.

        The plant keeps moving under the last current written (a DAC holds its value),
        one whole period per passed sample clock, and every attached watchdog is checked
        at each; a zero it writes reaches the plant through the same actuation delay as
        any write. The clocks passed are reported as ``late`` by the next :meth:`read`.

        Returns
        -------
        int
            Sample clocks passed.
        """
        n = int(np.floor(seconds / self.period + 1e-9))
        for _ in range(n):
            self._advance()
            self._missed += 1
            for w in self._watchdogs:
                w.check(self.now())
        return n

    def write(self, currents: np.ndarray) -> None:
        """Currents (2,) A, applied after ``delay_steps`` ticks."""
        self._written = np.asarray(currents, float).reshape(2).copy()

    def stop(self) -> None:
        """Zero current at once (drives disabled), the delay line flushed."""
        self._written = np.zeros(2)
        self._queue = deque(np.zeros(2) for _ in range(self.cfg.delay_steps))
        self.stopped = True

    # -------------------------------------------------------------- internals
    @property
    def state(self) -> np.ndarray:
        """True state (6,)."""
        return self._x.copy()

    def _seed_run(self, mass: int, theta: np.ndarray) -> None:
        # Noise depends on the run (mass, placement), not on how many runs came before,
        # so a resumed session reproduces the same trial.
        key = [int(mass)] + [int(round(float(v) * 1e9)) % 2**32 for v in theta]
        self._rng = np.random.default_rng(np.random.SeedSequence(self.cfg.seed, spawn_key=key))

    def _reset_run(self, x0: np.ndarray) -> None:
        self._x = np.asarray(x0, float).copy()
        self._phi = np.zeros(2)
        self._tick = 0
        self._fresh = True
        self._written = np.zeros(2)
        self._queue: deque[np.ndarray] = deque(np.zeros(2) for _ in range(self.cfg.delay_steps))
        self.applied = []
        self.stopped = False
        self._missed = 0

    def _advance(self) -> None:
        self._queue.append(self._written.copy())
        u_cmd = self._queue.popleft()
        h = self.period / self.cfg.substeps
        x = self._x[None]
        for s in range(self.cfg.substeps):
            u, _ = limit_currents(u_cmd[None], x, self.i_max, self.wheel_speed_max)
            if s == 0:
                self.applied.append(u[0].copy())
            x_new = self.plant.step(x, u, h)
            # Wheel angles for the encoders: trapezoidal integral of the wheel speeds.
            self._phi = self._phi + 0.5 * h * (x[0, 4:6] + x_new[0, 4:6])
            x = x_new
        self._x = x[0]
        self._tick += 1

    def _measure(self) -> Measurement:
        k = self._tick
        angles = np.concatenate([self._x[:2], self._phi])
        enc = np.round(angles / self.res) * self.res
        if self.faults.encoder_jump is not None and k >= self.faults.encoder_jump[0]:
            enc[0] += self.faults.encoder_jump[1]
        w = body_rates(self._x) + np.asarray(self.cfg.gyro_bias) + self.cfg.gyro_noise * self._rng.standard_normal(2)
        volts = np.asarray(self.sensors.gyro_zero_v) + self.sensors.gyro_v_per_rad_s * w
        volts = np.clip(np.round(volts / self.lsb) * self.lsb, -self.sensors.ai_range, self.sensors.ai_range)
        if self.faults.nan_gyro_tick is not None and k >= self.faults.nan_gyro_tick:
            volts = np.full(2, np.nan)
        late = (1 if k in self.faults.late_ticks else 0) + self._missed
        self._missed = 0
        return Measurement(tick=k, t=k * self.period, encoders=enc, gyro_v=volts, late=late, true_state=self._x.copy())


class SlowController(Policy):
    """A policy that computes for ``latency`` s of the twin's simulated time per call
    (from call ``from_tick`` on): a slow or blocked controller, deterministic and
    without real sleeping, for the watchdog's tests and for latency studies.

    Parameters
    ----------
    inner : Policy
        What it eventually answers.
    twin : DigitalTwin
        Whose clock the computation takes (:meth:`DigitalTwin.elapse`).
    latency : float
        s per call.
    from_tick : int
        Calls before this one are instantaneous.
    """

    def __init__(self, inner: Policy, twin: "DigitalTwin", latency: float, from_tick: int = 0) -> None:
        self.inner, self.twin, self.latency, self.from_tick = inner, twin, float(latency), int(from_tick)
        self.name = inner.name
        self.calls = 0

    def reset(self, batch: int) -> None:
        super().reset(batch)
        self.inner.reset(batch)
        self.calls = 0

    def act(self, x: np.ndarray) -> np.ndarray:
        if self.calls >= self.from_tick:
            self.twin.elapse(self.latency)
        self.calls += 1
        return self.inner.act(x)


def gravity_margin(params: PlantParams) -> tuple[float, float]:
    """Net upright stiffness ``k_n − m g l`` on θ1 and θ2, N m/rad (> 0: open-loop stable)."""
    mgl = params.gravity_stiffness()
    return params.k1 - mgl, params.k2 - mgl


__all__ = ["DigitalTwin", "Faults", "SlowController", "equilibrium", "gravity_margin"]
