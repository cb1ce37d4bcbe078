"""Closed-loop evaluation: rollouts, the success criterion, costs and Wilson intervals."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rwip.criteria import blown_up, is_success, settling_margin, window_ok
from rwip.errors import ConfigError, DataError
from rwip.evaluation import RolloutSettings, evaluate_policy, load_test_set, rollout, score, wilson_interval
from rwip.evaluation.data import TEST_META
from rwip.paths import Paths
from rwip.plant import N_PARAMS, Plant, PlantParams
from rwip.policies import LinearPolicy, ZeroPolicy, lqr_policy
from rwip.policies.replay import ReplayPolicy

from .evaluation_sets import EVAL, initial_states, perturbed_params, write_lqr_set


@pytest.fixture(scope="module")
def cfg(small_config):
    return small_config(EVAL)


@pytest.fixture(scope="module")
def settings(cfg):
    return RolloutSettings.from_config(cfg)


@pytest.fixture(scope="module")
def lqr(cfg):
    return lqr_policy(Plant(cfg.plant.params.to_params()), cfg.ocp.Q, cfg.ocp.R, cfg.ocp.dt, i_max=cfg.plant.i_max)


# ------------------------------------------------------------------ Wilson
@pytest.mark.parametrize(
    "k, n, low, high",
    [
        (0, 10, 0.0, 0.2775),      # z²/(n + z²)
        (5, 10, 0.2366, 0.7634),
        (81, 263, 0.2553, 0.3662),  # Newcombe (1998), Table I example
        (15, 148, 0.0624, 0.1605),  # Newcombe (1998)
        (0, 20, 0.0, 0.1611),       # Newcombe (1998)
        (20, 20, 0.8389, 1.0),
    ],
)
def test_wilson_interval_matches_published_values(k, n, low, high):
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(low, abs=6e-5)
    assert hi == pytest.approx(high, abs=6e-5)


def test_wilson_interval_is_exact_at_the_ends():
    assert wilson_interval(0, 24)[0] == 0.0 and wilson_interval(24, 24)[1] == 1.0


def test_wilson_interval_rejects_impossible_counts():
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(11, 10)
    with pytest.raises(ValueError, match="n must be"):
        wilson_interval(0, 0)


# --------------------------------------------------------- success criterion
class _Crit:
    window, theta_max, thetadot_max, blowup = 0.5, 0.035, 0.1, 100.0


DT, N = 0.01, 400
FIRST_IN_WINDOW = N - 50  # t = 3.5 s, the first sample of the final 0.5 s


def _traj() -> np.ndarray:
    x = np.zeros((N + 1, 6))
    x[:, 4:] = 250.0  # spinning wheels are not a failure
    return x


@pytest.mark.parametrize(
    "k, col, value, ok",
    [
        (N, 0, 0.035, True),                        # exactly at the bound: inside
        (N, 0, 0.035 * (1 + 1e-9), False),          # just outside
        (N, 1, -0.035, True),
        (N, 1, -0.035 * (1 + 1e-9), False),
        (N, 2, 0.1, True),
        (N, 3, -0.1 * (1 + 1e-9), False),
        (FIRST_IN_WINDOW, 0, 0.04, False),          # first window sample counts
        (FIRST_IN_WINDOW - 1, 0, 0.04, True),       # the sample before it does not
        (10, 0, 100.0, True),                       # at the blow-up bound: fine
        (10, 2, 100.0 * (1 + 1e-9), False),         # just beyond: blown up
        (10, 4, 1e4, True),                         # wheel speeds never blow up
        (10, 5, np.nan, False),                     # NaN anywhere fails
        (FIRST_IN_WINDOW - 1, 1, np.inf, False),
    ],
)
def test_success_criterion_edge_cases(k, col, value, ok):
    x = _traj()
    x[k, col] = value
    assert bool(is_success(x, DT, _Crit)) is ok
    batch = np.stack([_traj(), x])
    assert is_success(batch, DT, _Crit).tolist() == [True, ok]


@pytest.mark.parametrize(
    "k, col, value, margin",
    [
        (N, 0, 0.035, 1.0),                # at the angle bound
        (N, 1, -0.0175, 0.5),              # half of it
        (N, 3, 0.15, 1.5),                 # 1.5 × the rate bound
        (FIRST_IN_WINDOW - 1, 0, 1.0, None),  # outside the window: no effect
        (N, 2, np.nan, np.inf),
    ],
)
def test_settling_margin_is_one_at_the_bounds_and_agrees_with_the_window(k, col, value, margin):
    x = _traj()
    base = float(settling_margin(x, DT, _Crit))
    x[k, col] = value
    got = float(settling_margin(x, DT, _Crit))
    assert got == pytest.approx(base if margin is None else margin)
    assert (got <= 1.0) == bool(window_ok(x, DT, _Crit.window, _Crit.theta_max, _Crit.thetadot_max))


def test_window_is_settling_only_and_blowup_is_separate():
    x = _traj()
    x[5, 0] = 150.0
    assert bool(window_ok(x, DT, 0.5, 0.035, 0.1)) and bool(blown_up(x, 100.0))
    assert not bool(blown_up(x, None)), "without a bound only non-finite states count"


def test_window_longer_than_horizon_names_the_key():
    class Long(_Crit):
        window = 5.0

    with pytest.raises(ConfigError, match="evaluate.success.window"):
        is_success(_traj(), DT, Long)


def test_filter_section_has_what_the_criterion_needs(cfg):
    x = _traj()
    assert bool(is_success(x, DT, cfg.filter.final, key="filter.final"))
    x[-1, 0] = 1.0
    assert not bool(is_success(x, DT, cfg.filter.final, key="filter.final"))


# ------------------------------------------------------------------ rollouts
def test_free_response_equals_the_plants_unforced_simulation(cfg, settings, rng):
    x0 = initial_states(rng, 3, scale=4.0)
    params = perturbed_params(rng, 3)
    res = rollout(ZeroPolicy(), x0, params, settings)
    plant, x = Plant(), x0.copy()
    for k in range(settings.n_steps):
        x = plant.step(x, np.zeros((3, 2)), cfg.ocp.dt, params=params)
        np.testing.assert_allclose(res.x[:, k + 1], x, rtol=0, atol=1e-13)
    assert not res.u.any() and not res.speed_limited.any()


def test_lqr_stabilises_small_initial_states(settings, lqr, rng):
    x0 = initial_states(rng, 8)
    table = score(rollout(lqr, x0, PlantParams().to_vector(), settings), settings)
    assert table["success"].all(), table
    assert not table["blown_up"].any()


def test_sign_flipped_lqr_fails(settings, lqr, rng):
    wrong = LinearPolicy(-lqr.gain, i_max=lqr.i_max, name="wrong")
    x0 = initial_states(rng, 8)
    table = score(rollout(wrong, x0, PlantParams().to_vector(), settings), settings)
    assert not table["success"].any(), table


def test_batch_of_one_equals_the_same_row_of_a_batch(settings, lqr, rng):
    x0 = initial_states(rng, 5, scale=6.0)
    params = perturbed_params(rng, 5)
    many = rollout(lqr, x0, params, settings)
    for b in (0, 3):
        one = rollout(lqr, x0[b : b + 1], params[b : b + 1], settings)
        # Equal up to the last bits of the gain product (BLAS sums in another order).
        np.testing.assert_allclose(one.x[0], many.x[b], rtol=0, atol=1e-10)
        np.testing.assert_allclose(one.u[0], many.u[b], rtol=0, atol=1e-10)


def test_per_trajectory_parameters_are_honoured(settings, lqr, rng):
    x0 = np.repeat(initial_states(rng, 1, scale=6.0), 2, axis=0)
    heavy = PlantParams().perturbed(0.3, 0.8, 1.2, 0.31)
    params = np.stack([PlantParams().to_vector(), heavy.to_vector()])
    both = rollout(lqr, x0, params, settings)
    assert np.abs(both.x[0] - both.x[1]).max() > 1e-3, "same start, different plants must differ"
    alone = rollout(lqr, x0[1:], heavy.to_vector(), settings, plant=Plant(heavy))
    np.testing.assert_allclose(alone.x[0], both.x[1], rtol=0, atol=1e-12)


def test_wheel_speed_limit_is_applied_and_counted(settings, rng):
    x0 = np.zeros((1, 6))
    x0[0, 4] = 299.0
    push = LinearPolicy(np.zeros((2, 6)), i_max=3.0)
    push.act = lambda x: np.tile([3.0, 0.0], (np.atleast_2d(x).shape[0], 1))  # always accelerate wheel 1
    res = rollout(push, x0, PlantParams().to_vector(), settings)
    table = score(res, settings)
    # One 10 ms step at 3 A adds K·i·dt/(I_w + I_rotor) ≈ 5 rad/s; past the limit the
    # drive cuts the current, so the wheel never gets further than one step beyond it.
    p = PlantParams()
    one_step = p.K * 3.0 * settings.dt / (p.I_w + p.I_rotor)
    assert 300 < res.x[0, :, 4].max() < 300 + 1.2 * one_step
    assert bool(table["speed_limited"].iloc[0]) and table["speed_limit_time"].iloc[0] > 0.5
    free = rollout(push, x0, p.to_vector(), dataclasses.replace(settings, wheel_speed_max=None))
    assert free.x[0, -1, 4] > 400, "without the limit the same currents spin the wheel up"


def test_saturation_time_counts_requests_beyond_the_limit(settings):
    class Big(ZeroPolicy):
        def act(self, x):
            return np.tile([5.0, 0.0], (np.atleast_2d(x).shape[0], 1))

    res = rollout(Big(), np.zeros((1, 6)), PlantParams().to_vector(), settings)
    table = score(res, settings)
    assert table["saturation_time"].iloc[0] == pytest.approx(settings.horizon)
    assert np.abs(res.u).max() <= 3.0


# ------------------------------------------------------- replay, data files
def test_replay_reproduces_an_open_loop_schedule_from_the_test_files(tmp_path, cfg, settings, rng):
    x0 = initial_states(rng, 4, scale=5.0)
    params = np.vstack([PlantParams().to_vector(), perturbed_params(rng, 3)])
    folder = Paths.tracked(tmp_path).clean("perturbed", write=True)
    write_lqr_set(folder, cfg, x0, params)
    ts = load_test_set(folder, "perturbed", 4, cfg.ocp.n_steps)
    table, res, _ = evaluate_policy(ReplayPolicy(ts.u_ocp), ts, settings)
    np.testing.assert_allclose(res.x, ts.x_ocp, rtol=0, atol=1e-12)
    np.testing.assert_allclose(table["cost_ratio"], 1.0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ts.params, params)


def test_replay_refuses_a_schedule_too_short_for_the_horizon(settings):
    short = ReplayPolicy(np.zeros((1, settings.n_steps - 1, 2)))
    with pytest.raises(IndexError, match="exhausted"):
        rollout(short, np.zeros((1, 6)), np.zeros(N_PARAMS) + PlantParams().to_vector(), settings)


def test_test_set_errors_name_the_file_and_key(tmp_path, cfg, rng):
    folder = Paths.tracked(tmp_path).clean("nominal", write=True)
    with pytest.raises(DataError, match=str(folder / TEST_META)):
        load_test_set(folder, "nominal", 2, cfg.ocp.n_steps)
    write_lqr_set(folder, cfg, initial_states(rng, 2), np.tile(PlantParams().to_vector(), (2, 1)))
    with pytest.raises(DataError, match="evaluate.n_test"):
        load_test_set(folder, "nominal", 3, cfg.ocp.n_steps)
    with pytest.raises(DataError, match="ocp.horizon"):
        load_test_set(folder, "nominal", 2, cfg.ocp.n_steps + 10)


def test_ocp_replay_reproduces_the_solver_optimum(cfg, settings, rng):
    """The simulator and the OCP agree: replaying the optimal currents gives the optimum."""
    ocp = pytest.importorskip("rwip.ocp")
    if not hasattr(ocp, "build_solver"):
        pytest.skip("rwip.ocp.build_solver not available yet")
    from rwip.evaluation.data import TestSet

    solver = ocp.build_solver(ocp.OcpProblem.from_config(cfg.ocp), cfg.ocp)
    x0 = np.array([[0.3, -0.2, 1.0, -0.5, 40.0, -60.0], [-0.25, 0.3, -1.5, 1.0, -50.0, 20.0]])
    params = np.vstack([PlantParams().to_vector(), perturbed_params(rng, 1)])
    sols = [solver.solve(x0[b], params[b]) for b in range(2)]
    assert all(s.success for s in sols), [s.status for s in sols]
    ts = TestSet("mixed", np.arange(2), x0, params, np.stack([s.x for s in sols]), np.stack([s.u for s in sols]),
                 np.array([s.cost for s in sols]))
    exact = dataclasses.replace(settings, wheel_speed_max=None)
    table, res, _ = evaluate_policy(ReplayPolicy(ts.u_ocp), ts, exact)
    np.testing.assert_allclose(table["cost_ratio"], 1.0, rtol=0, atol=1e-6)
    np.testing.assert_allclose(res.x, ts.x_ocp, rtol=0, atol=1e-5)
    # With the rig's speed limit on, an optimum that rides |φ̇| = 300 rad/s (to the
    # solver's tolerance, a hair beyond) has a current cut now and then: the replay
    # then departs from it, slightly.
    limited, _, _ = evaluate_policy(ReplayPolicy(ts.u_ocp), ts, settings)
    rides = np.abs(ts.x_ocp[:, :, 4:]).max(axis=(1, 2)) >= settings.wheel_speed_max
    assert not limited["speed_limited"].to_numpy()[~rides].any(), "only a run at the bound can be cut"
    np.testing.assert_allclose(limited["cost_ratio"], 1.0, rtol=0, atol=1e-3)
