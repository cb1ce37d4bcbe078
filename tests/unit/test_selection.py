"""Checkpoint selection: the closed-loop check scores a network as the evaluation does,
the selection picks the best checked epoch (ties: smaller margin, then lower MSE),
checks never change the weights, patience stops a run (resumed or not) at the same
epoch, and ``train.drop_final`` shortens the loss but not the checks."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from rwip.config import compose
from rwip.config.load import compose_dict
from rwip.criteria import is_success, settling_margin
from rwip.criteria import trajectory_cost
from rwip.data.windows import WindowSet, split_by_trajectory
from rwip.evaluation.rollout import RolloutSettings
from rwip.paths import Paths
from rwip.plant import Plant, simulate
from rwip.policies.base import ZeroPolicy
from rwip.training import FitSettings, build_network, fit
from rwip.training.selection import MARGIN_CAP, ClosedLoopCheck, selection_key
from rwip.training.synthetic import lqr_rollouts, write_clean_set

SMALL = ["plant.source=config", "tracking.enabled=false", "train.num_threads=1", "train.device=cpu",
         "train.drop_final=0", "model.fnn.hidden=[16,16]"]  # 0.5-0.6 s synthetic data


def fit_settings(**values) -> FitSettings:
    """The loop's settings of these tests, every value named: RMSprop at 8e-4, seed 0,
    windows (chunk 0), the lowest validation MSE selected, no patience, no progress bar.
    ``values`` gives ``epochs`` and ``batch_size`` (no value here) and overrides the rest."""
    return FitSettings(**{"optimizer": "rmsprop", "lr": 8e-4, "seed": 0, "chunk": 0, "select": "val_loss",
                          "check_every": 1, "patience": 0, "progress": False, **values})


@pytest.fixture(scope="module")
def cfg():
    torch.set_num_threads(1)
    return compose(SMALL)


@pytest.fixture(scope="module")
def data(cfg):
    x, u, _ = lqr_rollouts(cfg, 12, 0.5, seed=3)
    tr, va = split_by_trajectory(np.zeros(len(x)), 0.25, seed=0)
    return WindowSet.build(x[tr], u[tr], 1, False), WindowSet.build(x[va], u[va], 1, False)


class Scripted:
    """A stand-in check returning scripted success rates, one per call."""

    def __init__(self, scores, start=0):
        self.scores, self.calls = list(scores), start

    def __call__(self, net):
        s = self.scores[self.calls]
        self.calls += 1
        return {"val_success": s, "val_cost_ratio": 1.0 + s}


def _fit(cfg, data, epochs, check=None, ckpt=None, **kw):
    train, val = data
    net = build_network(cfg, "fnn")
    net.set_scaling(*train.feature_stats())
    res = fit(net, train, val, fit_settings(epochs=epochs, batch_size=16, **kw),
              checkpoint=ckpt, config_hash="h", check=check)
    return res, net


def _same(a, b):
    return all(torch.equal(a[k], b[k]) for k in a)


def test_check_scores_a_network_as_an_independent_rollout_would(cfg):
    """A network that outputs zero is the free response: the check's success rate and
    median J / J_ref equal those of an independent simulation of each trajectory on its
    own (perturbed) plant, over the references' own horizon."""
    x, u, p = lqr_rollouts(cfg, 8, 1.0, seed=4, perturbed=True, spread=0.3)
    assert np.ptp(p, axis=0).max() > 0  # the plants differ
    net = build_network(cfg, "fnn")
    with torch.no_grad():
        for w in net.parameters():
            w.zero_()  # i_max · tanh(0) = 0 A
    rollout_settings = RolloutSettings.from_config(cfg)
    got = ClosedLoopCheck.from_trajectories(x, u, p, rollout_settings, n_traj=0)(net)

    free = simulate(x[:, 0], ZeroPolicy(), 1.0, cfg.ocp.dt, plant=Plant(), params=p, i_max=cfg.plant.i_max,
                    wheel_speed_max=cfg.plant.wheel_speed_max, substeps=cfg.ocp.rk4_substeps)
    ok = is_success(free.x, cfg.ocp.dt, cfg.evaluate.success)
    ratio = trajectory_cost(free.x, free.u, cfg.ocp.Q, cfg.ocp.R, cfg.ocp.dt) / trajectory_cost(
        x, u, cfg.ocp.Q, cfg.ocp.R, cfg.ocp.dt)
    ratio[~np.isfinite(ratio)] = np.inf
    assert got["val_success"] == pytest.approx(ok.mean())
    margin = np.minimum(settling_margin(free.x, cfg.ocp.dt, cfg.evaluate.success), MARGIN_CAP)
    assert got["val_margin"] == pytest.approx(margin.mean(), rel=1e-12)
    assert got["val_cost_ratio"] == pytest.approx(np.median(ratio), rel=1e-9)
    # The nominal plant for everyone gives another answer: the parameters are honoured.
    nominal = ClosedLoopCheck.from_trajectories(x, u, np.repeat(np.asarray(Plant().param_matrix(1)), 8, 0),
                                                rollout_settings, n_traj=0)(net)
    assert nominal["val_cost_ratio"] != pytest.approx(got["val_cost_ratio"], rel=1e-6)
    n3 = ClosedLoopCheck.from_trajectories(x, u, p, rollout_settings, n_traj=3)
    assert n3.x0.shape == (3, 6) and np.array_equal(n3.x0, x[:3, 0])


