"""The NI-DAQ adapter on the real rig (``pytest -m hardware tests/hardware``).

Skipped, with the reason, when the NI-DAQmx driver or the devices of
``conf/rig/daq.yaml`` are missing. Safe to run with the pendulum resting on its
springs: currents stay at zero except a 0.3 A, 0.2 s pulse on each wheel.
"""

from __future__ import annotations

import numpy as np
import pytest

from rwip.config import compose
from rwip.rig.base import StateEstimator
from rwip.rig.safety import SafeRig, guarded

pytestmark = pytest.mark.hardware


@pytest.fixture(scope="module")
def rc():
    return compose(["plant.source=config", "rig=daq"]).rig


@pytest.fixture()
def daq_rig(rc):
    from rwip.rig.daq import DaqRig, driver_status, import_nidaqmx

    found, msg = driver_status()
    if not found:
        pytest.skip(f"{msg} — install the NI-DAQmx driver (ni.com/downloads) to run the hardware tests")
    nx = import_nidaqmx()
    names = {d.name for d in nx.system.System.local().devices}
    wanted = {ch.split("/")[0].lstrip("/") for ch in
              [*rc.daq.gyros, *rc.daq.currents, *(e.counter for e in rc.daq.encoders.values())]}
    if not wanted <= names:
        pytest.skip(f"NI-DAQmx {msg}: devices {sorted(wanted - names)} of conf/rig/daq.yaml not found (have {sorted(names)})")
    rig = DaqRig.from_config(rc, ask=lambda m: None)
    rig.open()
    yield rig
    rig.stop()


def test_reads_at_the_hardware_rate_without_late_ticks(rc, daq_rig):
    import time

    safe = SafeRig(daq_rig, rc.safety)
    est = StateEstimator(rc.sensors, rc.period)
    with guarded(safe):
        t0 = time.perf_counter()
        ms = []
        for _ in range(200):
            ms.append(safe.read())
            safe.zero()
        elapsed = time.perf_counter() - t0
    assert all(m.finite() for m in ms)
    assert sum(m.late for m in ms) == 0
    assert elapsed == pytest.approx(200 * rc.period, rel=0.05)
    gyro = np.array([m.gyro_v for m in ms])
    assert np.all(np.abs(gyro) < rc.sensors.ai_range)
    est.calibrate_gyro_zero(gyro)
    # At rest on the springs the rates read near zero after the zero calibration.
    rates = np.array([est.gyro_rates(g) for g in gyro])
    assert np.abs(rates.mean(axis=0)).max() < 0.01


def test_wheel_pulse_turns_the_encoder_and_stop_zeroes(rc, daq_rig):
    safe = SafeRig(daq_rig, rc.safety)
    est = StateEstimator(rc.sensors, rc.period)
    n = int(0.2 / rc.period)
    with guarded(safe):
        for wheel in (0, 1):
            start = safe.read().encoders[2 + wheel]
            u = np.zeros(2)
            u[wheel] = 0.3
            for _ in range(n):
                est.update(safe.read())
                safe.write(u)
            for _ in range(n):
                safe.read()
                safe.zero()
            moved = safe.read().encoders[2 + wheel] - start
            # 0.3 A * K / I_n for 0.2 s, then coasting: well over a radian either way.
            assert abs(moved) > 0.5, f"wheel {wheel + 1} encoder did not move (check rig.daq.encoders.phi{wheel + 1})"
    assert not daq_rig.opened
