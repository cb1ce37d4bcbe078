"""Identification recovers the twin's hidden truth from its noisy records (thesis §4.1)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from rwip.config import compose
from rwip.data.episodes import EpisodeLog, read_episode
from rwip.rig.recording import record_all
from rwip.rig.session import rig_session
from rwip.sysid.fit import FREE_RECORDS, SPIN_RECORDS, fit_spindown, identify
from rwip.sysid.tables import table_4_1

TRUTH_B = {  # a second, quite different rig, with coarser encoders and noisier gyros
    "rig.twin.truth.k1": 11.4, "rig.twin.truth.k2": 7.5, "rig.twin.truth.b1": 0.115,
    "rig.twin.truth.b2": 0.092, "rig.twin.truth.b_w1": 0.75e-4, "rig.twin.truth.b_w2": 1.45e-4,
    "rig.twin.truth.theta1_0": -0.009, "rig.twin.truth.theta2_0": 0.006,
    "rig.sensors.encoder_ppr": 512, "rig.twin.gyro_noise": 0.05, "rig.twin.seed": 99,
}


def record(overrides, folder):
    cfg = compose(["plant.source=config", *overrides])
    rc = cfg.rig
    with rig_session(cfg, rc) as (rig, est):
        recs = record_all(rig, est, rc.sysid, folder, {"fingerprint": "test"})
        truth = rig.rig.truth
    return cfg, rc, recs, truth


@pytest.mark.parametrize("overrides", [[], [f"{k}={v}" for k, v in TRUTH_B.items()]], ids=["conf_truth", "truth_B"])
def test_identification_recovers_hidden_truth(overrides, tmp_path):
    cfg, rc, recs, truth = record(overrides, tmp_path)
    cad = cfg.plant.params.to_params()
    # The truth is far enough from the CAD guess that returning the guess would fail.
    for k in ("k1", "k2", "b1", "b2", "b_w1", "b_w2"):
        assert abs(getattr(truth, k) / getattr(cad, k) - 1) > 0.03, k
    ident = identify(recs, cad, rc.sysid.spindown_min_speed)
    got = ident.identified()
    for k in ("k1", "k2", "b1", "b2"):
        assert got[k] == pytest.approx(getattr(truth, k), rel=0.02), k
    for k in ("b_w1", "b_w2"):
        assert got[k] == pytest.approx(getattr(truth, k), rel=0.05), k
    for k in ("theta1_0", "theta2_0"):
        assert got[k] == pytest.approx(getattr(truth, k), abs=1e-3), k
    # The nominal plant: fitted values plus CAD for everything else (offsets included).
    p = ident.params
    assert (p.k1, p.b_w2) == (got["k1"], got["b_w2"])
    assert (p.m_p, p.l_p, p.I_p, p.K, p.theta1_0) == (cad.m_p, cad.l_p, cad.I_p, cad.K, cad.theta1_0)
    # Fig 4-2's simulated curve follows the record to within a few encoder counts.
    assert ident.free.rms < 2 * 2 * np.pi / (4 * rc.sensors.encoder_ppr)


@pytest.fixture(scope="module")
def conf_records(tmp_path_factory):
    folder = tmp_path_factory.mktemp("records")
    return (folder, *record([], folder))


def test_table_4_1_columns(conf_records):
    tmp_path, cfg, rc, recs, truth = conf_records
    ident = identify(recs, cfg.plant.params.to_params(), rc.sysid.spindown_min_speed)
    tab = table_4_1(ident, {**truth.to_dict(), "I_xx": truth.inertia[0, 0]}).set_index("key")
    assert list(tab.columns) == ["parameter", "symbol", "unit", "identified", "stderr", "truth", "thesis",
                                 "rel_error_vs_truth", "source"]
    assert tab.loc["k1", "source"] == "fit" and tab.loc["m_p", "source"] == "CAD"
    assert tab.loc["k1", "thesis"] == 12.5 and tab.loc["I_w", "thesis"] == 0.753e-4  # as printed
    assert tab.loc["k1", "truth"] == truth.k1
    assert abs(tab.loc["b1", "rel_error_vs_truth"]) < 0.02
    assert np.isnan(table_4_1(ident, None).set_index("key").loc["k1", "truth"])
    # Records persist and read back identically.
    again = read_episode(tmp_path / "free_theta1.parquet")
    pd.testing.assert_frame_equal(again.frame, recs["free_theta1"].frame)


def test_spindown_fit_on_an_exact_exponential():
    dt, inertia, b = 0.01, 7.71e-4, 1.3e-4
    t = np.arange(1201) * dt
    pulse = 50
    w = np.where(t < pulse * dt, 0.0, 90.0 * np.exp(-(b / inertia) * (t - pulse * dt)))
    phi = np.concatenate([[0.0], np.cumsum(w[:-1] * dt)])
    i1 = np.r_[np.full(pulse, 1.0), np.zeros(len(t) - pulse)]
    frame = pd.DataFrame({"i1": i1, "i2": 0.0, "enc_phi1": phi, "enc_phi2": 0.0})
    fit = fit_spindown(EpisodeLog(frame, {"period": dt, "record": "synthetic"}), 0, inertia, 0.0)
    assert fit.b_w == pytest.approx(b, rel=1e-6)
    assert fit.rms < 1e-9


def test_identify_rejects_bad_records(conf_records):
    _, cfg, rc, recs, _ = conf_records
    cad = cfg.plant.params.to_params()
    with pytest.raises(ValueError, match="missing identification record.*spindown_w2"):
        identify({k: v for k, v in recs.items() if k != "spindown_w2"}, cad, 0.0)
    driven = dataclasses.replace(recs["free_theta1"], frame=recs["spindown_w1"].frame, meta=recs["free_theta1"].meta)
    with pytest.raises(ValueError, match="not a free response"):
        identify({**recs, "free_theta1": driven}, cad, 0.0)


def test_resume_keeps_finished_records(tmp_path):
    cfg, rc, recs, _ = record([], tmp_path)
    stamp = {n: (tmp_path / f"{n}.parquet").stat().st_mtime_ns for n in (*FREE_RECORDS, *SPIN_RECORDS)}
    (tmp_path / "spindown_w2.parquet").unlink()
    record([], tmp_path)
    for n in (*FREE_RECORDS, "spindown_w1"):
        assert (tmp_path / f"{n}.parquet").stat().st_mtime_ns == stamp[n]
    assert (tmp_path / "spindown_w2.parquet").exists()
