"""Digital twin and state estimator: known answers from the derivation and the sensor models."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rwip.config import compose
from rwip.errors import ConfigError
from rwip.plant import Plant
from rwip.rig.base import StateEstimator, body_rates, encoder_resolution
from rwip.rig.twin import DigitalTwin, equilibrium


@pytest.fixture(scope="module")
def setup():
    cfg = compose(["plant.source=config"])
    return cfg, cfg.rig


def quiet(rc, **twin):
    """The rig config with a noiseless twin (and any other twin fields replaced)."""
    t = rc.twin.model_copy(update={"gyro_noise": 0.0, "gyro_bias": [0.0, 0.0], **twin})
    return rc.model_copy(update={"twin": t})


def test_both_rig_configs_validate_and_daq_inherits_twin(setup):
    cfg, rc = setup
    daq = compose(["plant.source=config", "rig=daq"]).rig
    assert daq.kind == "daq" and rc.kind == "twin"
    assert daq.sensors == rc.sensors and daq.sysid == rc.sysid and daq.operator and not rc.operator
    assert set(daq.daq.encoders) == {"theta1", "theta2", "phi1", "phi2"}


@pytest.mark.parametrize("override, key", [
    ("rig.trials.masses_g=[0,75]", "rig.trials.masses_g"),
    ("rig.sensors.encoder_ppr=10", "rig.sensors.encoder_ppr"),
    ("rig.period=0.02", "rig.period"),
    ("rig.safety.i_max=3.5", "rig.safety.i_max"),
    ("rig.sysid.pulse_current=5", "rig.sysid.pulse_current"),
    ("+rig.twin.gyro_nosie=0.1", "rig.twin.gyro_nosie"),
])
def test_bad_rig_config_names_the_key(override, key):
    with pytest.raises(ConfigError, match=f"^config error: {key}:"):
        compose(["plant.source=config", override])


def test_truth_is_cad_with_overrides(setup):
    cfg, rc = setup
    twin = DigitalTwin.from_config(cfg, rc)
    cad = cfg.plant.params.to_params()
    assert twin.truth.k1 == rc.twin.truth.k1 != cad.k1
    assert twin.truth.m_p == cad.m_p and twin.truth.I_p == cad.I_p


def test_equilibrium_balances_springs_and_gravity(setup):
    cfg, rc = setup
    twin = DigitalTwin.from_config(cfg, rc)
    p = twin.params_with_mass(300)
    th = equilibrium(p)
    # Small-angle answer: k (θ − θ0) = m g l θ  ->  θ = k θ0 / (k − m g l).
    mgl = p.gravity_stiffness()
    approx = np.array([p.k1 * p.theta1_0 / (p.k1 - mgl), p.k2 * p.theta2_0 / (p.k2 - mgl)])
    np.testing.assert_allclose(th, approx, rtol=0.02)
    # And it is at rest: the derivation's accelerations vanish there.
    np.testing.assert_allclose(Plant(p).xdot(np.r_[th, 0, 0, 0, 0], np.zeros(2)), 0, atol=1e-9)


def test_added_mass_moves_mass_com_and_inertia_together(setup):
    cfg, rc = setup
    twin = DigitalTwin.from_config(cfg, rc)
    p0, p3 = twin.truth, twin.params_with_mass(300)
    h = cfg.plant.mass_holder_height
    assert p3.m_p == pytest.approx(p0.m_p + 0.3)
    assert p3.l_p == pytest.approx((p0.m_p * p0.l_p + 0.3 * h) / (p0.m_p + 0.3))
    r, th = rc.twin.weight_radius, 6 * rc.twin.weight_thickness
    assert p3.inertia[0, 0] - p0.inertia[0, 0] == pytest.approx(0.3 * h**2 + 0.3 * (3 * r**2 + th**2) / 12)
    with pytest.raises(ValueError, match="whole number of 50 g weights"):
        twin.params_with_mass(120)


def test_free_response_is_plant_step_and_encoders_quantise(setup):
    cfg, rc = setup
    rq = quiet(rc)
    twin = DigitalTwin.from_config(cfg, rq)
    twin.place(np.array([0.1, -0.05]), 0)
    x = np.array([0.1, -0.05, 0, 0, 0, 0])
    res = encoder_resolution(rc.sensors.encoder_ppr)
    assert res == pytest.approx(2 * math.pi / 8192)
    plant = Plant(twin.truth)
    for k in range(50):
        m = twin.read()
        twin.write(np.zeros(2))
        np.testing.assert_allclose(m.true_state, x, atol=1e-12)
        counts = m.encoders[:2] / res
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)  # whole counts
        assert np.all(np.abs(m.encoders[:2] - x[:2]) <= res / 2 + 1e-12)
        for _ in range(rq.twin.substeps):
            x = plant.step(x, np.zeros(2), rq.period / rq.twin.substeps)


def test_one_sample_delay_and_speed_limit(setup):
    cfg, rc = setup
    twin = DigitalTwin.from_config(cfg, quiet(rc))
    twin.place(np.zeros(2), 0)
    for k in range(4):
        twin.read()
        twin.write(np.array([1.0, -0.5]) * (k + 1))
    twin.read()
    # Written at tick k, applied on [t_{k+1}, t_{k+2}); the first interval gets zero.
    np.testing.assert_allclose(np.array(twin.applied), [[0, 0], [1, -0.5], [2, -1.0], [3, -1.5]])
    # A wheel at its speed limit gets no current that would speed it up further.
    twin.place(np.zeros(2), 0)
    # (slightly above the limit: friction slows the wheels during the delay tick)
    twin._x[4:] = [cfg.plant.wheel_speed_max + 2, -cfg.plant.wheel_speed_max - 2]
    twin.read()
    twin.write(np.array([2.0, -2.0]))
    twin.read()
    twin.read()
    np.testing.assert_allclose(twin.applied[-1], 0.0)


def test_estimator_recovers_the_state(setup):
    cfg, rc = setup
    twin = DigitalTwin.from_config(cfg, quiet(rc))
    est = StateEstimator(rc.sensors, rc.period)
    twin.place(np.array([0.2, 0.25]), 0)
    errs, truth = [], []
    for k in range(150):
        m = twin.read()
        x = est.update(m)
        twin.write(np.array([0.8, -0.6]) if k < 60 else np.zeros(2))
        errs.append(x - m.true_state)
        truth.append(m.true_state)
    err = np.abs(np.array(errs))[10:]
    res = encoder_resolution(rc.sensors.encoder_ppr)
    assert err[:, :2].max() <= res / 2 + 1e-12
    # Gyro path: one ADC step (2*5 V / 65536 / 0.063 V per rad/s = 2.4e-3 rad/s) each.
    assert err[:, 2:4].max() < 5e-3
    # Wheel speeds: a difference quotient lags by T/2 and the low-pass by tau, so the
    # error is at most |φ̈| (tau + T/2) plus two counts per period of quantisation.
    acc = np.abs(np.diff(np.array(truth)[:, 4:], axis=0)).max() / rc.period
    bound = acc * (rc.sensors.wheel_speed_tau + rc.period / 2) * 1.1 + 2 * res / rc.period
    assert err[:, 4:].max() <= bound
    assert err[:, 4:].max() > 0.5 * acc * rc.sensors.wheel_speed_tau  # the lag is really there


def test_gyro_zero_calibration_removes_the_bias(setup):
    cfg, rc = setup
    twin = DigitalTwin.from_config(cfg, rc)   # noisy, biased gyros, at rest at its equilibrium
    est = StateEstimator(rc.sensors, rc.period)
    samples = np.array([twin.read().gyro_v for _ in range(400)])
    est.calibrate_gyro_zero(samples)
    expected_zero = np.asarray(rc.sensors.gyro_zero_v) + rc.sensors.gyro_v_per_rad_s * np.asarray(rc.twin.gyro_bias)
    np.testing.assert_allclose(est.gyro_zero, expected_zero, atol=3 * rc.sensors.gyro_v_per_rad_s * rc.twin.gyro_noise / 20)
    assert np.all(np.abs(body_rates(np.zeros(6))) == 0)
