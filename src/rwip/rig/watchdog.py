"""A deadline watchdog that zeroes the drives when the control loop stops writing.

The late-tick count of :class:`rwip.rig.safety.SafeRig` is checked *by* the control
loop, so a loop blocked inside ``policy.act`` (a slow network, a stuck library call, a
debugger) would leave the last current on the drives until the call returns. This
watchdog is independent of the loop: every write *kicks* it, and once more than
``deadline`` seconds pass without a kick it writes zero current itself and marks the
run tripped; the loop's next read or write then stops with reason ``watchdog``.

Two clocks, one rule:

* **Real time** (the NI DAQ): a daemon thread polls :meth:`DeadlineWatchdog.check`
  every ``poll`` seconds (a quarter of the deadline), so the drives get zero at most
  ``deadline + poll`` (plus one sample clock for the DAC) after the last write,
  whatever the control thread is doing.
* **Simulated time** (the digital twin): no thread; the twin calls
  :meth:`DeadlineWatchdog.check` with its own clock while a slow controller's time
  passes (:meth:`rwip.rig.twin.DigitalTwin.elapse`), so the same rule is exercised
  deterministically in simulation.

Why software: the thesis's PCIe-6259 (M Series) cards have no DAQmx hardware
watchdog; NI's watchdog timer (``nidaqmx.system.WatchdogTask``, "expiration states")
is an X Series / C Series feature, and on X Series it covers the digital and PFI lines
only, not the analog outputs that command the drives (NI X Series User Manual,
"Watchdog Timer"). A card that has it should still get this watchdog: it also covers
a hung Python process whose DAQmx session stays alive.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable

log = logging.getLogger(__name__)


class DeadlineWatchdog:
    """Zero the outputs once no write has come for ``deadline`` seconds.

    Parameters
    ----------
    zero : callable
        Writes zero current to the drives (called from the watchdog's thread, or from
        the twin's clock); must be safe to call while the control thread is blocked.
    deadline : float
        s between writes before the watchdog trips (``rig.safety.watchdog_periods`` ×
        the control period).
    clock : callable, optional
        Monotonic time in s (default :func:`time.monotonic`); the twin passes its own.
    threaded : bool
        Run the polling thread (real hardware); False: only explicit :meth:`check`.
    poll : float, optional
        s between checks of the thread (default ``deadline / 4``).

    Attributes
    ----------
    tripped_at : float or None
        Clock time at which it zeroed the outputs (None: not tripped).
    late_by : float
        How far past its deadline the loop was when it tripped, s.
    """

    def __init__(self, zero: Callable[[], None], deadline: float, clock: Callable[[], float] | None = None,
                 threaded: bool = True, poll: float | None = None) -> None:
        if deadline <= 0:
            raise ValueError(f"watchdog deadline must be > 0 s, got {deadline}")
        self.zero = zero
        self.deadline = float(deadline)
        self.clock = clock or time.monotonic
        self.poll = float(poll) if poll else self.deadline / 4
        self.tripped_at: float | None = None
        self.late_by = 0.0
        self._last: float | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threaded = threaded
        self._thread: threading.Thread | None = None

    @property
    def tripped(self) -> bool:
        return self.tripped_at is not None

    def arm(self) -> None:
        """Start timing from now (a new run); clears a previous trip. The polling thread
        starts with the first run (and again after :meth:`close`)."""
        with self._lock:
            self._last = self.clock()
            self.tripped_at = None
            self.late_by = 0.0
        if self._threaded and (self._thread is None or not self._thread.is_alive()):
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="rwip-watchdog", daemon=True)
            self._thread.start()

    def disarm(self) -> None:
        """Stop timing (between runs: the operator places the pendulum, nothing is written)."""
        with self._lock:
            self._last = None

    def kick(self) -> None:
        """The loop is alive: it just wrote."""
        with self._lock:
            if self._last is not None:
                self._last = self.clock()

    def check(self, now: float | None = None) -> bool:
        """Trip if the deadline has passed; returns whether it is tripped."""
        with self._lock:
            if self.tripped_at is not None or self._last is None:
                return self.tripped_at is not None
            now = self.clock() if now is None else now
            # 1 ns of slack: clocks made of whole periods (the twin's) land on the
            # deadline exactly, and that is still on time.
            if now - self._last <= self.deadline + 1e-9:
                return False
            self.tripped_at = now
            self.late_by = now - self._last - self.deadline
        try:
            self.zero()
        except Exception:  # the rig may be broken; the trip still stands and is reported
            log.exception("watchdog: writing zero current failed")
        log.warning("watchdog: no write for %.3f s (deadline %.3f s): outputs zeroed", self.deadline + self.late_by,
                    self.deadline)
        return True

    def close(self) -> None:
        """Stop timing and the thread (the rig is released)."""
        self.disarm()
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        self._thread = None

    def _run(self) -> None:
        while not self._stop.wait(self.poll):
            self.check()


__all__ = ["DeadlineWatchdog"]
