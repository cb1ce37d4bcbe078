"""Training: learns an LQR law, seeded and deterministic, resumes exactly, names bad
data files, and the stage writes the whole model folder."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from rwip.config import compose
from rwip.config.load import compose_dict
from rwip.data.trajectories import read_parquet, write_parquet
from rwip.data.windows import SequenceSet, WindowSet, split_by_trajectory
from rwip.errors import ConfigError, DataError
from rwip.paths import Paths
from rwip.policies.exported import load_policy
from rwip.training import FitSettings, build_network, evaluate_loss, fit, train_job
from rwip.training.data import TRAIN_META, TRAIN_STEPS, load_job_data
from rwip.training.synthetic import lqr_rollouts

from .training_sets import write_lqr_sets

SHRINK = [
    "plant.source=config", "tracking.enabled=false", "train.epochs=2", "train.batch_size=128",
    "train.num_threads=1", "train.device=cpu", "train.drop_final=0", "train.aggregate.rounds=0",
    "train.parallel_jobs=1", "model.fnn.hidden=[32,32]", "model.rnn.hidden=16", "model.rnn.head=[16]",
    "model.lstm.hidden=16", "model.lstm.head=[16,16]", "model.lstm.window=4",
    "train.jobs.fnn_nominal.nominal=12", "train.jobs.rnn_nominal.nominal=12",
    "train.jobs.lstm_robust.nominal=6", "train.jobs.lstm_robust.perturbed=10",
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
    return compose(SHRINK)


@pytest.fixture(scope="module")
def root(cfg, tmp_path_factory):
    """A project root holding synthetic clean sets (closed-loop LQR, 0.6 s)."""
    return write_lqr_sets(cfg, tmp_path_factory.mktemp("project"))


def _lqr_data(cfg, net, n=40, seed=5):
    """Train/validation data for ``net``: windows, or whole trajectories for a stateful net."""
    x, u, _ = lqr_rollouts(cfg, n, 1.0, seed=seed)
    tr, va = split_by_trajectory(np.zeros(n), 0.2, seed=0)
    if net.mode == "stateful":
        return SequenceSet.build(x[tr], u[tr], net.with_currents), SequenceSet.build(x[va], u[va], net.with_currents)
    return (WindowSet.build(x[tr], u[tr], net.window, net.with_currents),
            WindowSet.build(x[va], u[va], net.window, net.with_currents))


@pytest.mark.parametrize("arch, epochs, mode, chunk", [("fnn", 25, None, 0), ("fnn", 25, "fnn_window", 0),
                                                        ("lstm", 8, "window", 0), ("lstm", 8, "stateful", 25)])
def test_networks_learn_an_lqr_law(cfg, arch, epochs, mode, chunk):
    fnn_window = mode == "fnn_window"  # the FNN on 3 steps and their currents, flattened
    mode = "window" if fnn_window else mode
    over = ["model.lstm.hidden=32", "model.lstm.head=[32,32]", "model.lstm.window=3", "model.lstm.dropout=0.0",
            "model.fnn.hidden=[64,64,64]", *([f"model.lstm.mode={mode}"] if mode and arch == "lstm" else []),
            *(["model.fnn.window=3", "model.fnn.with_currents=true"] if fnn_window else [])]
    c = compose(SHRINK + over)
    net = build_network(c, arch)
    assert net.mode == (mode or "window") and net.window == (3 if mode == "window" else 1)
    train, val = _lqr_data(c, net)
    net.set_scaling(*train.feature_stats())
    result = fit(net, train, val, fit_settings(lr=3e-3, epochs=epochs, batch_size=64, chunk=chunk))
    assert result.initial_val_loss > 0.5  # the LQR currents are large (A²)
    assert result.best_val_loss < 0.1 * result.initial_val_loss
    net.load_state_dict(result.best_state)
    assert evaluate_loss(net, val) == pytest.approx(result.best_val_loss, rel=1e-6)


@pytest.mark.parametrize("mode", ["window", "stateful"])
def test_same_seed_same_weights_and_resume_continues_exactly(cfg, tmp_path, mode):
    over = [f"model.lstm.mode={mode}"]
    train, val = _lqr_data(cfg, build_network(compose(SHRINK + over), "lstm"), n=10)

    def run(epochs, seed=0, ckpt=None):
        c = compose(SHRINK + over + [f"train.seed={seed}"])
        net = build_network(c, "lstm")
        net.set_scaling(*train.feature_stats())
        # stateful: 2 trajectories × 4 chunks of 30 steps per batch (state carried across chunks)
        fit(net, train, val, fit_settings(epochs=epochs, batch_size=64, seed=seed, chunk=30),
            checkpoint=ckpt, config_hash="h")
        return net.state_dict()

    a, b = run(3), run(3)
    assert all(torch.equal(a[k], b[k]) for k in a)
    other = run(3, seed=1)
    assert not torch.equal(a["out.weight"], other["out.weight"])
    ckpt = tmp_path / "checkpoint.pt"
    run(1, ckpt=ckpt)  # "killed" after epoch 1
    resumed = run(3, ckpt=ckpt)  # continues with epochs 2 and 3
    assert all(torch.equal(a[k], resumed[k]) for k in a)


def test_sequence_batches_keep_about_batch_size_samples_per_step(cfg):
    from rwip.training.loop import sequence_plan

    x, u, _ = lqr_rollouts(cfg, 3, 4.0, seed=0)
    seq = SequenceSet.build(x, u, False)
    assert seq.n_steps == 400 and len(seq) == 1200
    assert sequence_plan(seq, fit_settings(epochs=1, batch_size=2048, chunk=100)) == (20, 100, 4)
    assert sequence_plan(seq, fit_settings(epochs=1, batch_size=2048, chunk=0)) == (5, 400, 1)  # whole trajectories
    assert sequence_plan(seq, fit_settings(epochs=1, batch_size=64, chunk=150)) == (1, 150, 3)  # last chunk shorter
    window_net = build_network(compose(SHRINK + ["model.lstm.mode=window"]), "lstm")
    with pytest.raises(TypeError, match="window-mode network trains on WindowSet"):
        fit(window_net, seq, seq, fit_settings(epochs=1, batch_size=2048))


def test_job_reads_the_first_trajectories_of_each_set(cfg, root, caplog):
    data = load_job_data({s: root / "data/clean" / s for s in ("nominal", "perturbed")},
                         {"nominal": 5, "perturbed": 3})
    assert data.traj_id.tolist() == [0, 1, 2, 3, 4, 1000, 1001, 1002]
    assert data.source.tolist() == ["nominal"] * 5 + ["perturbed"] * 3
    assert data.x.shape == (8, 61, 6) and data.u.shape == (8, 60, 2)
    with caplog.at_level("WARNING", logger="rwip.training.data"):
        more = load_job_data({"nominal": root / "data/clean/nominal"}, {"nominal": 50})
    assert len(more) == 14 and "fewer than the 50" in caplog.text


@pytest.mark.parametrize("damage", ["missing", "corrupt", "column", "nan"])
def test_bad_data_file_stops_training_naming_the_file(cfg, root, tmp_path, damage):
    bad = tmp_path / "data/clean/nominal"
    bad.mkdir(parents=True)
    steps = read_parquet(root / "data/clean/nominal" / TRAIN_STEPS)
    write_parquet(read_parquet(root / "data/clean/nominal" / TRAIN_META), bad / TRAIN_META)
    target = bad / TRAIN_STEPS
    if damage == "corrupt":
        target.write_bytes(b"PAR1 this is not parquet")
    elif damage == "column":
        write_parquet(steps.drop(columns=["theta2_dot"]), target)
    elif damage == "nan":
        steps.loc[5, "phi1_dot"] = np.nan
        write_parquet(steps, target)
    with pytest.raises(DataError, match=str(target)) as err:
        train_job(cfg, "fnn_nominal", Paths(tmp_path, tmp_path / "out"))
    if damage in ("column", "nan"):
        assert ("theta2_dot" if damage == "column" else "phi1_dot") in str(err.value)


def test_stage_writes_the_model_folder_and_resumes(cfg, root, tmp_path):
    from rwip.stages._app import execute
    from rwip.stages.train import run

    raw = compose_dict(SHRINK + ["key=lstm_robust"])
    paths = Paths(root, tmp_path)
    metrics = execute("train", run, raw, paths, metrics_dir=lambda ctx: ctx.paths.model(ctx.key, write=True))
    out = tmp_path / "models" / "lstm_robust"
    for f in ("weights.pt", "policy.pt", "policy.onnx", "policy.json", "scaling.json", "config.yaml",
              "curve.csv", "metrics.json"):
        assert (out / f).exists(), f
    # The resume state is not a DVC output (rwip.staging): it sits in the work folder.
    assert not (out / "checkpoint.pt").exists()
    assert (tmp_path / ".rwip/work/train@lstm_robust/checkpoint.pt").exists()
    assert metrics["n_traj_nominal"] == 6 and metrics["n_traj_perturbed"] == 10
    assert metrics["n_traj_train"] + metrics["n_traj_val"] == 16 and metrics["epochs"] == 2
    rows = list(csv.DictReader((out / "curve.csv").open()))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert json.loads((out / "metrics.json").read_text())["best_val_loss"] == pytest.approx(metrics["best_val_loss"])
    assert metrics["mode"] == "stateful"  # the default for lstm_robust
    meta = json.loads((out / "policy.json").read_text())
    assert meta["mode"] == "stateful" and meta["state"]["names"] == ["h", "c"]
    assert max(metrics["parity_onnx"], metrics["parity_torchscript"]) < 1e-5
    policy = load_policy(out)
    policy.reset(2)
    assert policy.act(np.zeros((2, 6))).shape == (2, 2)
    assert [s.shape for s in policy.states] == [(2, 2, 16)] * 2  # (L, B, H) carried
    again = execute("train", run, raw, paths)  # finished work is kept, not redone
    assert again["resumed_from_epoch"] == 2 and again["best_val_loss"] == metrics["best_val_loss"]


def test_unknown_job_key_is_a_config_error(cfg, root, tmp_path):
    from rwip.stages._app import execute
    from rwip.stages.train import run

    with pytest.raises(ConfigError, match="key"):
        execute("train", run, compose_dict(SHRINK + ["key=gru_nominal"]), Paths(root, tmp_path))


def test_quick_scale_trains_fewer_trajectories():
    thesis, quick = compose([]), compose(["scale=quick"])
    for name, job in quick.train.jobs.items():
        assert job.arch == thesis.train.jobs[name].arch
        assert job.nominal + job.perturbed < thesis.train.jobs[name].nominal + thesis.train.jobs[name].perturbed
    assert thesis.train.epochs == 100 and thesis.train.lr == pytest.approx(8e-4) and thesis.train.optimizer == "rmsprop"


def test_stage_logs_epochs_and_registers_the_model_in_mlflow(root, tmp_path, monkeypatch):
    import mlflow
    from mlflow.tracking import MlflowClient

    from rwip.stages._app import execute
    from rwip.stages.train import run

    raw = compose_dict([o for o in SHRINK if not o.startswith("tracking.")] + ["key=fnn_nominal"])
    monkeypatch.chdir(tmp_path)  # MLflow's default artifact root is ./mlruns
    # MLflow infers pip requirements in a subprocess (~15 s); not what is tested here.
    monkeypatch.setattr(mlflow.models, "infer_pip_requirements", lambda *a, **k: ["torch", "mlflow"])
    execute("train", run, raw, Paths(root, tmp_path))
    client = MlflowClient(mlflow.get_tracking_uri())
    (run_info,) = client.search_runs([client.get_experiment_by_name(raw["tracking"]["experiment"]).experiment_id])
    assert run_info.data.tags["rwip.stage"] == "train" and run_info.data.tags["rwip.key"] == "fnn_nominal"
    history = client.get_metric_history(run_info.info.run_id, "val_loss")
    assert sorted(m.step for m in history) == [1, 2]
    versions = client.search_model_versions("name='rwip-fnn_nominal'")
    assert len(versions) == 1 and versions[0].run_id == run_info.info.run_id
    assert run_info.data.tags["rwip.run_kind"] == "by_hand" and versions[0].tags["rwip.run_kind"] == "by_hand"
    # Only a pipeline run (writing the tracked folders) moves @pipeline; a later hand run
    # registers a newer version but leaves the alias where the pipeline put it.
    import shutil

    project = tmp_path / "project"
    shutil.copytree(root / "data", project / "data")
    monkeypatch.setenv("DVC_EXP_NAME", "lean-pump")
    execute("train", run, raw, Paths.tracked(project))
    served = client.get_model_version_by_alias("rwip-fnn_nominal", "pipeline")
    assert int(served.version) == 2 and served.tags["rwip.run_kind"] == "pipeline"
    assert client.get_run(served.run_id).data.tags["rwip.dvc_exp"] == "lean-pump"
    monkeypatch.delenv("DVC_EXP_NAME")
    execute("train", run, raw, Paths(root, tmp_path / "again"))
    assert len(client.search_model_versions("name='rwip-fnn_nominal'")) == 3
    assert int(client.get_model_version_by_alias("rwip-fnn_nominal", "pipeline").version) == 2


@pytest.mark.slow
def test_trained_fnn_stabilises_the_plant_like_the_lqr_it_imitates(tmp_path):
    """Closed loop through the exported ONNX model: from held-out initial states the
    imitation keeps the pendulum up and ends near upright, as the LQR does."""
    from rwip.plant import Plant, simulate

    c = compose(SHRINK + ["model.fnn.hidden=[128,128,128]"])
    x, u, _ = lqr_rollouts(c, 300, 2.0, seed=11, spread=0.4)
    tr, va = split_by_trajectory(np.zeros(len(x)), 0.1, seed=0)
    net = build_network(c, "fnn")
    train = WindowSet.build(x[tr], u[tr], 1, False)
    net.set_scaling(*train.feature_stats())
    result = fit(net, train, WindowSet.build(x[va], u[va], 1, False),
                 fit_settings(lr=8e-4, epochs=30, batch_size=256))
    net.load_state_dict(result.best_state)
    from rwip.policies.exported import save_policy

    save_policy(net, tmp_path / "fnn", "fnn")
    x0 = lqr_rollouts(c, 20, 0.01, seed=99, spread=0.3)[0][:, 0]
    plant = Plant(c.plant.params.to_params())
    res = simulate(x0, load_policy(tmp_path / "fnn"), 2.0, c.ocp.dt, plant=plant, i_max=c.plant.i_max,
                   wheel_speed_max=c.plant.wheel_speed_max)
    assert np.all(np.abs(res.x[:, :, :2]) < 0.6)  # never falls
    assert np.abs(res.x[:, -20:, :2]).max() < 0.05  # settles near upright (rad)
