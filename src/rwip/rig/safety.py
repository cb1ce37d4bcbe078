"""Safety that wraps every rig, the twin included (so that it is tested).

* Currents are clamped to ±``safety.i_max`` at the output; a non-finite command is a
  fault, never an output.
* A link angle beyond ``safety.angle_limit``, or a non-finite sensor value, writes
  zero current at once (the same tick, so the drives get zero at the next sample
  clock) and raises :class:`SafetyStop`.
* A watchdog counts late ticks (missed sample clocks reported by the rig) and stops
  the run after ``safety.max_late_ticks`` of them.
* An independent deadline watchdog (:mod:`rwip.rig.watchdog`) zeroes the drives itself
  when no write has come for ``safety.watchdog_periods`` control periods — while the
  control loop is still blocked, e.g. inside ``policy.act`` — and the loop then stops
  with reason ``watchdog``. On hardware it is a thread on the host clock; on a rig
  with simulated time (the twin) it runs on the rig's own clock.
* :meth:`SafeRig.stop` writes zero and releases the rig; :func:`guarded` makes sure
  it runs on every exit path — normal end, exception, Ctrl-C and SIGTERM (what DVC
  and schedulers send to a stage they kill).
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from typing import Iterator

import numpy as np

from rwip.config.rig import SafetySection
from rwip.rig.base import Measurement, Rig
from rwip.rig.watchdog import DeadlineWatchdog

log = logging.getLogger(__name__)


class SafetyStop(RuntimeError):
    """A run stopped by the safety layer.

    Attributes
    ----------
    reason : str
        ``angle_limit``, ``nan_sensor``, ``nan_command``, ``late_ticks`` or ``watchdog``.
    tick : int
        Tick at which it tripped.
    """

    def __init__(self, reason: str, tick: int, detail: str = "") -> None:
        super().__init__(f"safety stop at tick {tick}: {reason}" + (f" ({detail})" if detail else ""))
        self.reason = reason
        self.tick = tick
        self.detail = detail


class Terminated(KeyboardInterrupt):
    """SIGTERM received; handled like Ctrl-C so the same clean-up runs."""


class SafeRig:
    """A :class:`~rwip.rig.base.Rig` with the safety checks of the module docstring.

    Parameters
    ----------
    rig : Rig
        The rig to protect.
    limits : SafetySection
        ``angle_limit`` (rad), ``max_late_ticks``, ``i_max`` (A).
    """

    def __init__(self, rig: Rig, limits: SafetySection) -> None:
        self.rig = rig
        self.limits = limits
        self.period = rig.period
        self.late_ticks = 0
        self.tick = -1
        self.tripped: SafetyStop | None = None
        self.last_output = np.zeros(2)
        self.last_measurement: Measurement | None = None
        # One lock for every write to the drives: the watchdog's zero and the loop's
        # command never interleave, and a command that comes after the trip is refused.
        self._write_lock = threading.Lock()
        simulated = callable(getattr(rig, "now", None)) and callable(getattr(rig, "attach_watchdog", None))
        self.watchdog = DeadlineWatchdog(self._watchdog_zero, limits.watchdog_periods * rig.period,
                                         clock=rig.now if simulated else None, threaded=not simulated)
        if simulated:
            rig.attach_watchdog(self.watchdog)

    def _watchdog_zero(self) -> None:
        with self._write_lock:
            self.last_output = np.zeros(2)
            self.rig.write(self.last_output)

    def place(self, theta: np.ndarray | None, added_mass_g: int, message: str = "") -> None:
        """Zero current, then :meth:`Rig.place`; re-arms both watchdogs for a new run."""
        self.watchdog.disarm()  # the operator takes as long as needed; nothing is commanded
        self.zero()
        self.rig.place(theta, added_mass_g, message)
        self.late_ticks = 0
        self.tripped = None
        self.watchdog.arm()

    def zero(self) -> None:
        """Write zero current now."""
        with self._write_lock:
            self.last_output = np.zeros(2)
            self.rig.write(self.last_output)

    def _trip(self, reason: str, detail: str = "") -> None:
        # Zero first: whatever happens next, the drives get no current at the next clock.
        self.zero()
        self.tripped = SafetyStop(reason, self.tick, detail)
        log.warning("%s", self.tripped)
        raise self.tripped

    def read(self) -> Measurement:
        """Read one tick and check it; trips on a bad reading."""
        m = self.rig.read()
        self.tick = m.tick
        self.last_measurement = m
        if self.watchdog.tripped:
            self._trip("watchdog", self._watchdog_detail())
        if not m.finite():
            self._trip("nan_sensor", f"encoders={m.encoders.tolist()}, gyro_v={m.gyro_v.tolist()}")
        if np.max(np.abs(m.encoders[:2])) > self.limits.angle_limit:
            self._trip("angle_limit", f"theta={m.encoders[:2].tolist()} rad, limit {self.limits.angle_limit}")
        if m.late:
            self.late_ticks += int(m.late)
            if self.late_ticks >= self.limits.max_late_ticks:
                self._trip("late_ticks", f"{self.late_ticks} late ticks, limit {self.limits.max_late_ticks}")
        return m

    def write(self, currents: np.ndarray) -> np.ndarray:
        """Clamp to ±i_max and write; returns what was written ``(2,)`` A."""
        u = np.asarray(currents, float).reshape(-1)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            self._trip("nan_command", f"policy output {u.tolist()}")
        with self._write_lock:
            tripped = self.watchdog.tripped
            if not tripped:
                self.last_output = np.clip(u, -self.limits.i_max, self.limits.i_max)
                self.rig.write(self.last_output)
                self.watchdog.kick()
        if tripped:  # the command came too late: the drives stay at zero
            self._trip("watchdog", self._watchdog_detail())
        return self.last_output

    def _watchdog_detail(self) -> str:
        w = self.watchdog
        return (f"no write for {w.deadline + w.late_by:.3f} s, deadline {w.deadline:.3f} s "
                f"({self.limits.watchdog_periods} periods); the drives were zeroed then")

    def stop(self) -> None:
        """Zero current and release the rig; never raises past logging."""
        self.watchdog.disarm()
        try:
            self.zero()
        except Exception:  # the rig may already be broken; stop() still has to run
            log.exception("writing zero current failed")
        self.watchdog.close()
        self.rig.stop()


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into :class:`Terminated` (a KeyboardInterrupt) inside the block.

    Only in the main thread (signal handlers cannot be set elsewhere); restores the
    previous handler on exit.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _handler(signum, frame):  # noqa: ARG001 - signal handler signature
        raise Terminated("SIGTERM")

    previous = signal.signal(signal.SIGTERM, _handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def guarded(rig: SafeRig) -> Iterator[SafeRig]:
    """``with guarded(safe_rig):`` — the rig is stopped (zero current) however the block ends."""
    with sigterm_as_interrupt():
        try:
            yield rig
        finally:
            rig.stop()


__all__ = ["SafeRig", "SafetyStop", "Terminated", "guarded", "sigterm_as_interrupt"]
