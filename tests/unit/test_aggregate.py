"""Closed-loop data aggregation: reproducible plant draws inside their ranges, rollouts
that are what the network does, labels that are the expert's, resumable shards, the
weighted loss, and the fine-tuning rounds of a training job."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import torch

from rwip.config import compose
from rwip.config.load import compose_dict
from rwip.criteria import blown_up, is_success, settling_margin
from rwip.data.windows import SequenceSet, WindowSet
from rwip.evaluation.rollout import RolloutSettings
from rwip.ocp.solver import cached_solver
from rwip.paths import Paths
from rwip.plant import PlantParams
from rwip.training import FitSettings, build_network, evaluate_loss, fit
from rwip.training.aggregate import (
    DRAW_COLUMNS, draw_rollouts, hardest, label_steps, read_rounds, roll_out, round_spec, round_store, run_round,
)
from rwip.training.synthetic import lqr_rollouts, write_clean_set

# A 1 s expert keeps every solve cheap; the mechanics do not depend on the horizon.
SHORT = [
    "plant.source=config", "tracking.enabled=false", "train.num_threads=1", "train.device=cpu",
    "train.drop_final=0", "ocp.horizon=1.0", "evaluate.success.window=0.5",
    "model.lstm.hidden=16", "model.lstm.head=[16]", "model.lstm.dropout=0.0", "model.lstm.chunk=0",
    "train.aggregate.rollouts=6", "train.aggregate.label_every=20", "train.aggregate.shard_size=2",
    "train.aggregate.rounds=1", "train.aggregate.epochs=2", "train.parallel_jobs=1",
    # A plain round: the candidates' tests below set their own.
    "train.aggregate.candidates=null",
    "train.jobs.lstm_robust.aggregate=true",
]


def fit_settings(**values) -> FitSettings:
    """The loop's settings of these tests, every value named: RMSprop at 8e-4, seed 0,
    windows (chunk 0), the lowest validation MSE selected, no patience, no progress bar.
    ``values`` gives ``epochs`` and ``batch_size`` (no value here) and overrides the rest."""
    return FitSettings(**{"optimizer": "rmsprop", "lr": 8e-4, "seed": 0, "chunk": 0, "select": "val_loss",
                          "check_every": 1, "patience": 0, "progress": False, **values})


@pytest.fixture(scope="module")
def cfg():
    torch.set_num_threads(1)
    return compose(SHORT)


@pytest.fixture(scope="module")
def net(cfg):
    """A small stateful LSTM with its scaling set (untrained: it visits varied states)."""
    n = build_network(cfg, "lstm")
    x, u, _ = lqr_rollouts(cfg, 8, 1.0, seed=3)
    n.set_scaling(*SequenceSet.build(x, u, n.with_currents).feature_stats())
    return n.eval()


def _spec(cfg, net, k=1):
    return round_spec(cfg, "lstm_robust", k, net)


def _round(cfg, net, folder, **kw):
    return run_round(_spec(cfg, net), cfg.train.aggregate, cfg.sampling, PlantParams(), cfg.plant.mass_holder_height,
                     net, RolloutSettings.from_config(cfg), folder, client=None, overwrite=cfg.shards.overwrite, **kw)


# ------------------------------------------------------------------ domain randomisation
def test_draws_are_reproducible_per_rollout_and_honour_each_range_edges_included():
    over = ["train.aggregate.plants.mass_frac=[0.1,0.1]", "train.aggregate.plants.spring_scale=[0.6,0.9]",
            "train.aggregate.plants.friction_scale=[1.2,1.2]", "train.aggregate.plants.rest_offset=[-0.01,0.02]"]
    c = compose(SHORT + over)
    agg, nominal = c.train.aggregate, PlantParams()
    x0, p, d = draw_rollouts(agg, c.sampling, nominal, c.plant.mass_holder_height, "job", 1, range(200))
    x0b, pb, db = draw_rollouts(agg, c.sampling, nominal, c.plant.mass_holder_height, "job", 1, [7, 150])
    np.testing.assert_array_equal(x0[[7, 150]], x0b)  # one generator per rollout: independent of the batch
    np.testing.assert_array_equal(p[[7, 150]], pb)
    assert list(d.columns) == list(DRAW_COLUMNS)
    assert (d["mass_frac"] == 0.1).all() and (d["friction_scale"] == 1.2).all()  # a degenerate range is its edge
    assert d["spring_scale"].between(0.6, 0.9).all() and d["spring_scale"].max() > 0.88
    assert d["theta1_0"].between(-0.01, 0.02).all() and d["theta2_0"].between(-0.01, 0.02).all()
    assert not np.allclose(d["theta1_0"], d["theta2_0"])  # drawn independently
    hi = np.array([c.sampling.theta_max] * 2 + [c.sampling.thetadot_max] * 2 + [c.sampling.phidot_max] * 2)
    assert (np.abs(x0) <= hi).all()
    # The plant vector is the drawn plant: springs scaled, rest offsets set.
    i = 3
    want = nominal.perturbed(0.1, d["spring_scale"][i], 1.2, holder_height=c.plant.mass_holder_height).to_vector()
    got = PlantParams.from_vector(p[i])
    assert got.theta1_0 == pytest.approx(d["theta1_0"][i]) and got.theta2_0 == pytest.approx(d["theta2_0"][i])
    assert got.k1 == pytest.approx(PlantParams.from_vector(want).k1)
    other, _, _ = draw_rollouts(agg, c.sampling, nominal, c.plant.mass_holder_height, "job", 2, range(5))
    assert not np.allclose(other, x0[:5])  # another round draws other states
    c2 = compose(SHORT + over + ["train.aggregate.seed=8"])
    x0c, _, _ = draw_rollouts(c2.train.aggregate, c2.sampling, nominal, c.plant.mass_holder_height, "job", 1, range(5))
    assert not np.allclose(x0c, x0[:5])


def test_a_range_outside_what_the_rig_allows_is_refused_naming_the_key():
    from rwip.errors import ConfigError

    with pytest.raises(ConfigError, match="train.aggregate.plants.mass_frac"):
        compose(SHORT + ["train.aggregate.plants.mass_frac=[0,1.5]"])


def test_sensor_noise_and_delay_reach_the_policy(cfg, net):
    settings = RolloutSettings.from_config(cfg)
    x0, p, _ = draw_rollouts(cfg.train.aggregate, cfg.sampling, PlantParams(), cfg.plant.mass_holder_height, "j", 1,
                             range(3))
    clean = roll_out(net, x0, p, settings, 0.0, 0, np.random.default_rng(0))
    np.testing.assert_array_equal(clean.obs, clean.x)
    noisy = roll_out(net, x0, p, settings, 0.05, 0, np.random.default_rng(0))
    dev = noisy.obs[:, :-1] - noisy.x[:, :-1]
    assert np.abs(dev[..., :2]).max() == 0  # angles are encoder-exact
    assert 0.03 < dev[..., 2:].std() < 0.07
    late = roll_out(net, x0, p, settings, 0.0, 1, np.random.default_rng(0))
    np.testing.assert_array_equal(late.applied[:, 0], 0.0)  # nothing arrives in the first period


# ------------------------------------------------------------------ a round on disk
@pytest.fixture(scope="module")
def round_folder(cfg, net, tmp_path_factory):
    folder = tmp_path_factory.mktemp("aggregate")
    info = _round(cfg, net, folder)
    return folder, info


def test_new_states_are_states_the_policy_visited(cfg, net, round_folder):
    folder, info = round_folder
    steps, meta = round_store(folder, 1).read()
    assert info["rollouts"] == 6 and len(meta) == 6 and (meta["round"] == 1).all()
    n1 = cfg.ocp.n_steps + 1
    x = steps[["theta1", "theta2", "theta1_dot", "theta2_dot", "phi1_dot", "phi2_dot"]].to_numpy().reshape(6, n1, 6)
    # Re-simulate rollout 4 alone from its stored initial state and plant.
    x0 = meta.loc[4, [c for c in meta.columns if c.startswith("x0_")]].to_numpy(float)[None]
    p = meta.loc[4, [c for c in meta.columns if c.startswith("p_")]].to_numpy(float)[None]
    again = roll_out(net, x0, p, RolloutSettings.from_config(cfg), 0.0, 0, np.random.default_rng(0))
    # float32 network, batch of 1 against a batch of 2: equal to rounding, not bitwise.
    np.testing.assert_allclose(again.x[0], x[4], rtol=1e-7, atol=1e-6)
    applied = steps[["a1", "a2"]].to_numpy().reshape(6, n1, 2)[:, :-1]
    np.testing.assert_allclose(again.applied[0], applied[4], rtol=1e-6, atol=1e-6)
    assert np.abs(x[4] - x[3]).max() > 1e-2  # and another rollout is not


def test_each_label_equals_an_independent_solve_from_that_state_on_that_plant(cfg, net, round_folder):
    folder, _ = round_folder
    steps, meta = round_store(folder, 1).read()
    n1 = cfg.ocp.n_steps + 1
    x = steps[["theta1", "theta2", "theta1_dot", "theta2_dot", "phi1_dot", "phi2_dot"]].to_numpy().reshape(6, n1, 6)
    lab = steps[["u1", "u2"]].to_numpy().reshape(6, n1, 2)
    labelled = label_steps(n1 - 1, cfg.train.aggregate.label_every)
    assert np.isfinite(lab[:, labelled]).all()
    others = np.setdiff1d(np.arange(n1), labelled)
    assert np.isnan(lab[:, others]).all()
    spec = _spec(cfg, net)
    solver = cached_solver(spec.problem, **spec.solver)  # cold: no warm start from the previous plan
    p = meta[[c for c in meta.columns if c.startswith("p_")]].to_numpy(float)
    for b, k in [(0, 0), (1, 40), (5, 80), (3, 60)]:
        res = solver.solve(x[b, k], p[b])
        assert res.success
        np.testing.assert_allclose(lab[b, k], res.u[0], atol=2e-3)


def test_a_resumed_round_writes_bitwise_the_same_shards(cfg, net, round_folder, tmp_path):
    folder, _ = round_folder
    part = _round(cfg, net, tmp_path, max_shards=1)  # "killed" after one of three shards
    assert len(round_store(tmp_path, 1).finished()) == 1 and part["shards_resumed"] == 0
    rest = _round(cfg, net, tmp_path)
    assert rest["shards_resumed"] == 1
    for i in range(3):
        for sub in ("steps", "meta"):
            a = (round_store(folder, 1).folder / sub / f"shard-{i:05d}.parquet").read_bytes()
            b = (round_store(tmp_path, 1).folder / sub / f"shard-{i:05d}.parquet").read_bytes()
            assert a == b, (sub, i)


def test_another_network_does_not_resume_the_round_of_the_first(cfg, net, round_folder):
    from rwip.errors import DataError

    folder, _ = round_folder
    other = build_network(cfg, "lstm")
    other.load_state_dict(net.state_dict())
    with torch.no_grad():
        next(other.parameters()).add_(0.01)
    with pytest.raises(DataError, match="net"):
        _round(cfg, other, folder)


def _steps_x(steps, n):
    return steps[["theta1", "theta2", "theta1_dot", "theta2_dot", "phi1_dot", "phi2_dot"]].to_numpy().reshape(n, -1, 6)


def test_a_round_with_candidates_labels_the_least_settled_of_them(net, tmp_path):
    """``train.aggregate.candidates``: 12 rolled out, the 6 least settled labelled. Checked
    against an independent roll-out of all 12 in one batch."""
    c = compose(SHORT + ["train.aggregate.candidates=12"])
    run = _round(c, net, tmp_path)
    steps, meta = round_store(tmp_path, 1).read()
    assert run["rollouts"] == 6 and run["candidates"] == 12
    settings = RolloutSettings.from_config(c)
    x0, p, _ = draw_rollouts(c.train.aggregate, c.sampling, PlantParams(), c.plant.mass_holder_height,
                             "lstm_robust", 1, range(12))
    every = roll_out(net, x0, p, settings, 0.0, 0, np.random.default_rng(0))
    # The criterion's own definitions, not the function under test: a blow-up ranks first.
    margin = np.where(blown_up(every.x, settings.criterion.blowup), np.inf,
                      settling_margin(every.x, settings.dt, settings.criterion))
    kept = meta["traj_id"].to_numpy()
    assert len(set(kept)) == 6 and kept.max() < 12
    dropped = np.setdiff1d(np.arange(12), kept)
    assert margin[kept].min() >= margin[dropped].max()  # none left out is less settled than one kept
    assert margin.max() > margin.min()  # (the untrained network's rollouts differ: the choice is not vacuous)
    np.testing.assert_allclose(meta["margin"], margin[kept], rtol=1e-6)
    # The stored rollouts are the candidates' own, at their draw indices.
    np.testing.assert_allclose(_steps_x(steps, 6), every.x[kept], rtol=1e-7, atol=1e-6)
    assert run["candidates_settled"] == pytest.approx(np.mean(is_success(every.x, settings.dt, settings.criterion)))
    np.testing.assert_array_equal(hardest(every, settings.dt, settings.criterion, 6)[0], np.sort(kept))
    # Killed after one shard and resumed: the same choice, the finished shard kept (not
    # solved again), bitwise the same shards.
    again = tmp_path / "again"
    _round(c, net, again, max_shards=1)
    first = next(round_store(again, 1).meta_dir.glob("shard-*.parquet"))
    written = first.stat().st_mtime_ns
    resumed = _round(c, net, again)
    assert resumed["shards_resumed"] == 1 and first.stat().st_mtime_ns == written
    for i in range(3):
        for sub in ("steps", "meta"):
            name = f"{sub}/shard-{i:05d}.parquet"
            assert (round_store(tmp_path, 1).folder / name).read_bytes() == \
                (round_store(again, 1).folder / name).read_bytes(), name


def test_as_many_candidates_as_rollouts_labels_the_rollouts_a_plain_round_does(net, round_folder, tmp_path):
    folder, _ = round_folder
    c = compose(SHORT + ["train.aggregate.candidates=6"])
    _round(c, net, tmp_path)
    for i in range(3):
        name = f"steps/shard-{i:05d}.parquet"
        assert (round_store(folder, 1).folder / name).read_bytes() == (round_store(tmp_path, 1).folder / name).read_bytes()


def test_fewer_candidates_than_rollouts_is_refused_naming_the_key():
    from rwip.errors import ConfigError

    with pytest.raises(ConfigError, match="train.aggregate.candidates"):
        compose(SHORT + ["train.aggregate.candidates=5"])


def test_read_rounds_weights_the_labelled_steps(cfg, round_folder):
    folder, _ = round_folder
    data = read_rounds(folder, 1, cfg.train.aggregate.label_every)
    assert data.obs.shape == (6, cfg.ocp.n_steps + 1, 6) and data.labels.shape == (6, cfg.ocp.n_steps, 2)
    every = cfg.train.aggregate.label_every
    assert set(np.unique(data.weights)) <= {0.0, float(every)}
    assert (data.weights[:, ::every] == every).all()
    assert data.weights.sum() == pytest.approx(6 * cfg.ocp.n_steps)  # a rollout weighs like a trajectory
    heavier = read_rounds(folder, 1, every, weight=2.5)
    np.testing.assert_array_equal(heavier.weights, 2.5 * data.weights)
    np.testing.assert_array_equal(heavier.labels, data.labels)


def test_the_loss_weight_leaves_the_rounds_shards_as_they_are(cfg):
    """train.aggregate.weight only weighs the loss: the rollouts and labels (and so a
    resumed round's shards) do not depend on it, so it stays out of the manifest."""
    net = build_network(cfg, "fnn")
    heavier = compose(SHORT + ["train.aggregate.weight=4"])
    assert round_spec(heavier, "job", 1, net).manifest() == round_spec(cfg, "job", 1, net).manifest()
    other = compose(SHORT + ["train.aggregate.label_every=10"])
    assert round_spec(other, "job", 1, net).manifest() != round_spec(cfg, "job", 1, net).manifest()


# ------------------------------------------------------------------ the weighted loss
@pytest.mark.parametrize("kind", ["sequence", "window"])
def test_unit_weights_change_nothing_and_zero_weights_hide_their_targets(cfg, kind):
    x, u, _ = lqr_rollouts(cfg, 6, 0.5, seed=2)
    arch = "lstm" if kind == "sequence" else "fnn"
    c = compose(SHORT + ["model.fnn.hidden=[16]"])
    build = (lambda *a, **k: SequenceSet.build(x, *a, **k)) if kind == "sequence" else \
        (lambda *a, **k: WindowSet.build(x, a[0], 1, *a[1:], **k))
    net = build_network(c, arch)
    plain, ones = build(u, False), build(u, False, weights=np.ones(u.shape[:2]))
    net.set_scaling(*plain.feature_stats())
    assert evaluate_loss(net, ones) == pytest.approx(evaluate_loss(net, plain), rel=1e-9)
    w = np.ones(u.shape[:2])
    w[:, 1::2] = 0.0
    wrong = u.copy()
    wrong[:, 1::2] += 5.0  # garbage where the weight is zero
    a, b = build(u, False, weights=w), build(wrong, False, weights=w)
    assert evaluate_loss(net, a) == pytest.approx(evaluate_loss(net, b), rel=1e-9)
    s = fit_settings(lr=1e-3, epochs=2, batch_size=64)
    n1, n2 = build_network(c, arch), build_network(c, arch)
    for n in (n1, n2):
        n.set_scaling(*plain.feature_stats())
    fit(n1, a, a, s)
    fit(n2, b, a, s)
    for p1, p2 in zip(n1.parameters(), n2.parameters()):
        torch.testing.assert_close(p1, p2, rtol=0, atol=0)


# ------------------------------------------------------------------ a job's rounds
def test_the_robust_fnn_job_aggregates_when_switched_on(tmp_path):
    """conf's robust job (``fnn_robust``, an FNN) with ``aggregate: true``: the FNN's
    round labels the visited steps and fine-tunes on them like the LSTM's below."""
    from rwip.stages._app import execute
    from rwip.stages.train import run

    over = [s for s in SHORT if not s.startswith("train.jobs.lstm_robust")] + [
        "train.epochs=2", "train.batch_size=400", "train.select.by=val_loss", "model.fnn.hidden=[16]",
        "train.jobs.fnn_robust.nominal=4", "train.jobs.fnn_robust.perturbed=6", "parallel.n_workers=1",
        "train.jobs.fnn_robust.aggregate=true"]
    x, u, p = lqr_rollouts(compose(over), 6, 1.0, seed=0)
    write_clean_set(tmp_path / "data/clean/nominal", x, u, p, 0.01)
    x, u, p = lqr_rollouts(compose(over), 8, 1.0, seed=1, perturbed=True)
    write_clean_set(tmp_path / "data/clean/perturbed", x, u, p, 0.01, first_id=1000)
    metrics = execute("train", run, compose_dict(over + ["key=fnn_robust"]), Paths.tracked(tmp_path),
                      metrics_dir=lambda ctx: ctx.paths.model(ctx.key, write=True))
    assert metrics["arch"] == "fnn" and metrics["aggregation_rounds"] == 1
    r1 = metrics["aggregation"]["round_1"]
    assert r1["rollouts"] == 6 and r1["labels"] == 6 * 5 and r1["label_failures"] == 0
    steps = pd.concat(pd.read_parquet(f) for f in sorted((tmp_path / "data/aggregate/fnn_robust/round-01/steps")
                                                         .glob("shard-*.parquet")))
    assert int(steps["u1"].notna().sum()) == 30
    assert list(pd.read_csv(tmp_path / "models/fnn_robust/curve.csv")["epoch"]) == [1, 2, 3, 4]


def test_training_job_aggregates_fine_tunes_and_records_its_rounds(cfg, tmp_path):
    from rwip.stages._app import execute
    from rwip.stages.train import run

    over = SHORT + ["train.epochs=2", "train.batch_size=400", "train.select.by=closed_loop",
                    "train.jobs.lstm_robust.nominal=4", "train.jobs.lstm_robust.perturbed=6",
                    "parallel.n_workers=1"]
    x, u, p = lqr_rollouts(compose(over), 6, 1.0, seed=0)
    write_clean_set(tmp_path / "data/clean/nominal", x, u, p, 0.01)
    x, u, p = lqr_rollouts(compose(over), 8, 1.0, seed=1, perturbed=True)
    write_clean_set(tmp_path / "data/clean/perturbed", x, u, p, 0.01, first_id=1000)
    paths = Paths.tracked(tmp_path)
    metrics = execute("train", run, compose_dict(over + ["key=lstm_robust"]), paths,
                      metrics_dir=lambda ctx: ctx.paths.model(ctx.key, write=True))
    assert metrics["aggregation_rounds"] == 1
    r1 = metrics["aggregation"]["round_1"]
    assert r1["rollouts"] == 6 and r1["labels"] == 6 * 5 and r1["label_failures"] == 0
    assert 0 <= r1["kept_epoch"] <= 2
    summary = json.loads((tmp_path / "data/aggregate/lstm_robust/rounds.json").read_text())
    assert summary["rounds"][0]["labels"] == 30
    curve = pd.read_csv(tmp_path / "models/lstm_robust/curve.csv")
    assert list(curve["epoch"]) == [1, 2, 3, 4]  # the round's epochs continue the first fit's
    published = tmp_path / "data/aggregate/lstm_robust"
    assert list((published / "round-01" / "meta").glob("shard-*.parquet")) and not list(published.rglob("*.pt"))
    again = execute("train", run, compose_dict(over + ["key=lstm_robust"]), paths)
    assert again["aggregation"]["round_1"]["shards_resumed"] == 3  # nothing solved twice
    assert again["best_val_loss"] == metrics["best_val_loss"]
    # A resume solves and trains nothing, yet the round's record keeps what the round cost
    # (a job trained ahead of its stage is always resumed so).
    assert r1["label_solve_s"] > 0 and r1["finetune_s"] > 0
    for key in ("label_solve_s", "label_wall_s", "rollout_s", "finetune_s"):
        assert again["aggregation"]["round_1"][key] == r1[key], key
    resumed = json.loads((tmp_path / "data/aggregate/lstm_robust/rounds.json").read_text())["rounds"][0]
    assert resumed["label_solve_s"] == r1["label_solve_s"] and resumed["finetune_s"] == r1["finetune_s"]
    # More rounds later, as `dvc repro` runs it: DVC has deleted the stage's outputs
    # first. The first fit and round 1 resume from the work folder, only round 2 is new.
    import shutil

    shutil.rmtree(tmp_path / "models/lstm_robust")
    shutil.rmtree(published)
    more = execute("train", run, compose_dict(over + ["key=lstm_robust", "train.aggregate.rounds=2"]), paths)
    assert more["resumed_from_epoch"] == 2 and more["aggregation"]["round_1"]["shards_resumed"] == 3
    assert more["aggregation"]["round_2"]["shards_resumed"] == 0 and more["aggregation_rounds"] == 2
