"""Sibling jobs trained ahead on the other core (rwip.training.concurrent): the same
weights as each job trained alone, only the jobs that are out of date, longest first,
and nothing but work folders touched."""

from __future__ import annotations

import shutil

import pytest
import torch

from rwip.config import compose
from rwip.config.load import compose_dict
from rwip.paths import Paths
from rwip.training import train_job
from rwip.training.concurrent import (ahead_plan, expected_cost, longest_first, longest_first_makespan,
                                      recorded_identity, train_ahead)
from rwip.training.job import job_identity

from .training_sets import write_lqr_sets

# Two jobs of different cost (the LSTM is the longer one), small enough for seconds.
TWO = [
    "plant.source=config", "tracking.enabled=false", "train.epochs=2", "train.batch_size=128",
    "train.num_threads=1", "train.device=cpu", "train.drop_final=0", "train.aggregate.rounds=0",
    "train.parallel_jobs=2", "~train.jobs.rnn_nominal", "~train.jobs.fnn_robust", "train.jobs.lstm_robust.max_epochs=null",
    "train.jobs.lstm_robust.aggregate=true",  # aggregating (train.aggregate.rounds=0 runs no round)
    "model.fnn.hidden=[32,32]", "model.lstm.hidden=16", "model.lstm.head=[16,16]",
    "train.jobs.fnn_nominal.nominal=12", "train.jobs.lstm_robust.nominal=6", "train.jobs.lstm_robust.perturbed=10",
]
JOBS = ("fnn_nominal", "lstm_robust")


@pytest.fixture(scope="module")
def cfg():
    torch.set_num_threads(1)
    return compose(TWO)


@pytest.fixture(scope="module")
def data(cfg, tmp_path_factory):
    """Synthetic clean sets (closed-loop LQR, 0.6 s) under ``<folder>/data``."""
    return write_lqr_sets(cfg, tmp_path_factory.mktemp("data")) / "data"


def project(data, folder):
    """A project root of its own holding the clean sets (what ``dvc repro`` runs in)."""
    shutil.copytree(data, folder / "data")
    return Paths.tracked(folder)


@pytest.fixture(scope="module")
def alone(cfg, data, tmp_path_factory):
    """Each job trained by itself, one after another: the reference weights."""
    paths = project(data, tmp_path_factory.mktemp("alone"))
    for name in JOBS:
        train_job(cfg, name, paths)
    return paths


def weights(paths, name):
    return torch.load(paths.model(name) / "weights.pt", map_location="cpu", weights_only=True)


def test_a_stage_trains_its_out_of_date_sibling_ahead_and_the_weights_are_those_of_each_alone(cfg, data, alone,
                                                                                              tmp_path):
    from rwip.stages._app import execute
    from rwip.stages.train import run

    paths = project(data, tmp_path)
    assert ahead_plan(cfg, "fnn_nominal", paths) == ["lstm_robust", "fnn_nominal"]  # longest first

    first = execute("train", run, compose_dict([*TWO, "key=fnn_nominal"]), paths)
    assert first["trained_ahead"] == ["lstm_robust"] and first["ahead_wall_s"] > 0
    # Ahead means work folders only: the sibling's declared outputs are its own stage's.
    assert (tmp_path / ".rwip/work/train@lstm_robust/checkpoint.pt").exists()
    assert not paths.model("lstm_robust").exists() and not paths.aggregate("lstm_robust").exists()

    # The sibling's finished work waits for its stage: not planned again meanwhile.
    assert ahead_plan(cfg, "fnn_nominal", paths) == []
    second = execute("train", run, compose_dict([*TWO, "key=lstm_robust"]), paths)
    assert second["trained_ahead"] == []  # fnn_nominal's folder records this configuration
    assert second["resumed_from_epoch"] == 2  # nothing left to train
    for name in JOBS:
        a, b = weights(alone, name), weights(paths, name)
        assert a.keys() == b.keys()
        for k in a:
            assert torch.equal(a[k], b[k]), (name, k)
        assert recorded_identity(paths, name) == recorded_identity(alone, name) == job_identity(cfg, name, paths)


def test_only_out_of_date_jobs_are_planned(cfg, data, alone):
    # Every model folder matches: nothing to do ahead, whichever stage runs.
    assert ahead_plan(cfg, "fnn_nominal", alone) == []
    # One sibling's settings change: only it is out of date.
    changed = compose([*TWO, "train.jobs.lstm_robust.nominal=5"])
    assert recorded_identity(alone, "lstm_robust") != job_identity(changed, "lstm_robust", alone)
    assert job_identity(changed, "fnn_nominal", alone) == recorded_identity(alone, "fnn_nominal")
    assert ahead_plan(changed, "fnn_nominal", alone) == ["lstm_robust"]
    # An aggregating job's model depends on its rounds and on the expert that labels them.
    rounds = compose([*TWO, "train.aggregate.rounds=1"])
    assert job_identity(rounds, "lstm_robust", alone) != recorded_identity(alone, "lstm_robust")
    assert job_identity(rounds, "fnn_nominal", alone) == recorded_identity(alone, "fnn_nominal")  # no rounds
    expert = compose([*TWO, "train.aggregate.rounds=1", "ocp.tol=1e-7"])
    assert job_identity(expert, "lstm_robust", alone) != job_identity(rounds, "lstm_robust", alone)
    # What decides only when to stop changes the finished model too.
    longer = compose([*TWO, "train.epochs=3"])
    assert ahead_plan(longer, "lstm_robust", alone) == ["lstm_robust", "fnn_nominal"]
    # A job's epoch cap is its alone: capped at the old count, fnn_nominal is up to date.
    one_longer = compose([*TWO, "train.epochs=3", "train.jobs.fnn_nominal.max_epochs=2"])
    assert ahead_plan(one_longer, "fnn_nominal", alone) == ["lstm_robust"]
    assert job_identity(one_longer, "lstm_robust", alone) == job_identity(longer, "lstm_robust", alone)
    # One at a time, or a run by hand (writing under its own folder): no plan.
    assert ahead_plan(compose([*TWO, "train.epochs=3", "train.parallel_jobs=1"]), "lstm_robust", alone) == []
    assert ahead_plan(longer, "lstm_robust", Paths(alone.read_root, alone.read_root / "hydra-run")) == []