def test_selection_keeps_the_best_checked_epoch_not_the_lowest_mse(cfg, data):
    by_loss, _ = _fit(cfg, data, 4)
    res, _ = _fit(cfg, data, 4, check=Scripted([0.2, 0.9, 0.5, 0.4]), select="closed_loop")
    assert res.best_epoch == 2 and res.best_val_success == 0.9
    assert [h["val_success"] for h in res.history] == [0.2, 0.9, 0.5, 0.4]
    # The checks read a copy: every epoch's weights, and so the losses, are unchanged.
    assert [h["val_loss"] for h in res.history] == [h["val_loss"] for h in by_loss.history]
    _, net2 = _fit(cfg, data, 2)
    assert _same(res.best_state, net2.state_dict())
    assert by_loss.best_epoch == int(np.argmin([h["val_loss"] for h in by_loss.history])) + 1
    # Equal success and margin: the lower validation MSE wins.
    tie, _ = _fit(cfg, data, 4, check=Scripted([0.7] * 4), select="closed_loop")
    assert tie.best_epoch == by_loss.best_epoch
    # Equal success: the smaller settling margin wins.
    margins = [0.9, 0.8, 0.3, 0.6]

    class WithMargin(Scripted):
        def __call__(self, net):
            out = super().__call__(net)
            out["val_margin"] = margins[self.calls - 1]
            return out

    by_margin, _ = _fit(cfg, data, 4, check=WithMargin([1.0] * 4), select="closed_loop")
    assert by_margin.best_epoch == 3


def test_checks_every_k_epochs_and_always_the_last(cfg, data):
    res, _ = _fit(cfg, data, 5, check=Scripted([0.1, 0.3, 0.2]), select="closed_loop", check_every=2)
    assert [h["epoch"] for h in res.history if "val_success" in h] == [2, 4, 5]
    assert res.best_epoch == 4
    assert selection_key({"val_loss": 0.0}, "closed_loop") < selection_key({"val_loss": 9.0, "val_success": 0.0},
                                                                           "closed_loop")


