"""Rig trials: the thesis's failure mode with added mass, resume, and the three stages."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import yaml

from rwip.config import compose, load_plant_params
from rwip.config.load import compose_dict
from rwip.errors import ConfigError
from rwip.paths import Paths
from rwip.plant import Plant
from rwip.policies import lqr_policy
from rwip.data.episodes import read_episode, write_episode
from rwip.rig.episode import run_episode
from rwip.rig.session import rig_session
from rwip.rig.trials import build_policy, initial_positions, run_trials, trial_success
from rwip.rig.twin import equilibrium
from rwip.stages import identify, rig_trials, sysid_record
from rwip.stages._app import execute


@pytest.fixture(scope="module")
def setup():
    cfg = compose(["plant.source=config"])
    rc = cfg.rig
    nominal = lqr_policy(Plant(cfg.plant.params.to_params()), cfg.ocp.Q, cfg.ocp.R, cfg.ocp.dt, rc.safety.i_max)
    return cfg, rc, nominal


def test_300g_with_rest_offsets_settles_off_zero(setup):
    """docs/errata.md E7: the nominal controller (LQR on the nominal plant, which knows neither
    the rest offsets nor the weights) brings the wheels to rest and so lets the pendulum
    settle where springs and gravity balance: θ = kθ0 / (k − m g l) for small angles,
    which grows with the added mass until it leaves the success band."""
    cfg, rc, nominal = setup
    crit = cfg.evaluate.success
    finals = {}
    with rig_session(cfg, rc) as (rig, est):
        for mass in (0, 300):
            rig.place(np.array([0.12, -0.1]), mass)
            ep = run_episode(rig, est, nominal, 600)
            assert ep.completed
            tail = ep.states()[-50:]
            finals[mass] = tail[:, :2].mean(axis=0)
            eq = equilibrium(rig.rig.params_with_mass(mass))
            # Settled (rates small) at the passive equilibrium of the true, loaded plant.
            np.testing.assert_allclose(finals[mass], eq, atol=4e-3)
            assert np.abs(tail[:, 2:4].mean(axis=0)).max() < 0.02
            if mass == 300:
                assert abs(finals[mass][1]) > crit.theta_max
                assert not trial_success(ep.states(), rc.period, crit)
    assert abs(finals[0][1]) < crit.theta_max
    assert abs(finals[300][1]) > abs(finals[0][1]) + 0.01


def test_trial_success_known_answers(setup):
    cfg, rc, _ = setup
    crit = cfg.evaluate.success
    x = np.zeros((401, 6))
    x[:300, 0] = 0.2
    assert trial_success(x, 0.01, crit)
    x[-51, 1] = crit.theta_max * 1.01   # inside the final 0.5 s window (51 samples)
    assert not trial_success(x, 0.01, crit)
    x[-51, 1] = 0.0
    x[-52, 1] = 0.5                      # just before the window
    assert trial_success(x, 0.01, crit)
    x[-10, 3] = crit.thetadot_max * 1.01
    assert not trial_success(x, 0.01, crit)
    x[-10, 3] = 0.0
    assert not trial_success(x, 0.01, crit, completed=False)


def test_run_trials_resumes_and_redoes_interrupted(setup, tmp_path):
    cfg, rc, nominal = setup
    positions = initial_positions(2, rc.trials.theta_max, rc.trials.seed)
    pols = {"lqr": (nominal, "fp-lqr")}

    def go():
        with rig_session(cfg, rc) as (rig, est):
            return run_trials(rig, est, pols, [0, 100], positions, 1.0, tmp_path, cfg.evaluate.success,
                              cfg.ocp.Q, cfg.ocp.R, "rig-fp")

    first = go()
    assert len(first) == 4 and set(first.mass_g) == {0, 100} and first.completed.all()
    logs = sorted((tmp_path / "logs" / "lqr").glob("*.parquet"))
    stamps = {p.name: p.stat().st_mtime_ns for p in logs}
    # An interrupted trial is not finished: rewrite one log as 'interrupted'.
    ep = read_episode(logs[1])
    ep.meta["reason"] = "interrupted"
    write_episode(ep, logs[1])
    stamps[logs[1].name] = logs[1].stat().st_mtime_ns
    logs[2].unlink()
    again = go()
    pd.testing.assert_frame_equal(first, again)  # same noise per trial: same results
    for p in logs:
        changed = p.stat().st_mtime_ns != stamps.get(p.name)
        assert changed == (p in (logs[1], logs[2])), p.name


def test_missing_model_names_the_key(setup, tmp_path):
    cfg, _, _ = setup
    with pytest.raises(ConfigError, match=r"^config error: rig.trials.policies: model 'fnn_nominal' not found"):
        build_policy("fnn_nominal", cfg, Paths.tracked(tmp_path), cfg.plant.params.to_params())


def test_stages_end_to_end_on_the_twin(tmp_path):
    raw = compose_dict([
        "scale=quick", "tracking.enabled=false", "rig.trials.policies=[lqr,free]", "rig.trials.masses_g=[0,300]",
        "rig.trials.n_positions=2", "rig.trials.duration=2.0", "evaluate.roles.nominal_nn=lqr",
        "rig.sysid.duration=2.5", "rig.sysid.spindown_time=5.0",
    ])
    paths = Paths.tracked(tmp_path)
    for mod, folder in ((sysid_record, paths.sysid_record), (identify, paths.identify), (rig_trials, paths.rig_trials)):
        metrics = execute(mod.STAGE, mod.run, raw, paths, metrics_dir=lambda ctx, f=folder: f(write=True))
        assert json.loads((folder() / "metrics.json").read_text())["wall_time_s"] == metrics["wall_time_s"]
    # identify -> the nominal plant every downstream stage loads.
    doc = yaml.safe_load(paths.identified_plant().read_text())
    cfg = compose(["scale=quick"])
    plant = load_plant_params(cfg, paths)
    truth = cfg.rig.twin.truth
    assert plant.k1 == doc["params"]["k1"] == pytest.approx(truth.k1, rel=0.02)
    assert plant.b_w2 == pytest.approx(truth.b_w2, rel=0.05)
    assert doc["nuisance"]["theta2_0"] == pytest.approx(truth.theta2_0, abs=1e-3)
    t41 = pd.read_csv(paths.identify() / "table_4_1.csv")
    assert {"identified", "truth", "thesis"} <= set(t41.columns) and len(t41) == 13
    assert (paths.identify() / "fig_4_2.png").stat().st_size > 10_000
    # rig_trials -> Tables 4.5, 4.6 and the figures.
    out = paths.rig_trials()
    t45 = pd.read_csv(out / "table_4_5.csv")
    assert len(t45) == 4 and t45.n.eq(2).all()
    assert t45.set_index(["policy", "mass_g"]).loc[("lqr", 0), "thesis_successes"] == 10
    t46 = pd.read_csv(out / "table_4_6.csv")
    assert (t46.mean_cost > 0).all()
    lqr_cost = t46.set_index(["policy", "mass_g"]).mean_cost
    assert lqr_cost[("lqr", 0)] < lqr_cost[("free", 0)]  # control beats the free response
    names = sorted(p.name for p in (out / "figures").glob("fig_*.png"))
    assert "fig_4_10_lqr_0g.png" in names and "fig_4_13_lqr_300g.png" in names
    assert "fig_trials_free_300g.png" in names
    assert len(list((out / "logs").rglob("*.parquet"))) == 8


def test_trained_model_folder_runs_on_the_rig(setup, tmp_path):
    """A model folder in the export contract (here an untrained LSTM) loads through
    load_policy and runs the rig loop; its fingerprint follows the files."""
    from rwip.policies.exported import save_policy
    from rwip.policies.networks import network_from_config

    cfg, rc, _ = setup
    net = network_from_config(cfg.model, "lstm", cfg.plant.i_max, seed=0)
    paths = Paths.tracked(tmp_path)
    save_policy(net, paths.model("lstm_robust", write=True), "lstm_robust")
    policy, fp = build_policy("lstm_robust", cfg, paths, cfg.plant.params.to_params())
    assert fp.startswith("lstm_robust:")
    with rig_session(cfg, rc) as (rig, est):
        rig.place(np.array([0.05, -0.05]), 100)
        ep = run_episode(rig, est, policy, 60)
    assert ep.completed
    u = ep.currents()
    assert np.all(np.abs(u) <= rc.safety.i_max) and np.abs(u).max() > 0
    (paths.model("lstm_robust") / "retrained.txt").write_text("new weights")  # the folder changed
    assert build_policy("lstm_robust", cfg, paths, cfg.plant.params.to_params())[1] != fp
