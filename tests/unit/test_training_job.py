"""A training job's resume identity is pinned (a changed hash retrains every checkpoint
from scratch), and the loop's settings come from the configuration: no code default
shadows a ``conf/`` value."""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest
import torch

from rwip.config import compose
from rwip.paths import Paths
from rwip.training import FitSettings, train_job
from rwip.training.synthetic import write_clean_set

# Every value that enters the resume identity is named here, so that the pinned hashes
# follow the code, not the defaults in conf/ (plant.i_max, 3 A, enters through the
# network's spec; the closed-loop case's rollout settings are compared as they compose).
PIN = [
    "plant.source=config", "tracking.enabled=false", "train.device=cpu", "train.num_threads=1",
    "train.optimizer=rmsprop", "train.lr=0.001", "train.epochs=1", "train.batch_size=64", "train.val_fraction=0.25",
    "train.seed=3", "train.drop_final=0", "train.select.by=val_loss", "train.select.every=1",
    "train.select.n_traj=0", "train.select.patience=0", "train.aggregate.rounds=0",
    "model.fnn.hidden=[8]", "model.fnn.activation=relu",
    "model.lstm.hidden=4", "model.lstm.layers=1", "model.lstm.head=[4]", "model.lstm.dropout=0.0",
    "model.lstm.window=3", "model.lstm.with_currents=false", "model.lstm.mode=stateful", "model.lstm.chunk=20",
    "train.jobs.fnn_nominal.nominal=8", "train.jobs.fnn_nominal.perturbed=0", "train.jobs.fnn_nominal.aggregate=false",
    "train.jobs.lstm_robust.nominal=4", "train.jobs.lstm_robust.perturbed=4",
    "train.jobs.lstm_robust.aggregate=false", "train.jobs.fnn_nominal.max_epochs=null",
    "train.jobs.lstm_robust.max_epochs=null",
]
#: A plausible plant (PARAM_COLUMNS order), written literally: the data's fingerprint
#: must not depend on the plant's defaults in code or conf.
PLANT = [1.49, 0.31, 0.19, 0.19, 0.01, 0.0, 0.0, 0.0, 12.5, 6.9, 0.0, 0.0, 0.09, 0.12, 0.000111, 9.4e-05, 0.13,
         0.000753, 0.000395, 1.81e-05, 1.5707963267948966, 9.81]
#: The data's fingerprint (rwip.training.data.ImitationSet.fingerprint) of the two jobs.
DATA_FNN, DATA_LSTM = "205443d2ad1bc1d2", "253480f1fbfd41e2"
#: The train section as the identity holds it (PIN's values; no epochs, device, threads,
#: jobs, patience or aggregate: changing those must not restart a fit).
TRAIN = {"optimizer": "rmsprop", "lr": 0.001, "batch_size": 64, "val_fraction": 0.25, "seed": 3, "drop_final": 0.0,
         "select": {"by": "val_loss", "every": 1, "n_traj": 0}}


def _write_sets(root):
    """Small clean sets of exactly representable numbers (no simulation: the same bytes,
    and so the same fingerprint, on every machine): 0.5 s trajectories decaying to rest."""
    n_steps, dt = 50, 0.01
    decay = (n_steps - np.arange(n_steps + 1)) / n_steps
    for name, n, first in (("nominal", 8, 0), ("perturbed", 4, 1000)):
        b = np.arange(n) + 1 + first % 7
        x = (b[:, None, None] / 256.0) * np.array([1.0, -1.0, 0.5, -0.5, 4.0, -4.0]) * decay[None, :, None]
        u = np.stack([-2.0 * x[:, :-1, 0], 1.5 * x[:, :-1, 1]], axis=-1)
        p = np.tile(np.array(PLANT), (n, 1))
        write_clean_set(root / "data/clean" / name, x, u, p, dt, first_id=first)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("pin")
    _write_sets(root)
    return root


def _checkpoint_hash(root, out, cfg, name):
    train_job(cfg, name, Paths(root, out))
    ckpt = torch.load(out / f".rwip/work/train@{name}/checkpoint.pt", map_location="cpu", weights_only=False)
    return ckpt["config_hash"]


