"""NI-DAQ adapter (``rig=daq``): the only module that imports :mod:`nidaqmx`.

The thesis's setup (§2.3): two PCIe-6259 cards; four AMT102 encoders on counter
inputs (link angles θ1, θ2; wheel angles φ1, φ2); two gyros (link body rates about x
and y) on analog inputs; two analog outputs to the DEC drives in current mode. All
channel names are in ``conf/rig/daq.yaml`` (``rig.daq``), scales in ``rig.sensors``.

Timing: hardware-timed single point (``AcquisitionType.HW_TIMED_SINGLE_POINT``) at
1/``rig.period``. The analog-input task owns the sample clock; every counter task and
the output task are clocked from ``rig.daq.sample_clock`` (``/Dev1/ai/SampleClock``;
the second card sees it over the RTSI cable). A read blocks until the next clock, so
the loop runs at the hardware rate; an output written in tick k is generated at
clock k + 1 (the one-sample delay the twin models).

Late ticks: a read that finds the clock already past reports a missed sample clock —
warning/error 209802 (one missed) or 209803 / -201027 (three or more) — and the
adapter also checks the host time between reads (more than ``1 + late_tolerance``
periods is late). Either way :attr:`Measurement.late` counts it and the safety
watchdog decides.

Stopping: zero volts is written, one more clock lets it out, the tasks are stopped
and closed, and a last on-demand (software-timed) write puts zero on both outputs,
so the drives see 0 A even if the hardware-timed write never reached the DAC.

The adapter takes the :mod:`nidaqmx` module as an argument (``nidaqmx_module``), so
tests can hand it a double of the task layer; by default it is imported lazily on
first use, and the package works without the NI driver.
"""

from __future__ import annotations

import logging
import threading
import time
import warnings
from types import ModuleType
from typing import Callable

import numpy as np

from rwip.rig.base import ENCODER_NAMES, Measurement
from rwip.config.rig import DaqSection, RigConfig, SensorsSection

log = logging.getLogger(__name__)

#: DAQmx codes meaning "the sample clock had already passed" (warnings positive).
MISSED_ONE = (209802, -209802)
MISSED_MANY = (209803, -209803, -201027)


class DaqUnavailable(RuntimeError):
    """The nidaqmx package or the NI-DAQmx driver is missing; the message says which."""


def import_nidaqmx() -> ModuleType:
    """Import :mod:`nidaqmx` (and its submodules the adapter uses) on demand."""
    try:
        import nidaqmx
        import nidaqmx.constants  # noqa: F401 - submodules used through the package
        import nidaqmx.errors  # noqa: F401
        import nidaqmx.system  # noqa: F401
    except ImportError as exc:
        raise DaqUnavailable(f"the nidaqmx Python package is not installed ({exc}); pip install nidaqmx") from None
    return nidaqmx


def driver_status(nidaqmx_module: ModuleType | None = None) -> tuple[bool, str]:
    """Whether the NI-DAQmx driver is installed: ``(found, description)``.

    Returns ``(False, "NI-DAQmx driver not found: ...")`` when it is not, so tests and
    the stage can skip or fail with that message.
    """
    try:
        nx = nidaqmx_module or import_nidaqmx()
    except DaqUnavailable as exc:
        return False, str(exc)
    try:
        v = nx.system.System.local().driver_version
        return True, f"NI-DAQmx {v.major_version}.{v.minor_version}.{v.update_version}"
    except nx.errors.DaqNotFoundError as exc:
        return False, f"NI-DAQmx driver not found: {exc}"
    except (nx.errors.Error, OSError) as exc:
        return False, f"NI-DAQmx driver unusable: {exc}"


