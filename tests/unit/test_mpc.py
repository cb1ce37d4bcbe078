"""The receding-horizon MPC policy: its bookkeeping (with a recording solver) and, when
the project's OCP solver is available, its closed loop against the OCP optimum."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from rwip.plant import N_PARAMS, PlantParams
from rwip.policies.mpc import MpcPolicy, shift_plan

H = 5  # plan intervals of the recording solver


@dataclass
class _Plan:
    x: np.ndarray
    u: np.ndarray
    success: bool
    solve_time: float


class RecordingSolver:
    """Returns plans whose currents identify the call and the step: u[j] = (call, j)."""

    def __init__(self, fail_every: int = 0, nan_on: tuple[int, ...] = ()) -> None:
        self.calls: list[tuple[np.ndarray, np.ndarray, object]] = []
        self.fail_every = fail_every
        self.nan_on = nan_on

    def solve(self, x0, params, guess=None):
        c = len(self.calls)
        self.calls.append((np.array(x0), np.array(params), guess))
        u = np.column_stack([np.full(H, float(c)), np.arange(H, dtype=float)])
        x = np.tile(np.asarray(x0, float), (H + 1, 1)) + np.arange(H + 1)[:, None]
        if c in self.nan_on:
            u[:] = np.nan
        ok = not (self.fail_every and (c + 1) % self.fail_every == 0)
        return _Plan(x=x, u=u, success=ok, solve_time=1e-3)


def _params(b: int) -> np.ndarray:
    p = np.tile(PlantParams().to_vector(), (b, 1))
    p[:, 0] += np.arange(b)  # distinguishable rows
    return p


def test_every_step_solves_each_row_on_its_own_plant_and_applies_the_first_current():
    solver = RecordingSolver()
    mpc = MpcPolicy(solver, _params(2))
    mpc.reset(2)
    x = np.arange(12, dtype=float).reshape(2, 6)
    u0 = mpc.act(x)
    np.testing.assert_array_equal(u0, [[0, 0], [1, 0]])
    assert solver.calls[0][2] is None, "the first solve has no warm start"
    np.testing.assert_array_equal(solver.calls[1][1], _params(2)[1])
    np.testing.assert_array_equal(solver.calls[1][0], x[1])
    u1 = mpc.act(x + 0.5)
    np.testing.assert_array_equal(u1, [[2, 0], [3, 0]])
    gx, gu = solver.calls[2][2]
    # Warm start: the row's previous plan shifted by one step, measured state first.
    np.testing.assert_array_equal(gx[0], x[0] + 0.5)
    np.testing.assert_array_equal(gx[1:-1], solver.calls[0][0] + np.arange(2, H + 1)[:, None])
    np.testing.assert_array_equal(gu[:-1, 1], np.arange(1, H))
    np.testing.assert_array_equal(gu[-1], gu[-2])
    assert mpc.timing()["n_solves"] == 4


def test_recompute_every_applies_the_plan_in_between():
    solver = RecordingSolver()
    mpc = MpcPolicy(solver, _params(1), recompute_every=3)
    mpc.reset(1)
    us = [mpc.act(np.zeros((1, 6)))[0] for _ in range(7)]
    assert len(solver.calls) == 3  # at steps 0, 3, 6
    np.testing.assert_array_equal(np.array(us)[:, 1], [0, 1, 2, 0, 1, 2, 0])
    np.testing.assert_array_equal(np.array(us)[:, 0], [0, 0, 0, 1, 1, 1, 2])
    gx, gu = solver.calls[1][2]
    np.testing.assert_array_equal(gu[:2, 1], [3, 4])  # shifted by the 3 steps elapsed


def test_failed_solves_are_counted_and_garbage_keeps_the_previous_plan():
    solver = RecordingSolver(fail_every=2, nan_on=(1,))
    mpc = MpcPolicy(solver, _params(1))
    mpc.reset(1)
    first = mpc.act(np.zeros((1, 6)))
    second = mpc.act(np.zeros((1, 6)))  # call 1 returns NaN: shifted call-0 plan applies
    np.testing.assert_array_equal(first, [[0, 0]])
    np.testing.assert_array_equal(second, [[0, 1]])
    assert mpc.n_failed == 1 and mpc.n_solves == 2


def test_reset_checks_the_batch_and_clears_statistics():
    mpc = MpcPolicy(RecordingSolver(), _params(3))
    with pytest.raises(ValueError, match="3 episodes"):
        mpc.reset(2)
    with pytest.raises(ValueError, match=f"\\(B, {N_PARAMS}\\)"):
        MpcPolicy(RecordingSolver(), np.zeros(N_PARAMS))
    mpc.reset(3)
    mpc.act(np.zeros((3, 6)))
    mpc.reset(3)
    assert mpc.n_solves == 0 and mpc.solve_times == []


def test_shift_plan_pads_with_the_last_entries():
    x = np.arange(7 * 6, dtype=float).reshape(7, 6)
    u = np.arange(12, dtype=float).reshape(6, 2)
    xs, us = shift_plan(x, u, 2, np.full(6, -1.0))
    np.testing.assert_array_equal(xs[0], -1.0)
    np.testing.assert_array_equal(xs[1:5], x[3:7])
    np.testing.assert_array_equal(xs[5:], [x[6], x[6]])
    np.testing.assert_array_equal(us, np.vstack([u[2:], u[5], u[5]]))


# ---------------------------------------------------- with the real OCP solver
def _build_solver(cfg, horizon):
    ocp = pytest.importorskip("rwip.ocp")
    if not hasattr(ocp, "build_solver"):
        pytest.skip("rwip.ocp.build_solver not available yet")
    problem = ocp.OcpProblem.from_config(cfg.ocp, horizon=horizon)
    return ocp.build_solver(problem, cfg.ocp)


def test_mpc_with_the_full_horizon_cannot_beat_the_ocp_and_stays_close(small_config):
    from rwip.evaluation import RolloutSettings, evaluate_policy
    from rwip.evaluation.data import TestSet

    from .evaluation_sets import EVAL

    cfg = small_config([*EVAL, "ocp.horizon=1.0", "evaluate.success.window=0.3"])
    settings = RolloutSettings.from_config(cfg)
    solver = _build_solver(cfg, cfg.ocp.horizon)
    x0 = np.array([0.08, -0.06, 0.3, -0.2, 30.0, -20.0])
    p = PlantParams().to_vector()
    opt = solver.solve(x0, p)
    assert opt.success, opt.status
    ts = TestSet("nominal", np.array([0]), x0[None], p[None], opt.x[None], opt.u[None], np.array([opt.cost]))
    mpc = MpcPolicy(solver, ts.params)
    table, res, _ = evaluate_policy(mpc, ts, settings)
    # At step 0 the MPC solves exactly the OCP of the reference: same first current.
    np.testing.assert_allclose(res.u[0, 0], opt.u[0], atol=1e-4)
    # The OCP optimum is a lower bound of every feasible run over the same window (up to
    # the solver's tolerance); re-planning over a receding 1 s horizon stays close to it.
    ratio = float(table["cost_ratio"].iloc[0])
    assert 1 - 1e-4 <= ratio < 1.1, ratio
    assert mpc.n_failed == 0


def test_stage_runs_mpc_on_its_first_trajectories_and_reports_its_timing(tmp_path, small_config):
    from rwip.evaluation.run import run_evaluation
    from rwip.paths import Paths

    from .evaluation_sets import EVAL, initial_states, write_lqr_set

    cfg = small_config([*EVAL, "evaluate.policies=[lqr,mpc]", "evaluate.sets=[nominal]", "evaluate.mpc.n_traj=2",
                        "evaluate.mpc.horizon=0.3", "evaluate.mpc.recompute_every=2"])
    _build_solver(cfg, cfg.evaluate.mpc.horizon)  # skips without the OCP solver
    paths = Paths.tracked(tmp_path)
    n = cfg.evaluate.n_test
    x0 = initial_states(np.random.default_rng(5), n)
    write_lqr_set(paths.clean("nominal", write=True), cfg, x0, np.tile(PlantParams().to_vector(), (n, 1)))
    metrics = run_evaluation(cfg, paths, tmp_path / "out")
    t = metrics["mpc_timing"]["nominal"]
    assert t["n_traj"] == 2
    assert t["n_solves"] == 2 * cfg.ocp.n_steps // 2, "one solve per trajectory every second step"
    assert 0 < t["solve_time_median_s"] <= t["solve_time_max_s"]
    mpc = metrics["policies"]["mpc"]["nominal"]
    assert mpc["n"] == 2 and mpc["successes"] == 2, mpc
    assert metrics["policies"]["lqr"]["nominal"]["n"] == n


def test_mpc_episodes_on_two_workers_are_bitwise_those_run_here(small_config):
    """The stages share MPC's episodes out over Dask workers (rwip.evaluation.mpc): the
    rollouts and the solve counts must not depend on it."""
    from rwip.evaluation import RolloutSettings
    from rwip.evaluation.mpc import mpc_client, mpc_rollout, mpc_spec

    from .evaluation_sets import EVAL, initial_states

    cfg = small_config([*EVAL, "ocp.horizon=0.3", "evaluate.mpc.horizon=0.2", "evaluate.mpc.recompute_every=2",
                        "parallel.n_workers=2"])
    _build_solver(cfg, cfg.evaluate.mpc.horizon)  # skips without the OCP solver
    settings = RolloutSettings.from_config(cfg)
    spec = mpc_spec(cfg)
    rng = np.random.default_rng(11)
    x0 = initial_states(rng, 3)
    h = cfg.plant.mass_holder_height
    params = np.stack([PlantParams().perturbed(m, k, 1.0, holder_height=h).to_vector()
                       for m, k in ((0.0, 1.0), (0.2, 0.9), (0.3, 0.8))])
    here, t_here = mpc_rollout(spec, x0, params, settings, None)
    with mpc_client(cfg.parallel, len(x0)) as client:
        assert client is not None and len(client.scheduler_info()["workers"]) == 2
        there, t_there = mpc_rollout(spec, x0, params, settings, client)
    for field in ("x", "u", "u_cmd", "speed_limited"):
        np.testing.assert_array_equal(getattr(there, field), getattr(here, field), err_msg=field)
    assert here.x.shape == (3, cfg.ocp.n_steps + 1, 6)
    assert t_here["n_solves"] == t_there["n_solves"] == 3 * cfg.ocp.n_steps // 2
    assert t_here["n_failed"] == t_there["n_failed"]
    # Each episode ran on its own plant: swapping two plants changes the rollouts.
    swapped, _ = mpc_rollout(spec, x0, params[[0, 2, 1]], settings, None)
    assert not np.array_equal(swapped.x[1], here.x[1])
    np.testing.assert_array_equal(swapped.x[0], here.x[0])
    # A certainty-equivalent MPC planned on the nominal plant: the same rollout where that
    # is the true plant, another where the plant differs (the model is what it plans on).
    wrong, _ = mpc_rollout(spec, x0, params, settings, None, model=np.repeat(params[:1], 3, axis=0))
    np.testing.assert_array_equal(wrong.x[0], here.x[0])
    assert not np.array_equal(wrong.x[2], here.x[2])


def test_an_mpc_horizon_off_the_control_grid_is_one_error_naming_its_key(small_config):
    from rwip.errors import ConfigError
    from rwip.evaluation.mpc import mpc_spec

    from .evaluation_sets import EVAL

    with pytest.raises(ConfigError, match=r"evaluate\.mpc\.horizon.*multiple of ocp\.dt"):
        mpc_spec(small_config([*EVAL, "evaluate.mpc.horizon=0.015"]))
    assert mpc_spec(small_config([*EVAL, "evaluate.mpc.horizon=0.2"])).problem.n_steps == 20


def test_mpc_rollout_refuses_no_episodes_or_a_plant_count_unlike_the_states(small_config):
    """Checked before any solver is built, so a caller's empty set is one clear error."""
    from rwip.evaluation import RolloutSettings
    from rwip.evaluation.mpc import mpc_rollout, mpc_spec

    from .evaluation_sets import EVAL

    cfg = small_config([*EVAL, "evaluate.mpc.horizon=0.2"])
    spec, settings = mpc_spec(cfg), RolloutSettings.from_config(cfg)
    one_plant = PlantParams().to_vector()[None]
    with pytest.raises(ValueError, match="got 0 states and 0 plants"):
        mpc_rollout(spec, np.zeros((0, 6)), np.zeros((0, N_PARAMS)), settings)
    with pytest.raises(ValueError, match="got 2 states and 1 plants"):
        mpc_rollout(spec, np.zeros((2, 6)), one_plant, settings)
    with pytest.raises(ValueError, match="one planning model per episode"):
        mpc_rollout(spec, np.zeros((2, 6)), np.repeat(one_plant, 2, axis=0), settings, model=one_plant)
