"""The independent deadline watchdog: a blocked control loop gets its drives zeroed
within the configured deadline, on the twin (simulated time) and on the NI adapter
(the test double of the task layer, real time, a policy that really blocks)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from rwip.config import compose
from rwip.policies import Policy
from rwip.rig.base import StateEstimator
from rwip.rig.episode import run_episode
from rwip.rig.safety import SafeRig, guarded
from rwip.rig.twin import DigitalTwin, SlowController
from rwip.rig.watchdog import DeadlineWatchdog

from .test_rig_daq import open_rig


class Constant(Policy):
    """0.4 A on both drives: small enough to stay inside the angle limit for a second."""

    def act(self, x):
        return np.full((1, 2), 0.4)


class Blocking(Constant):
    """Blocks ``seconds`` of real time in its call at tick ``at`` (a hung network, a stuck
    library); records when the call returned."""

    def __init__(self, at: int, seconds: float) -> None:
        self.at, self.seconds = at, seconds
        self.returned_at: float | None = None

    def reset(self, batch: int) -> None:
        super().reset(batch)
        self.k = 0

    def act(self, x):
        self.k += 1
        if self.k == self.at + 1:
            time.sleep(self.seconds)
            self.returned_at = time.monotonic()
        return super().act(x)


# ------------------------------------------------------------------ the rule
def test_trips_only_after_the_deadline_only_when_armed_and_zeroes_once():
    now = [0.0]
    zeros = []
    w = DeadlineWatchdog(lambda: zeros.append(now[0]), 0.03, clock=lambda: now[0], threaded=False)
    now[0] = 1.0
    assert not w.check()  # disarmed (between runs) never trips
    w.arm()
    now[0] = 1.03
    assert not w.check()  # exactly at the deadline: still on time
    w.kick()
    now[0] = 1.059
    assert not w.check()  # the kick restarted the deadline
    now[0] = 1.061
    assert w.check() and zeros == [1.061] and w.late_by == pytest.approx(0.001)
    now[0] = 2.0
    assert w.check() and zeros == [1.061]  # tripped once, zeroed once
    w.arm()
    assert not w.tripped  # a new run starts clean


# ------------------------------------------------------------------ on the twin
@pytest.fixture(scope="module")
def twin_setup():
    cfg = compose(["plant.source=config"])
    return cfg, cfg.rig


@pytest.mark.parametrize("periods", [3, 100])
def test_a_slow_controller_on_the_twin_gets_zero_current_within_the_deadline(twin_setup, periods):
    cfg, rc = twin_setup
    rc = rc.model_copy(update={"safety": rc.safety.model_copy(update={"watchdog_periods": periods})})
    twin = DigitalTwin.from_config(cfg, rc)
    safe = SafeRig(twin, rc.safety)
    with guarded(safe):
        safe.place(np.zeros(2), 0)
        # Ticks 0-19 on time; the call at tick 20 computes for 0.2 s (20 periods).
        ep = run_episode(safe, StateEstimator(rc.sensors, rc.period), SlowController(Constant(), twin, 0.2, 20), 60)
    applied = np.array(twin.applied)
    last = 19  # the last command written on time (tick 19)
    d = rc.twin.delay_steps
    held = applied[last + d: last + d + 20]
    if periods == 3:
        assert ep.reason == "watchdog"
        # Zero from at most watchdog_periods + 1 sample clocks after the last write (the
        # check runs once per clock), plus the actuation delay: while still computing.
        zero_from = last + d + periods + 1
        assert np.all(applied[last + d: zero_from] == 0.4)
        assert np.all(applied[zero_from:] == 0.0) and len(applied) > zero_from + 10
        assert "deadline 0.030 s" in ep.meta["detail"]
        assert safe.watchdog.late_by <= rc.period + 1e-12
    else:
        # The loop-side check alone (what there was before the watchdog) holds the
        # current for the whole computation and stops only once the call returns.
        assert ep.reason == "late_ticks"
        assert np.all(held == 0.4)


# ------------------------------------------------------------------ on the NI adapter
def test_a_blocked_policy_on_the_daq_gets_zero_volts_from_the_watchdog_thread():
    rc = compose(["plant.source=config", "rig=daq"]).rig
    rig, log = open_rig(rc)
    writes: list[tuple[float, list[float]]] = []
    ao_write = rig.ao.write

    def stamped(data, **kw):
        writes.append((time.monotonic(), list(data)))
        return ao_write(data, **kw)

    rig.ao.write = stamped
    safe = SafeRig(rig, rc.safety)
    policy = Blocking(at=5, seconds=0.4)
    with guarded(safe):
        safe.place(np.zeros(2), 0)
        ep = run_episode(safe, StateEstimator(rc.sensors, rc.period), policy, 50)
    assert ep.reason == "watchdog" and ep.meta["stop_tick"] is not None
    volts = [v for _, v in writes]
    on = [i for i, v in enumerate(volts) if v != [0.0, 0.0]]
    assert len(on) == 5  # ticks 0-4 were commanded; the late command of tick 5 never was
    t_last, t_zero = writes[on[-1]][0], writes[on[-1] + 1][0]
    assert volts[on[-1] + 1] == [0.0, 0.0]
    deadline = rc.safety.watchdog_periods * rc.period
    # The zero came from the watchdog while the policy was still blocked, within the
    # deadline plus the thread's poll (a quarter deadline) and scheduling slack.
    assert t_zero < policy.returned_at
    assert deadline < t_zero - t_last < deadline + 0.1
    assert not rig.opened