class DaqRig:
    """The real rig behind the :class:`~rwip.rig.base.Rig` protocol.

    Parameters
    ----------
    daq : DaqSection
        Channel map, sample-clock terminal, timeouts.
    sensors : SensorsSection
        Encoder PPR, AI/AO ranges, AO scaling (V per A, offset).
    rate_hz : float
        Sample-clock rate, Hz.
    nidaqmx_module : module, optional
        :mod:`nidaqmx` or a test double of it (imported lazily if omitted).
    ask : callable, optional
        ``ask(message)`` blocks until the operator confirms (default: ``input``).
    clock : callable, optional
        Host clock in s (default :func:`time.perf_counter`), for the late check.
    """

    def __init__(
        self,
        daq: DaqSection,
        sensors: SensorsSection,
        rate_hz: float,
        nidaqmx_module: ModuleType | None = None,
        ask: Callable[[str], object] | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.daq = daq
        self.sensors = sensors
        self.rate_hz = rate_hz
        self.period = 1.0 / rate_hz
        self._nx = nidaqmx_module
        self.ask = ask or (lambda msg: input(msg + " "))
        self.clock = clock
        self.ai = None
        self.ci: list = []
        self.ao = None
        self.tick = -1
        self._last_time: float | None = None
        self.opened = False

    @classmethod
    def from_config(cls, rc: RigConfig, **kwargs) -> "DaqRig":
        """The adapter for a validated rig config (``rig=daq``)."""
        if rc.daq is None:
            raise DaqUnavailable("no rig.daq section (use rig=daq)")
        return cls(rc.daq, rc.sensors, rc.rate_hz, **kwargs)

    @property
    def nx(self) -> ModuleType:
        if self._nx is None:
            self._nx = import_nidaqmx()
        return self._nx

    # ------------------------------------------------------------------ set-up
    def open(self, zero_prompt: str | None = None) -> None:
        """Create, configure and start the tasks.

        The link encoders count from zero at start: with ``zero_prompt`` the operator
        is asked to hold the pendulum upright (levelling jig) before the tasks start.
        """
        nx = self.nx
        c = nx.constants
        found, what = driver_status(nx)
        if not found:
            raise DaqUnavailable(what)
        if zero_prompt:
            self.ask(zero_prompt)
        hwtsp = c.AcquisitionType.HW_TIMED_SINGLE_POINT
        try:
            self.ai = nx.Task("rwip_gyros")
            for ch in self.daq.gyros:
                self.ai.ai_channels.add_ai_voltage_chan(
                    ch, terminal_config=getattr(c.TerminalConfiguration, self.daq.gyro_terminal),
                    min_val=-self.sensors.ai_range, max_val=self.sensors.ai_range, units=c.VoltageUnits.VOLTS,
                )
            # The AI task's own clock is the master sample clock of the rig.
            self.ai.timing.cfg_samp_clk_timing(self.rate_hz, sample_mode=hwtsp)
            self.ci = []
            for name in ENCODER_NAMES:
                enc = self.daq.encoders[name]
                # One task per counter: M-series counters cannot share a hardware-timed task.
                t = nx.Task(f"rwip_enc_{name}")
                t.ci_channels.add_ci_ang_encoder_chan(
                    enc.counter, decoding_type=c.EncoderType.X_4, zidx_enable=False,
                    units=c.AngleUnits.RADIANS, pulses_per_rev=self.sensors.encoder_ppr, initial_angle=0.0,
                )
                t.timing.cfg_samp_clk_timing(self.rate_hz, source=self.daq.sample_clock, sample_mode=hwtsp)
                self.ci.append(t)
            self.ao = nx.Task("rwip_drives")
            for ch in self.daq.currents:
                self.ao.ao_channels.add_ao_voltage_chan(
                    ch, min_val=-self.sensors.ao_range, max_val=self.sensors.ao_range, units=c.VoltageUnits.VOLTS,
                )
            self.ao.timing.cfg_samp_clk_timing(self.rate_hz, source=self.daq.sample_clock, sample_mode=hwtsp)
            # A hardware-timed single-point output needs its first sample before start.
            self.ao.write(self._volts(np.zeros(2)), auto_start=False, timeout=self.daq.timeout)
            # Followers first, the clock master last, so all see the first clock edge.
            for t in (*self.ci, self.ao):
                t.start()
            self.ai.start()
        except Exception:
            self._close_tasks()
            raise
        self.opened = True
        self.tick = -1
        self._last_time = None

    # ------------------------------------------------------------ Rig protocol
    def _volts(self, currents: np.ndarray) -> list[float]:
        v = self.sensors.ao_offset_v + self.sensors.ao_v_per_a * np.asarray(currents, float)
        return np.clip(v, -self.sensors.ao_range, self.sensors.ao_range).tolist()

    def _read_once(self) -> tuple[list[float], list[float], int]:
        missed = 0
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", self.nx.errors.DaqWarning)
            gyro = self.ai.read(timeout=self.daq.timeout)
            enc = [t.read(timeout=self.daq.timeout) for t in self.ci]
        for w in caught:
            code = getattr(w.message, "error_code", None)
            if code in MISSED_ONE:
                missed = max(missed, 1)
            elif code in MISSED_MANY:
                missed = max(missed, 3)
            else:
                log.warning("DAQmx warning: %s", w.message)
        return list(np.atleast_1d(gyro)), [float(np.atleast_1d(e)[0]) for e in enc], missed

    def read(self) -> Measurement:
        """Wait for the next sample clock; encoders (rad, signed) and gyro volts."""
        if not self.opened:
            raise RuntimeError("DaqRig.read before open()")
        try:
            gyro, enc, missed = self._read_once()
        except self.nx.errors.DaqError as exc:
            if exc.error_code not in MISSED_ONE + MISSED_MANY:
                raise
            # Missed clocks reported as an error: the next read returns the newest sample.
            gyro, enc, more = self._read_once()
            missed = max(3 if exc.error_code in MISSED_MANY else 1, more)
        now = self.clock()
        if self._last_time is not None:
            gap = (now - self._last_time) / self.period
            if gap > 1.0 + self.daq.late_tolerance:
                missed = max(missed, int(round(gap)) - 1, 1)
        self._last_time = now
        self.tick += 1 + missed
        signs = np.array([self.daq.encoders[n].sign for n in ENCODER_NAMES], float)
        return Measurement(
            tick=self.tick, t=self.tick * self.period, encoders=signs * np.asarray(enc, float),
            gyro_v=np.asarray(gyro, float), late=missed,
        )

    def write(self, currents: np.ndarray) -> None:
        """Drive currents (2,) A as set-point volts, generated at the next clock."""
        if not self.opened:
            raise RuntimeError("DaqRig.write before open()")
        self.ao.write(self._volts(currents), timeout=self.daq.timeout)

    def place(self, theta: np.ndarray | None, added_mass_g: int, message: str = "") -> None:
        """Zero current and wait for the operator (the ticks keep running, so the encoder
        counts and the clock stay valid); the tick count restarts."""
        if not self.opened:
            self.open()
        self.write(np.zeros(2))
        if message:
            done = threading.Event()
            box: list[BaseException] = []

            def _wait() -> None:
                try:
                    self.ask(message)
                except BaseException as exc:  # EOF on stdin and the like end the wait too
                    box.append(exc)
                finally:
                    done.set()

            threading.Thread(target=_wait, daemon=True).start()
            while not done.is_set():
                self.read()
                self.write(np.zeros(2))
            if box:
                raise RuntimeError(f"operator prompt failed: {box[0]}")
        self.tick = -1
        self._last_time = None

    def stop(self) -> None:
        """Zero both outputs (hardware-timed, then on demand) and close every task."""
        if self.opened:
            try:
                self.ao.write(self._volts(np.zeros(2)), timeout=self.daq.timeout)
                self._read_once()  # one clock edge: the zero leaves the DAC
            except Exception:
                log.exception("hardware-timed zero write failed; falling back to on-demand zero")
        self._close_tasks()
        if self.opened:
            try:
                nx = self.nx
                z = nx.Task("rwip_zero")
                try:
                    for ch in self.daq.currents:
                        z.ao_channels.add_ao_voltage_chan(
                            ch, min_val=-self.sensors.ao_range, max_val=self.sensors.ao_range,
                            units=nx.constants.VoltageUnits.VOLTS,
                        )
                    z.write(self._volts(np.zeros(2)), auto_start=True, timeout=self.daq.timeout)
                finally:
                    z.close()
            except Exception:
                log.exception("on-demand zero write failed: CHECK THE DRIVES ARE DISABLED")
        self.opened = False

    def _close_tasks(self) -> None:
        for t in (self.ai, *self.ci, self.ao):
            if t is None:
                continue
            try:
                t.stop()
            except Exception:  # stopping a task that never started raises; close anyway
                pass
            try:
                t.close()
            except Exception:
                log.exception("closing a DAQmx task failed")
        self.ai, self.ci, self.ao = None, [], None


__all__ = ["DaqRig", "DaqUnavailable", "import_nidaqmx", "driver_status", "MISSED_ONE", "MISSED_MANY"]