def test_patience_stops_the_run_and_a_resumed_run_stops_at_the_same_epoch(cfg, data, tmp_path):
    scores = [0.5, 0.9, 0.1, 0.1, 0.1, 0.1]
    whole, net_whole = _fit(cfg, data, 6, check=Scripted(scores), select="closed_loop", patience=2)
    assert len(whole.history) == 4 and whole.stopped_early and whole.best_epoch == 2
    ckpt = tmp_path / "checkpoint.pt"
    _fit(cfg, data, 3, check=Scripted(scores), ckpt=ckpt, select="closed_loop", patience=2)  # "killed"
    resumed, net_resumed = _fit(cfg, data, 6, check=Scripted(scores, start=3), ckpt=ckpt, select="closed_loop",
                                patience=2)
    assert len(resumed.history) == 4 and resumed.stopped_early and resumed.best_epoch == 2
    assert _same(resumed.best_state, whole.best_state) and _same(net_resumed.state_dict(), net_whole.state_dict())
    again, _ = _fit(cfg, data, 10, check=Scripted([]), ckpt=ckpt, select="closed_loop", patience=2)
    assert len(again.history) == 4 and again.stopped_early  # out of patience: nothing more to run


def test_closed_loop_selection_needs_a_check(cfg, data):
    with pytest.raises(ValueError, match="closed-loop check"):
        _fit(cfg, data, 1, select="closed_loop")


def test_stage_selects_in_closed_loop_and_records_it(cfg, tmp_path):
    """The train stage with ``train.select.by=closed_loop`` (the default): real checks of
    the validation trajectories, logged per epoch in curve.csv and in the metrics."""
    from rwip.stages._app import execute
    from rwip.stages.train import run

    root = tmp_path / "project"
    x, u, p = lqr_rollouts(cfg, 10, 0.6, seed=0)
    write_clean_set(root / "data/clean/nominal", x, u, p, cfg.ocp.dt)
    raw = compose_dict(SMALL + ["key=fnn_nominal", "train.epochs=3", "train.batch_size=64",
                                "train.jobs.fnn_nominal.nominal=10", "train.select.patience=0"])
    assert raw["train"]["select"]["by"] == "closed_loop"
    metrics = execute("train", run, raw, Paths(root, tmp_path / "out"))
    rows = list(csv.DictReader((tmp_path / "out/models/fnn_nominal/curve.csv").open()))
    success = [float(r["val_success"]) for r in rows]
    assert len(success) == 3 and all(0.0 <= s <= 1.0 for s in success)
    assert metrics["selected_by"] == "closed_loop" and not metrics["stopped_early"]
    assert metrics["best_val_success"] == max(success)
    assert metrics["best_val_success"] == success[metrics["best_epoch"] - 1]


def test_drop_final_leaves_the_end_of_every_trajectory_out_of_the_loss_not_the_checks(cfg, tmp_path, monkeypatch):
    from rwip.errors import ConfigError
    from rwip.stages._app import execute
    from rwip.stages.train import run
    from rwip.training import selection

    root = tmp_path / "project"
    x, u, p = lqr_rollouts(cfg, 10, 0.6, seed=0)  # 60 steps of 10 ms
    write_clean_set(root / "data/clean/nominal", x, u, p, cfg.ocp.dt)
    base = SMALL + ["key=fnn_nominal", "train.epochs=1", "train.jobs.fnn_nominal.nominal=10"]
    seen = []
    real = selection.ClosedLoopCheck.from_trajectories.__func__

    def spy(cls, x, *a, **k):
        seen.append(x.shape)
        return real(cls, x, *a, **k)

    monkeypatch.setattr(selection.ClosedLoopCheck, "from_trajectories", classmethod(spy))
    full = execute("train", run, compose_dict(base), Paths(root, tmp_path / "a"))
    cut = execute("train", run, compose_dict(base + ["train.drop_final=0.2"]), Paths(root, tmp_path / "b"))
    assert full["n_samples_train"] == full["n_traj_train"] * 60
    assert cut["n_samples_train"] == cut["n_traj_train"] * 40  # 0.2 s = the last 20 steps left out
    assert seen[0] == seen[1] == (full["n_traj_val"], 61, 6)  # the checks still run the whole horizon
    with pytest.raises(ConfigError, match="train.drop_final"):
        execute("train", run, compose_dict(base + ["train.drop_final=0.6"]), Paths(root, tmp_path / "c"))
