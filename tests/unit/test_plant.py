"""Known-answer tests of the plant model (issue: foundation)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rwip.plant import Plant, PlantParams, simulate
from rwip.policies import ZeroPolicy


def random_states(rng, n, theta=1.2, rate=4.0, wheel=300.0):
    return np.column_stack([
        rng.uniform(-theta, theta, (n, 2)), rng.uniform(-rate, rate, (n, 2)), rng.uniform(-wheel, wheel, (n, 2)),
    ])


def frictionless(p: PlantParams) -> PlantParams:
    return dataclasses.replace(p, b1=0.0, b2=0.0, b_w1=0.0, b_w2=0.0)


def test_mass_matrix_symmetric_positive_definite(rng):
    plant = Plant()
    x = random_states(rng, 1500, theta=np.pi / 2)
    m = plant.mass_matrix(x)
    assert m.shape == (1500, 4, 4)
    np.testing.assert_allclose(m, m.transpose(0, 2, 1), atol=1e-15)
    assert np.linalg.eigvalsh(m).min() > 0
    # Wheel rows: the wheels' spin inertia (wheel + rotor) sits on the diagonal.
    p = plant.params
    np.testing.assert_allclose(m[:, 2, 2], p.I_w + p.I_rotor)


def test_energy_conserved_without_friction_and_input():
    plant = Plant(frictionless(PlantParams()))
    x = np.array([0.3, -0.2, 1.5, -2.0, 120.0, -80.0])
    e0 = plant.energy(x)
    dt, n = 1e-3, 10_000
    for _ in range(n):
        x = plant.step(x, np.zeros(2), dt)
    drift = abs(plant.energy(x) - e0) / abs(e0)
    assert drift <= 1e-9, drift
    assert abs(x[0]) > 1e-3  # it really moved


def test_energy_rate_equals_power_of_generalized_forces(rng):
    plant = Plant()
    x = random_states(rng, 50, theta=0.7)
    u = rng.uniform(-3, 3, (50, 2))
    f = plant.xdot(x, u)
    h = 1e-6
    de_dt = (plant.energy(x + h * f) - plant.energy(x - h * f)) / (2 * h)
    np.testing.assert_allclose(de_dt, plant.power(x, u), rtol=1e-6, atol=1e-6)
    # ... and friction really dissipates: with zero current the power is negative.
    assert np.all(plant.power(x, np.zeros((50, 2))) < 0)


def test_linearize_matches_central_differences():
    plant = Plant()
    x0 = np.array([0.05, -0.03, 0.1, 0.2, 30.0, -20.0])
    u0 = np.array([0.5, -0.4])
    a, b = plant.linearize(x0, u0)
    h = 1e-6
    a_fd = np.column_stack([(plant.xdot(x0 + h * e, u0) - plant.xdot(x0 - h * e, u0)) / (2 * h) for e in np.eye(6)])
    b_fd = np.column_stack([(plant.xdot(x0, u0 + h * e) - plant.xdot(x0, u0 - h * e)) / (2 * h) for e in np.eye(2)])
    np.testing.assert_allclose(a, a_fd, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(b, b_fd, rtol=1e-6, atol=1e-6)


def _pendulum_modes(p: PlantParams) -> np.ndarray:
    a, _ = Plant(p).linearize()
    return np.linalg.eigvals(a[:4, :4])


def test_nominal_is_open_loop_stable_and_heavier_softer_plant_is_not():
    nominal = PlantParams()
    assert nominal.k1 > nominal.gravity_stiffness() and nominal.k2 > nominal.gravity_stiffness()
    assert _pendulum_modes(nominal).real.max() < 0
    changed = nominal.perturbed(mass_frac=0.3, spring_scale=0.8, friction_scale=1.0, holder_height=0.31)
    a, _ = Plant(changed).linearize()
    theta2_modes = np.linalg.eigvals(a[np.ix_([1, 3], [1, 3])])
    theta1_modes = np.linalg.eigvals(a[np.ix_([0, 2], [0, 2])])
    assert theta2_modes.real.max() > 0, "θ2 must become open-loop unstable"
    assert theta1_modes.real.max() < 0, "θ1 keeps k1 > m g l"


def test_positive_theta1_tilts_top_towards_plus_x():
    plant = Plant()
    r = plant.terms(np.array([0.2, 0, 0, 0, 0, 0]))["r_com"]
    assert r[0] > 0 and abs(r[1]) < 1e-12 and r[2] > 0
    r2 = plant.terms(np.array([0, 0.2, 0, 0, 0, 0]))["r_com"]
    assert r2[1] < 0, "θ2 about the body x axis: a positive angle moves the top towards −y"
    np.testing.assert_allclose(np.linalg.norm(r), plant.params.l_p)


def test_positive_current_accelerates_wheel_positively():
    plant = Plant()
    f = plant.xdot(np.zeros(6), np.array([1.0, 0.0]))
    assert f[4] > 0 and abs(f[5]) < abs(f[4])
    f2 = plant.xdot(np.zeros(6), np.array([0.0, 1.0]))
    assert f2[5] > 0


def test_gravity_alone_makes_upright_unstable():
    no_springs = dataclasses.replace(PlantParams(), k1=0.0, k2=0.0)
    f = Plant(no_springs).xdot(np.array([0.01, 0.01, 0, 0, 0, 0]), np.zeros(2))
    assert f[2] > 0 and f[3] > 0, "a small tilt must accelerate away from upright"
    modes = _pendulum_modes(no_springs)
    assert modes.real.max() > 0


def test_batch_of_different_plants_equals_single_runs(rng):
    base = PlantParams()
    plants = [
        base.perturbed(m, s, f, 0.31)
        for m, s, f in zip(rng.uniform(0, 0.3, 5), rng.uniform(0.8, 1, 5), rng.uniform(0.8, 1.2, 5))
    ]
    x0 = random_states(rng, 5, theta=0.3, rate=1.0, wheel=50.0)

    class Const(ZeroPolicy):
        def act(self, x):
            return np.tile([0.4, -0.3], (len(x), 1))

    batch = simulate(x0, Const(), 0.5, 0.01, params=plants, i_max=3.0)
    for i, p in enumerate(plants):
        single = simulate(x0[i], Const(), 0.5, 0.01, plant=Plant(p), i_max=3.0)
        np.testing.assert_allclose(batch.x[i], single.x[0], rtol=0, atol=1e-12)
    # Different plants really give different trajectories.
    assert np.abs(batch.x[0, -1] - batch.x[1, -1]).max() > 1e-4


def test_added_mass_is_a_rigid_body_change():
    base = PlantParams()
    heavy = base.with_added_mass(0.3, height=0.5)
    x = np.array([0.2, -0.1, 0, 0, 0, 0])
    dv = Plant(heavy).terms(x)["V"] - Plant(base).terms(x)["V"]
    np.testing.assert_allclose(dv, 0.3 * base.g * 0.5 * np.cos(0.2) * np.cos(-0.1), rtol=1e-12)
    np.testing.assert_allclose(heavy.inertia - base.inertia, 0.3 * 0.5**2 * np.diag([1, 1, 0]), atol=1e-15)


def test_saturation_in_simulate():
    class Huge(ZeroPolicy):
        def act(self, x):
            return np.full((len(x), 2), 50.0)

    res = simulate(np.zeros((2, 6)), Huge(), 0.1, 0.01, i_max=3.0)
    assert np.all(res.u == 3.0) and np.all(res.u_cmd == 50.0)


def test_wheel_speed_limit_blocks_further_acceleration():
    class Push(ZeroPolicy):
        def act(self, x):
            return np.full((len(x), 2), 3.0)

    res = simulate(np.zeros(6), Push(), 2.0, 0.01, i_max=3.0, wheel_speed_max=50.0)
    assert res.speed_limited.any()
    assert res.x[0, :, 4:].max() < 50.0 + 3 * 0.01 * 500  # at most one step past the limit


@pytest.mark.parametrize("bad", [{"m_p": -1.0}, {"I_p": ((1, 0, 0), (0, -1, 0), (0, 0, 1))}, {"alpha": 4.0}])
def test_impossible_parameters_rejected(bad):
    with pytest.raises(ValueError, match=next(iter(bad)).split("_")[0]):
        dataclasses.replace(PlantParams(), **bad)


def test_parameter_vector_round_trip():
    p = PlantParams().with_added_mass(0.2, 0.31, radius=0.015, thickness=0.036)
    assert PlantParams.from_vector(p.to_vector()) == p