@pytest.mark.parametrize("name, over, identity, pinned", [
    ("fnn_nominal", [], {
        "job": {"arch": "fnn", "nominal": 8, "perturbed": 0, "aggregate": False},
        "arch": {"kind": "fnn", "hidden": [8], "activation": "relu", "i_max": 3.0},
        "data": DATA_FNN, "train": TRAIN, "device_type": "cpu",
    }, "c038e7dd6d04"),
    ("lstm_robust", ["train.drop_final=0.1"], {
        "job": {"arch": "lstm", "nominal": 4, "perturbed": 4, "aggregate": False},
        "arch": {"kind": "lstm", "mode": "stateful", "hidden": 4, "layers": 1, "head": [4], "dropout": 0.0,
                 "with_currents": False, "i_max": 3.0},
        "data": DATA_LSTM, "train": {**TRAIN, "drop_final": 0.1}, "device_type": "cpu", "chunk": 20,
    }, "bedeec9e4b5e"),
])
def test_resume_identity_and_its_hash_are_pinned(root, tmp_path, name, over, identity, pinned):
    """The dict hashed into the first fit's checkpoint, and its hash: a change to either
    makes every existing checkpoint train from scratch. Settings that only say when to
    stop (epochs, patience) or what comes after the first fit (aggregation) stay out."""
    from rwip.tracking import params_hash
    from rwip.training.job import build_network, resume_identity
    from rwip.training.data import load_job_data

    cfg = compose(PIN + over)
    job = cfg.train.jobs[name]
    data = load_job_data({s: root / "data/clean" / s for s in ("nominal", "perturbed")},
                         {"nominal": job.nominal, "perturbed": job.perturbed})
    got = resume_identity(cfg, job, build_network(cfg, job.arch), data, torch.device("cpu"),
                          FitSettings.from_config(cfg, job), None)
    assert got == identity
    assert params_hash(identity) == pinned
    assert _checkpoint_hash(root, tmp_path, cfg, name) == pinned
    # Neither the epochs (the job's own included) nor the patience nor the aggregation rounds
    # (nor whether the job runs them) restart the first fit.
    later = compose(PIN + over + ["train.epochs=2", "train.select.patience=5", "train.aggregate.rounds=3",
                                  "train.num_threads=0", f"train.jobs.{name}.max_epochs=1"])
    switched = compose(PIN + over + [f"train.jobs.{name}.aggregate=true"])
    assert resume_identity(switched, switched.train.jobs[name], build_network(switched, job.arch), data,
                           torch.device("cpu"), FitSettings.from_config(switched, switched.train.jobs[name]),
                           None) == identity
    assert _checkpoint_hash(root, tmp_path, later, name) == pinned


def test_closed_loop_selection_adds_its_rollout_settings_to_the_identity(root, tmp_path):
    """The checks' scores are in the checkpoint's history: the identity holds the rollout
    settings they were scored with (compared as composed: they are conf's values)."""
    from rwip.evaluation.rollout import RolloutSettings
    from rwip.tracking import params_hash

    cfg = compose(PIN + ["train.select.by=closed_loop"])
    identity = {
        "job": {"arch": "lstm", "nominal": 4, "perturbed": 4, "aggregate": False},
        "arch": {"kind": "lstm", "mode": "stateful", "hidden": 4, "layers": 1, "head": [4], "dropout": 0.0,
                 "with_currents": False, "i_max": 3.0},
        "data": DATA_LSTM, "train": {**TRAIN, "select": {**TRAIN["select"], "by": "closed_loop"}},
        "device_type": "cpu", "chunk": 20, "closed_loop": repr(RolloutSettings.from_config(cfg)),
    }
    assert _checkpoint_hash(root, tmp_path, cfg, "lstm_robust") == params_hash(identity)


# ------------------------------------------------------------------ settings from conf/ only
@pytest.mark.parametrize("name, over, chunk", [
    ("fnn_nominal", [], None), ("lstm_robust", [], "lstm"), ("rnn_nominal", [], "rnn"),
    ("lstm_robust", ["model.lstm.mode=window"], None),
])
def test_fit_settings_are_the_configurations(name, over, chunk):
    # Every job's cap pinned here so that the known answer does not depend on conf's: no cap,
    # a cap above train.epochs (no effect) and one below it.
    cfg = compose(over + ["train.epochs=9", "train.jobs.fnn_nominal.max_epochs=null",
                          "train.jobs.rnn_nominal.max_epochs=20", "train.jobs.lstm_robust.max_epochs=4"])
    tc = cfg.train
    want = FitSettings(optimizer=tc.optimizer, lr=tc.lr, epochs=4 if name == "lstm_robust" else 9,
                       batch_size=tc.batch_size, seed=tc.seed,
                       chunk=getattr(cfg.model, chunk).chunk if chunk else 0, select=tc.select.by,
                       check_every=tc.select.every, patience=tc.select.patience)
    assert FitSettings.from_config(cfg, tc.jobs[name]) == want


def test_no_code_default_shadows_the_training_configuration():
    """conf/ is the only place a training default lives: what has a configuration key
    has no default in the library (the progress bar and fine-tuning's check of the
    starting network have no key)."""
    from rwip.training.aggregate import RoundSpec, label_rollouts, label_shard, run_round
    from rwip.training.selection import ClosedLoopCheck

    defaults = {f.name for f in dataclasses.fields(FitSettings) if f.default is not dataclasses.MISSING}
    assert defaults == {"progress", "check_initial"}
    empty = inspect.Parameter.empty
    assert inspect.signature(ClosedLoopCheck.from_trajectories).parameters["n_traj"].default is empty  # select.n_traj
    assert inspect.signature(run_round).parameters["overwrite"].default is empty  # shards.overwrite
    for f in (label_rollouts, label_shard):  # the expert's box follows ocp.window_box (expert_box(cfg))
        assert inspect.signature(f).parameters["box"].default is empty
    assert {f.name: f.default for f in dataclasses.fields(RoundSpec)}["expert_box"] is dataclasses.MISSING
