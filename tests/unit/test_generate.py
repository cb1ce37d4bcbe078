"""Generation: per-trajectory seeding, shards, resume after a kill, Dask determinism,
and the generate/filter stages end to end on a shrunken configuration."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from rwip.config import compose, load_plant_params
from rwip.config.load import compose_dict
from rwip.data.shards import ShardStore, shard_ranges
from rwip.data.split import TEST_META, TEST_STEPS, TRAIN_META, TRAIN_STEPS
from rwip.data.trajectories import PARAM_COLUMNS, X0_COLUMNS, read_parquet
from rwip.errors import ConfigError, DataError
from rwip.ocp import OcpProblem
from rwip.ocp.generate import GenerateSpec, generate_set
from rwip.ocp.solver import solver_settings
from rwip.ocp.sampling import sample_trajectory
from rwip.paths import Paths
from rwip.stages import filter as filter_stage
from rwip.stages import generate as generate_stage
from rwip.stages._app import execute

SMALL = [
    "ocp.horizon=1.0", "plant.source=config", "tracking.enabled=false",
    "sampling.sets.nominal.n=6", "sampling.sets.perturbed.n=6", "sampling.shard_size=2",
]
# solve_time is wall time: the only column that legitimately differs between runs.
NONDETERMINISTIC = ["solve_time"]


@pytest.fixture(scope="module")
def cfg():
    return compose(SMALL)


def _spec(cfg, set_name="perturbed"):
    return GenerateSpec(
        set_name=set_name, n=cfg.sampling.sets[set_name].n, shard_size=cfg.sampling.shard_size,
        problem=OcpProblem.from_config(cfg.ocp), solver=solver_settings(cfg.ocp),
        sampling=cfg.sampling, nominal=cfg.plant.params.to_params(), holder_height=cfg.plant.mass_holder_height,
    )


def _frames(folder):
    steps, meta = ShardStore(folder).read()
    return steps, meta.drop(columns=NONDETERMINISTIC)


def test_samples_are_seeded_per_trajectory_and_within_the_ranges(cfg):
    nominal = cfg.plant.params.to_params()
    a = [sample_trajectory(cfg.sampling, "perturbed", i, nominal, 0.31) for i in range(50)]
    b = [sample_trajectory(cfg.sampling, "perturbed", i, nominal, 0.31) for i in reversed(range(50))][::-1]
    assert all(np.array_equal(s.x0, t.x0) and np.array_equal(s.params, t.params) for s, t in zip(a, b))
    x0 = np.array([s.x0 for s in a])
    hi = np.array([np.pi / 4] * 2 + [5.0] * 2 + [300.0] * 2)
    assert np.all(np.abs(x0) <= hi) and np.all(np.abs(x0).max(axis=0) > 0.7 * hi)
    m = np.array([s.mass_frac for s in a])
    k = np.array([s.spring_scale for s in a])
    f = np.array([s.friction_scale for s in a])
    assert m.min() >= 0 and m.max() <= 0.3 and k.min() >= 0.8 and k.max() <= 1.0 and f.min() >= 0.8 and f.max() <= 1.2
    s = a[7]
    expected = nominal.perturbed(s.mass_frac, s.spring_scale, s.friction_scale, holder_height=0.31)
    assert np.array_equal(s.params, expected.to_vector())
    # Nominal sets keep the nominal plant; sets differ in their draws.
    n0 = sample_trajectory(cfg.sampling, "nominal", 7, nominal, 0.31)
    assert np.array_equal(n0.params, nominal.to_vector()) and not np.array_equal(n0.x0, s.x0)
    with pytest.raises(ConfigError, match="key"):
        sample_trajectory(cfg.sampling, "bogus", 0, nominal, 0.31)


def test_shard_ranges_cover_every_id_once():
    r = shard_ranges(7, 3)
    assert [list(x) for x in r] == [[0, 1, 2], [3, 4, 5], [6]]


def test_killed_run_resumes_to_identical_data_and_dask_matches_in_process(cfg, tmp_path):
    spec = _spec(cfg)
    # Reference: one uninterrupted in-process run (one worker).
    ref = ShardStore(tmp_path / "ref")
    rep = generate_set(spec, ref, client=None, progress=False)
    assert rep.metrics()["n"] == 6 and rep.shards_total == 3 and rep.metrics()["complete"]
    ref_steps, ref_meta = _frames(ref.folder)

    # Killed after one shard (plus a half-written leftover), then resumed.
    store = ShardStore(tmp_path / "killed")
    generate_set(spec, store, client=None, progress=False, max_shards=1)
    assert store.finished() == {0}
    with pytest.raises(DataError, match="missing"):
        store.read_meta(expect_n=6)
    (store.steps_dir / ".shard-00001.parquet.123.tmp").write_bytes(b"partial")
    ref_steps.head(3).to_parquet(store.steps_path(2))  # steps without metadata: not finished
    rep2 = generate_set(spec, store, client=None, progress=False)
    assert rep2.shards_resumed == 1 and rep2.solved_now == 4
    steps, meta = _frames(store.folder)
    pd.testing.assert_frame_equal(steps, ref_steps)
    pd.testing.assert_frame_equal(meta, ref_meta)
    assert not list(store.steps_dir.glob(".*.tmp"))

    # Two Dask worker processes (a real LocalCluster): same shards, byte for byte in value.
    from rwip.parallel import dask_client

    par = compose(SMALL + ["parallel.n_workers=2"]).parallel
    dask_store = ShardStore(tmp_path / "dask")
    with dask_client(par) as client:
        assert len(client.scheduler_info()["workers"]) == 2
        rep3 = generate_set(spec, dask_store, client=client, progress=False)
    assert rep3.n_workers == 2
    steps, meta = _frames(dask_store.folder)
    pd.testing.assert_frame_equal(steps, ref_steps)
    pd.testing.assert_frame_equal(meta, ref_meta)

    # A changed configuration never mixes with old shards, and never deletes them
    # silently: it stops, naming what differs, unless told to discard them.
    changed = GenerateSpec(**{**spec.__dict__, "n": 4})
    before = sorted(p.name for p in ref.meta_dir.iterdir())
    with pytest.raises(DataError, match=r"holds 3 finished shard\(s\) of another configuration \(differs in: n\).*"
                                        r"shards.overwrite=true"):
        generate_set(changed, ref, client=None, progress=False)
    assert sorted(p.name for p in ref.meta_dir.iterdir()) == before
    assert ShardStore(tmp_path / "ref").prepare(changed.manifest(), overwrite=True) == 0


@pytest.mark.parametrize("damage", ["truncate_steps", "empty_meta", "foreign_meta"])
def test_a_damaged_finished_shard_is_refused_with_a_recovery_line_and_solved_again(cfg, tmp_path, damage):
    spec = _spec(cfg)
    store = ShardStore(tmp_path / "set")
    generate_set(spec, store, client=None, progress=False)
    ref_steps, ref_meta = _frames(store.folder)
    if damage == "truncate_steps":
        data = store.steps_path(1).read_bytes()
        store.steps_path(1).write_bytes(data[: len(data) // 2])
    elif damage == "empty_meta":
        store.meta_path(1).write_bytes(b"")
    else:  # another shard's metadata under this shard's name
        store.meta_path(1).write_bytes(store.meta_path(0).read_bytes())
    # Readers refuse it, naming the shard and how to recover.
    with pytest.raises(DataError, match=r"shard 1: .*rerun the stage"):
        store.read_meta(expect_n=6)
    # The generator repairs it: only that shard is solved again, to the same data.
    rep = generate_set(spec, store, client=None, progress=False)
    assert rep.shards_resumed == 2 and rep.solved_now == 2
    steps, meta = _frames(store.folder)
    pd.testing.assert_frame_equal(steps, ref_steps)
    pd.testing.assert_frame_equal(meta, ref_meta)


def test_generate_and_filter_stages_end_to_end(tmp_path):
    # Small initial states, so that most settle within the shortened 1 s horizon.
    raw = compose_dict(SMALL + ["key=nominal", "filter.test_size=1", "parallel.n_workers=1",
                                "sampling.theta_max=0.05", "sampling.thetadot_max=0.1", "sampling.phidot_max=20"])
    paths = Paths(read_root=tmp_path, write_root=tmp_path)
    # In-process client-free path is covered above; here the stage's own LocalCluster.
    gm = execute("generate", generate_stage.run, raw, paths, metrics_dir=lambda c: c.paths.ocp(c.key, write=True))
    assert gm["n"] == 6 and gm["shards"] == 3 and 0 <= gm["success_rate"] <= 1
    assert (tmp_path / "data/ocp/nominal/metrics.json").exists()
    meta = read_parquet(tmp_path / "data/ocp/nominal/meta")
    assert set(X0_COLUMNS + PARAM_COLUMNS) <= set(meta.columns)
    assert {"status", "success", "iterations", "solve_time", "cost", "constraint_violation"} <= set(meta.columns)

    fm = execute("filter", filter_stage.run, raw, paths, metrics_dir=lambda c: c.paths.clean(c.key, write=True))
    out = tmp_path / "data/clean/nominal"
    rules = pd.read_csv(out / "rules.csv")
    assert fm["kept"] >= 3, rules
    assert rules["rejected"].sum() == 6 - fm["kept"] and rules["remaining"].iloc[-1] == fm["kept"]
    assert fm["n_test"] == 1 and fm["n_train"] == fm["kept"] - 1
    assert fm["thesis_kept_fraction"] == pytest.approx(5300 / 8000)
    test_meta, train_meta = read_parquet(out / TEST_META), read_parquet(out / TRAIN_META)
    assert len(test_meta) == 1 and len(train_meta) == fm["n_train"]
    assert not set(test_meta["traj_id"]) & set(train_meta["traj_id"])
    assert set(read_parquet(out / TEST_STEPS)["traj_id"]) == set(test_meta["traj_id"])
    assert read_parquet(out / TRAIN_STEPS).groupby("traj_id").size().eq(101).all()
    assert test_meta["success"].all()

    # Filtering with another configuration than the shards were solved for is refused.
    other = {**raw, "sampling": {**raw["sampling"], "seed": raw["sampling"]["seed"] + 1}}
    with pytest.raises(DataError, match=r"another configuration \(differs in: sampling\).*generate@nominal"):
        execute("filter", filter_stage.run, other, paths)


def test_a_second_writer_stops_at_once_naming_the_first_and_touches_nothing(cfg, tmp_path):
    import json
    import os
    import socket

    spec = _spec(cfg)
    store = ShardStore(tmp_path / "set")
    generate_set(spec, store, client=None, progress=False, max_shards=1)
    before = sorted(p.name for p in store.meta_dir.iterdir())
    # A live writer (this test's parent process) holds the set, with another configuration.
    lock = store.folder / ".writer.lock"
    lock.write_text(json.dumps({"host": socket.gethostname(), "pid": os.getppid(), "since": "t0",
                                "fingerprint": "other"}))
    changed = GenerateSpec(**{**spec.__dict__, "n": 4})
    with pytest.raises(DataError, match=rf"another writer is at work \(process {os.getppid()} .*other"):
        generate_set(changed, store, client=None, progress=False)
    assert sorted(p.name for p in store.meta_dir.iterdir()) == before  # nothing deleted or written
    # A lock left by a process that is gone is taken over; the lock is released at the end.
    lock.write_text(json.dumps({"host": socket.gethostname(), "pid": 2 ** 22 + 12345, "since": "t0",
                                "fingerprint": "dead"}))
    rep = generate_set(spec, store, client=None, progress=False)
    assert rep.shards_resumed == 1 and rep.metrics()["complete"] and not lock.exists()


def test_stage_rejects_an_unknown_set(tmp_path):
    raw = compose_dict(SMALL + ["key=bogus"])
    with pytest.raises(ConfigError, match="key"):
        execute("generate", generate_stage.run, raw, Paths(tmp_path, tmp_path))


def test_a_window_box_expert_is_its_own_configuration_and_says_which_optima_are_bounded(tmp_path):
    from rwip.ocp.generate import expert_box

    plain = _spec(compose(SMALL))
    assert "window_box" not in plain.manifest()  # data made before the option keep their manifest
    # 4 s: from the whole sampling box a 1 s problem cannot settle, a 4 s one can.
    boxed_cfg = compose(SMALL + ["ocp.window_box=true", "ocp.horizon=4.0", "sampling.sets.perturbed.n=4"])
    boxed = dataclasses.replace(_spec(boxed_cfg), box=expert_box(boxed_cfg))
    assert boxed.manifest()["window_box"]["tighten"] == 0.98
    assert ShardStore.fingerprint(boxed.manifest()) != ShardStore.fingerprint(plain.manifest())
    report = generate_set(boxed, ShardStore(tmp_path / "boxed"), progress=False)
    meta = report.meta
    assert meta["boxed"].dtype == bool and meta["boxed"].any()
    steps, _ = ShardStore(tmp_path / "boxed").read()
    from rwip.criteria import is_success
    from rwip.data.trajectories import to_arrays

    _, x, _ = to_arrays(steps)
    ok = is_success(x, boxed_cfg.ocp.dt, boxed_cfg.evaluate.success)
    assert ok[meta["boxed"].to_numpy()].all()  # a bounded optimum settles by construction


def test_the_stage_resumes_from_its_work_folder_after_dvc_deleted_the_outputs(tmp_path):
    """The outputs are not `persist` (so DVC's run cache works); a killed run's shards
    are in .rwip/work/generate@<set> and the next run, after DVC has removed the
    outputs as it does before every run, solves only what is missing."""
    import shutil

    raw = compose_dict(SMALL + ["key=perturbed", "parallel.n_workers=1"])
    paths = Paths(read_root=tmp_path, write_root=tmp_path)
    work = paths.work("generate", "perturbed")
    cfg = compose(SMALL)
    spec = GenerateSpec.from_config(cfg, load_plant_params(cfg, paths), "perturbed")  # what the stage solves
    generate_set(spec, ShardStore(work), max_shards=1, progress=False)  # the killed run
    assert not (tmp_path / "data/ocp/perturbed").exists()
    gm = execute("generate", generate_stage.run, raw, paths, metrics_dir=lambda c: c.paths.ocp(c.key, write=True))
    assert gm["shards_resumed"] == 1 and gm["solved_this_run"] == 4
    out = tmp_path / "data/ocp/perturbed"
    published = _frames(out)
    assert len(published[1]) == 6 and not work.exists()  # moved, not copied; nothing left to resume
    # As `dvc repro` after a change of a downstream-only parameter never does, but a hand
    # run may: run again with the outputs in place; nothing is solved twice.
    again = execute("generate", generate_stage.run, raw, paths)
    assert again["shards_resumed"] == 3 and again["solved_this_run"] == 0
    pd.testing.assert_frame_equal(_frames(out)[1], published[1])
    shutil.rmtree(out / "steps")  # a damaged output: the next run solves it again
    shutil.rmtree(out / "meta")
    assert execute("generate", generate_stage.run, raw, paths)["solved_this_run"] == 6
