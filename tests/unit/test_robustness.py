"""The robustness benchmark: protocols, the achievable ceiling, paired tests, the stage's outputs."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from scipy.stats import binomtest

from rwip.config.load import compose
from rwip.data.shards import ShardStore
from rwip.evaluation.ceiling import ceiling_spec, select_states, solve_ceiling, solve_ceiling_shard
from rwip.evaluation.policies import PolicyFactory
from rwip.evaluation.protocols import StateGroup, all_groups, cells_named, map_groups, random_groups
from rwip.evaluation.robustness import RobustnessInputs, attach_ceiling, run_policies, run_robustness
from rwip.evaluation.rollout import RolloutSettings, rollout, score
from rwip.evaluation.stats import mcnemar_exact
from rwip.ocp import OcpProblem
from rwip.ocp.problem import WindowBox
from rwip.paths import Paths
from rwip.plant import Plant, PlantParams
from rwip.policies.base import PlantLqrPolicy, ZeroPolicy, plant_lqr_policy

SMALL_MAP = ["robustness.map.mass_frac=[0.0,0.3,0.6]", "robustness.map.spring_scale=[1.0,0.8,0.6]"]


def _cfg(*overrides: str):
    return compose(["scale=quick", "plant.source=config", *overrides])


@pytest.fixture(scope="module")
def nominal() -> PlantParams:
    return _cfg().plant.params.to_params()


def _group(name: str, x0: np.ndarray, params: np.ndarray) -> StateGroup:
    n = len(x0)
    plant = pd.DataFrame({"mass_frac": 0.0, "spring_scale": 1.0, "friction_scale": 1.0, "rest_offset": 0.0,
                          "in_box": True}, index=range(n))
    return StateGroup("map", name, np.arange(n, dtype=np.int64), np.asarray(x0, float), np.asarray(params, float),
                      plant)


# ------------------------------------------------------------------ protocols
def test_random_protocol_is_reproducible_and_independent_of_batch_and_policies(nominal):
    a = random_groups(_cfg().robustness, _cfg().sampling, nominal, 0.31)
    b = random_groups(_cfg("evaluate.policies=[free]", "robustness.random.n=35").robustness, _cfg().sampling,
                      nominal, 0.31)
    for ga, gb in zip(a, b):
        n = len(ga)
        np.testing.assert_array_equal(ga.x0, gb.x0[:n])          # more states drawn: the first ones unchanged
        np.testing.assert_array_equal(ga.params, gb.params[:n])
    other = random_groups(_cfg("robustness.seed=1").robustness, _cfg().sampling, nominal, 0.31)
    assert not np.allclose(a[0].x0, other[0].x0)
    # The nominal and changed columns share their initial states; only the plants differ.
    np.testing.assert_array_equal(a[0].x0, a[1].x0)
    assert np.allclose(a[0].params, nominal.to_vector())
    assert np.unique(a[1].params, axis=0).shape[0] == len(a[1])


def test_random_states_fill_the_sampling_box_and_plants_honour_the_ranges(nominal):
    cfg = _cfg("robustness.random.n=400")
    nom, pert = random_groups(cfg.robustness, cfg.sampling, nominal, cfg.plant.mass_holder_height)
    hi = np.array([cfg.sampling.theta_max] * 2 + [cfg.sampling.thetadot_max] * 2 + [cfg.sampling.phidot_max] * 2)
    assert np.all(np.abs(nom.x0) <= hi)
    assert np.all(np.abs(nom.x0).max(axis=0) > 0.95 * hi)    # the whole box, not a filtered corner
    p = cfg.sampling.perturbation
    for col, rng in (("mass_frac", p.mass_frac), ("spring_scale", p.spring_scale),
                     ("friction_scale", p.friction_scale)):
        v = pert.plant[col].to_numpy()
        assert rng[0] <= v.min() and v.max() <= rng[1]
    assert pert.plant["in_box"].all()


def test_the_random_protocol_can_draw_outside_the_training_box_with_one_override(nominal):
    box = _cfg("robustness.random.n=200")
    out = _cfg("robustness.random.n=200",
               "robustness.random.perturbation={mass_frac:[0.3,0.6],spring_scale:[0.6,0.8],friction_scale:[1,1]}")
    _, pert = random_groups(out.robustness, out.sampling, nominal, out.plant.mass_holder_height)
    _, inside = random_groups(box.robustness, box.sampling, nominal, box.plant.mass_holder_height)
    v = pert.plant
    assert v["mass_frac"].between(0.3, 0.6).all() and v["spring_scale"].between(0.6, 0.8).all()
    assert (v["friction_scale"] == 1).all()
    # in_box still marks the training box (sampling.perturbation: mass <= 0.3, springs >= 0.8)
    assert not v["in_box"].any()
    np.testing.assert_array_equal(pert.x0, inside.x0)  # the same initial states


def test_map_has_the_same_states_in_every_cell_and_marks_the_training_box(nominal):
    cfg = _cfg(*SMALL_MAP)
    cells = map_groups(cfg.robustness, cfg.sampling, nominal, cfg.plant.mass_holder_height)
    assert len(cells) == 9
    for c in cells[1:]:
        np.testing.assert_array_equal(c.x0, cells[0].x0)
    inside = {(c.cell["mass_frac"], c.cell["spring_scale"]): c.cell["in_box"] for c in cells}
    # Edges of sampling.perturbation (mass 0..0.3, springs 0.8..1) are inside.
    assert inside[(0.0, 1.0)] and inside[(0.3, 0.8)] and inside[(0.3, 1.0)]
    assert not inside[(0.6, 1.0)] and not inside[(0.0, 0.6)]
    heavy = next(c for c in cells if c.cell["mass_frac"] == 0.6 and c.cell["spring_scale"] == 1.0)
    # The added mass is a rigid body at the holder: m_p, l_p and I_p move together.
    expected = nominal.perturbed(0.6, 1.0, 1.0, cfg.plant.mass_holder_height).to_vector()
    np.testing.assert_allclose(heavy.params[0], expected)


def test_cells_are_found_by_a_prefix_of_their_label_and_a_wrong_one_lists_them(nominal):
    cfg = _cfg(*SMALL_MAP)
    groups = all_groups(cfg, nominal)
    corner = cells_named(groups, "m0.30_k0.80")
    assert [c.name for c in corner] == ["m0.30_k0.80_b1.00_o0.000"] and corner[0].cell["mass_frac"] == 0.3
    heavy = cells_named(groups, "m0.60")
    assert {c.cell["spring_scale"] for c in heavy} == {1.0, 0.8, 0.6} and all(c.protocol == "map" for c in heavy)
    with pytest.raises(ValueError, match=r"no map cell starts with 'm9'.*m0\.00_k1\.00"):
        cells_named(groups, "m9")
    with pytest.raises(ValueError):
        cells_named(groups, "perturbed")  # a random set is not a map cell


# ----------------------------------------------------------- oracle baselines
def _small_states(n: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, (n, 6)) * np.array([0.1, 0.1, 0.1, 0.1, 10.0, 10.0])


def test_oracle_lqr_settles_small_states_on_every_stable_cell_and_a_flipped_one_fails(nominal):
    cfg = _cfg(*SMALL_MAP)
    settings = RolloutSettings.from_config(cfg)
    plant = Plant()
    x0 = _small_states(40)
    rng = np.random.default_rng(5)
    swing = np.zeros((40, 6))
    swing[:, :2] = rng.uniform(0.12, 0.2, (40, 2)) * rng.choice([-1, 1], (40, 2))
    stable_cells = 0
    for cell in map_groups(cfg.robustness, cfg.sampling, nominal, cfg.plant.mass_holder_height):
        params = np.broadcast_to(cell.params[0], (len(x0), cell.params.shape[1]))
        a, _ = plant.linearize(params=cell.params[0])
        oracle = plant_lqr_policy(plant, params, cfg.ocp.Q, cfg.ocp.R, cfg.ocp.dt, cfg.plant.i_max)
        flipped = PlantLqrPolicy(-oracle.gains, cfg.plant.i_max, name="flipped")
        ok = score(rollout(oracle, x0, params, settings, plant), settings)["success"].to_numpy()
        bad = score(rollout(flipped, x0, params, settings, plant), settings)["success"].to_numpy()
        free = score(rollout(ZeroPolicy(), swing, params, settings, plant), settings)["success"].to_numpy()
        assert not bad.any(), cell.name
        if np.linalg.eigvals(a).real.max() < 0:
            stable_cells += 1
            assert ok.mean() >= 0.95, (cell.name, ok.mean())
        # Lightly damped springs (the free amplitude decays to ~40 % in 4 s): from
        # 0.12-0.2 rad the pendulum still swings beyond 2° at 3.5 s without control.
        assert not free.any(), cell.name
    assert stable_cells >= 3  # (0, 1.0), (0.3, 1.0), (0, 0.8): k > m g l on both axes


def test_oracle_lqr_equals_the_nominal_lqr_on_the_nominal_plant(nominal):
    cfg = _cfg()
    plant = Plant(nominal)
    from rwip.policies.base import lqr_policy

    one = lqr_policy(plant, cfg.ocp.Q, cfg.ocp.R, cfg.ocp.dt, cfg.plant.i_max)
    each = plant_lqr_policy(plant, np.tile(nominal.to_vector(), (3, 1)), cfg.ocp.Q, cfg.ocp.R, cfg.ocp.dt,
                            cfg.plant.i_max)
    for k in each.gains:
        np.testing.assert_allclose(k, one.gain, rtol=1e-10, atol=1e-12)


# ---------------------------------------------------------------- the ceiling
def _ceiling(cfg, group: StateGroup) -> pd.DataFrame:
    spec = ceiling_spec(cfg, [group])
    states = select_states([group], 0, len(group))
    _, _, meta = solve_ceiling_shard(0, spec.problem, spec.solver, spec.box, spec.criterion, states)
    return meta


def test_rest_at_the_upright_is_achievable_on_every_cell(nominal):
    cfg = _cfg(*SMALL_MAP)
    cells = map_groups(cfg.robustness, cfg.sampling, nominal, cfg.plant.mass_holder_height)
    group = _group("rest", np.zeros((len(cells), 6)), np.stack([c.params[0] for c in cells]))
    meta = _ceiling(cfg, group)
    assert (meta["verdict"] == "achievable").all(), meta[["verdict", "status"]]


def test_a_state_no_control_can_recover_is_not_achievable(nominal):
    cfg = _cfg()
    # Heavy and soft (open-loop unstable), already leaning 1 rad and falling at
    # 20 rad/s: the pendulum carries ~6 N m s, the wheels can absorb under 1 N m s,
    # and both start at +300 rad/s so that only decelerating currents are allowed.
    plant = nominal.perturbed(0.6, 0.6, 1.0, cfg.plant.mass_holder_height)
    group = _group("lost", np.array([[0.0, 1.0, 0.0, 20.0, 300.0, 300.0]]), plant.to_vector()[None])
    meta = _ceiling(cfg, group)
    assert meta["verdict"].iloc[0] != "achievable"
    assert not meta["achievable"].iloc[0]


def test_the_ceiling_bounds_every_policy_from_above_on_the_same_states(nominal, tmp_path):
    cfg = _cfg("robustness.random.n=6", "robustness.map.n=3", "robustness.ceiling.random_n=6",
               "robustness.ceiling.map_n=3", *SMALL_MAP, "evaluate.policies=[free,lqr,lqr_true]")
    groups = all_groups(cfg, nominal)
    spec = ceiling_spec(cfg, groups)
    meta, run = solve_ceiling(spec, ShardStore(tmp_path / "ceiling"), None)
    assert run["complete"] and len(meta) == len(spec.states)
    paths = Paths(tmp_path, tmp_path)
    factory = PolicyFactory(cfg, paths, nominal=nominal)
    results, _ = run_policies(cfg, groups, factory, RolloutSettings.from_config(cfg), Plant())
    results = attach_ceiling(results, meta)
    solved = results[results["ceiling_solved"]]
    assert len(solved) == len(meta) * 3
    violations = solved[solved["success"] & ~solved["achievable"].astype(bool)]
    assert violations.empty, violations[["policy", "group", "state_id"]]
    assert solved["achievable"].astype(bool).mean() > solved["success"].mean()


def test_ceiling_shards_resume_to_the_same_verdicts(nominal, tmp_path):
    cfg = _cfg("robustness.random.n=4", "robustness.ceiling.random_n=4", "robustness.ceiling.map_n=0",
               "robustness.ceiling.shard_size=2")
    spec = ceiling_spec(cfg, all_groups(cfg, nominal))
    whole, _ = solve_ceiling(spec, ShardStore(tmp_path / "a"), None)
    part, info = solve_ceiling(spec, ShardStore(tmp_path / "b"), None, max_shards=1)
    assert not info["complete"]
    resumed, info = solve_ceiling(spec, ShardStore(tmp_path / "b"), None)
    assert info["shards_resumed"] == 1 and info["complete"]
    cols = ["ceiling_id", "group", "state_id", "verdict", "cost"]
    pd.testing.assert_frame_equal(whole[cols], resumed[cols])


def test_window_box_bounds_exactly_the_criterion_samples():
    problem = OcpProblem.from_config(_cfg().ocp, horizon=1.0)
    lo, hi = problem.window_box(WindowBox(0.5, 0.035, 0.1, tighten=0.9))
    # x_1..x_100; the window is t >= 0.5 s: samples 50..100, i.e. rows 49..99.
    assert np.isinf(hi[48, 0]) and hi[49, 0] == pytest.approx(0.9 * 0.035)
    assert hi[-1, 2] == pytest.approx(0.09) and hi[-1, 4] == 300.0
    np.testing.assert_array_equal(lo, -hi)


# ----------------------------------------------------------------- statistics
@pytest.mark.parametrize("a_only,b_only,both,neither", [(9, 2, 30, 5), (0, 7, 10, 10), (15, 15, 1, 1), (40, 1, 0, 0)])
def test_exact_mcnemar_matches_the_binomial_test_on_discordant_pairs(a_only, b_only, both, neither):
    a = np.r_[np.ones(a_only), np.zeros(b_only), np.ones(both), np.zeros(neither)].astype(bool)
    b = np.r_[np.zeros(a_only), np.ones(b_only), np.ones(both), np.zeros(neither)].astype(bool)
    t = mcnemar_exact(a, b)
    assert (t["a_only"], t["b_only"], t["both"], t["neither"]) == (a_only, b_only, both, neither)
    assert t["p_value"] == pytest.approx(binomtest(a_only, a_only + b_only, 0.5).pvalue, rel=1e-12)
    assert t["diff"] == pytest.approx((a_only - b_only) / len(a))


def test_exact_mcnemar_without_discordant_pairs_is_one_and_checks_shapes():
    same = np.array([True, False, True])
    assert mcnemar_exact(same, same)["p_value"] == 1.0
    with pytest.raises(ValueError, match="same length"):
        mcnemar_exact(same, same[:2])


def _paired_frame(rob, nom, achievable, solved=None):
    n = len(rob)
    solved = np.ones(n, bool) if solved is None else solved
    rows = []
    for policy, success in (("rob", rob), ("nom", nom)):
        rows.append(pd.DataFrame({"protocol": "random", "group": "perturbed", "state_id": np.arange(n),
                                  "policy": policy, "success": success, "in_box": True,
                                  "achievable": pd.array(achievable, dtype="boolean"), "ceiling_solved": solved}))
    return pd.concat(rows, ignore_index=True)


def test_the_smallest_attainable_p_is_what_settling_every_achievable_state_would_give():
    from rwip.evaluation.robustness import findings, paired_tests

    # 40 states; the nominal NN fails 6, of which 4 are achievable; the robust NN fixes 2.
    nom = np.ones(40, bool)
    nom[:6] = False
    achievable = np.ones(40, bool)
    achievable[4:6] = False
    rob = nom.copy()
    rob[:2] = True
    (row,) = paired_tests(_paired_frame(rob, nom, achievable), [("rob", "nom")])
    assert (row["a_only"], row["b_only"]) == (2, 0) and row["p_value"] == pytest.approx(0.5)
    # At best 4 / 0 discordant: p = 2 / 2**4, above 0.1, whatever the robust NN does.
    assert row["p_attainable"] == pytest.approx(binomtest(4, 4, 0.5).pvalue) == pytest.approx(0.125)
    summary = {"random": {"perturbed": {"rob": {"ceiling": {"n": 0}}}}}
    text = " ".join(findings(summary, [row], {"robust_nn": "rob", "nominal_nn": "nom"}))
    assert "would reach p = 0.12 on these states" in text
    # Without the ceiling on every state there is no bound to give.
    solved = np.ones(40, bool)
    solved[0] = False
    (row,) = paired_tests(_paired_frame(rob, nom, achievable, solved), [("rob", "nom")])
    assert np.isnan(row["p_attainable"])


# ------------------------------------------------------------------ the stage
def test_run_robustness_writes_tables_figures_and_findings_from_the_numbers(nominal, tmp_path):
    cfg = _cfg("robustness.random.n=8", "robustness.map.n=4", "robustness.ceiling.random_n=3",
               "robustness.ceiling.map_n=1", *SMALL_MAP, "evaluate.policies=[free,lqr,lqr_true]",
               "evaluate.roles.nominal_nn=lqr", "evaluate.roles.robust_nn=lqr_true",
               "robustness.compare=[[robust_nn,nominal_nn],[lqr,free]]")
    groups = all_groups(cfg, nominal)
    meta, _ = solve_ceiling(ceiling_spec(cfg, groups), ShardStore(tmp_path / "ceiling"), None)
    out = tmp_path / "out"
    m = run_robustness(cfg, Paths(tmp_path, tmp_path), out, factory=PolicyFactory(cfg, Paths(tmp_path, tmp_path),
                       nominal=nominal), inputs=RobustnessInputs(groups, meta))
    res = pd.read_parquet(out / "results.parquet")
    assert set(res["policy"]) == {"free", "lqr", "lqr_true"}
    assert len(res) == 3 * (2 * 8 + 9 * 4)
    s = m["summary"]["random"]["perturbed"]["lqr"]["success"]
    sub = res[(res["protocol"] == "random") & (res["group"] == "perturbed") & (res["policy"] == "lqr")]
    assert s["k"] == int(sub["success"].sum()) and s["n"] == 8
    paired = json.loads((out / "tables" / "paired.json").read_text())["rows"]
    row = next(r for r in paired if r["protocol"] == "random" and r["scope"] == "perturbed" and r["a"] == "lqr_true")
    a = res[(res.protocol == "random") & (res.group == "perturbed") & (res.policy == "lqr_true")]["success"]
    assert row["a_only"] == int((a.to_numpy() & ~sub["success"].to_numpy()).sum())
    assert any("robust NN (lqr_true)" in f and "nominal NN (lqr)" in f for f in m["findings"])
    for name in ("map_free.png", "map_lqr.png", "map_lqr_true.png", "map_ceiling.png"):
        assert (out / "figures" / name).read_bytes()[:4] == b"\x89PNG"
    cells = pd.read_csv(out / "tables" / "map.csv")
    assert len(cells) == 9 * 3 and cells["in_box"].sum() == 4 * 3