def test_the_thesis_jobs_start_with_the_aggregating_lstm_as_the_measured_times_rank_it():
    # Measured at thesis scale (docs/training.md): lstm_robust 54.5 min for its 20 epochs
    # plus 37 min for its round, rnn_nominal 28.5 min, fnn_robust 25 min, fnn_nominal
    # 7.2 min (2026-12-18, a loaded machine). A cost of trajectories x epochs x
    # architecture alone put fnn_robust, then the longest with its round, third.
    thesis = compose([])
    order = longest_first(thesis, list(thesis.train.jobs))
    assert order[0] == "lstm_robust" and order[-1] == "fnn_nominal"
    # Each round adds its labels and its fine-tuning, and only to the aggregating job.
    no_round = compose(["train.aggregate.rounds=0"])
    two = compose(["train.aggregate.rounds=2"])
    one_round = expected_cost(thesis, "lstm_robust") - expected_cost(no_round, "lstm_robust")
    assert expected_cost(two, "lstm_robust") - expected_cost(thesis, "lstm_robust") > one_round > 0
    assert expected_cost(two, "fnn_robust") == expected_cost(no_round, "fnn_robust")
    # A round puts an FNN job ahead of every job without one, the LSTM included.
    fnn_round = compose(["train.jobs.fnn_robust.aggregate=true", "train.jobs.lstm_robust.aggregate=false"])
    assert longest_first(fnn_round, list(fnn_round.train.jobs))[:2] == ["fnn_robust", "lstm_robust"]


def test_a_sibling_whose_data_cannot_be_read_is_left_to_its_own_stage(cfg, data, tmp_path):
    paths = project(data, tmp_path)
    shutil.rmtree(tmp_path / "data/clean/perturbed")  # lstm_robust reads it, fnn_nominal does not
    assert ahead_plan(cfg, "fnn_nominal", paths) == []


def test_a_failed_training_ahead_is_reported_not_raised(cfg, data, tmp_path):
    paths = project(data, tmp_path)
    status = train_ahead(cfg, ["no_such_job"], paths, workers=2)
    assert status["no_such_job"] != 0
    assert "no_such_job" in (tmp_path / ".rwip/work/train@no_such_job/ahead.log").read_text()
    assert not (tmp_path / ".rwip/work/train@no_such_job/ahead.json").exists()


def test_the_longest_first_schedule_puts_each_job_on_the_least_loaded_process():
    assert longest_first_makespan([2.0, 3.0, 2.0], 2) == 4.0  # 3 | 2 + 2
    assert longest_first_makespan([1.0, 5.0, 1.0], 2) == 5.0  # the longest bounds it
    assert longest_first_makespan([1.0, 2.0, 3.0], 1) == 6.0  # one process: the sum


def test_a_second_writer_of_a_job_s_work_folder_stops_naming_the_first_and_touches_nothing(cfg, data, alone,
                                                                                           tmp_path):
    import json
    import socket
    import subprocess

    from rwip.errors import DataError

    paths = project(data, tmp_path)
    work = tmp_path / ".rwip/work/train@fnn_nominal"
    work.mkdir(parents=True)
    lock = work / ".writer.lock"
    holder = subprocess.Popen(["sleep", "60"])  # a live process on this host holds the folder
    try:
        lock.write_text(json.dumps({"host": socket.gethostname(), "pid": holder.pid, "since": "earlier",
                                    "fingerprint": "other"}))
        with pytest.raises(DataError, match=rf"train@fnn_nominal: another writer is at work \(process {holder.pid}"):
            train_job(cfg, "fnn_nominal", paths)
        assert sorted(p.name for p in work.iterdir()) == [".writer.lock"]  # no checkpoint written
        assert not paths.model("fnn_nominal").exists()
    finally:
        holder.kill()
        holder.wait()
    # Its holder gone, the lock is taken over, and the job trains as it would alone.
    train_job(cfg, "fnn_nominal", paths)
    assert not lock.exists()
    a, b = weights(alone, "fnn_nominal"), weights(paths, "fnn_nominal")
    assert all(torch.equal(a[k], b[k]) for k in a)
