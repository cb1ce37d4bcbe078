"""Fault injection on the twin: every fault -> zero current within one tick, run stopped,
log written with the reason; zero current on every exit path."""

from __future__ import annotations

import numpy as np
import pytest

from rwip.config import compose
from rwip.policies import LinearPolicy, Policy, ZeroPolicy, lqr_policy
from rwip.plant import Plant
from rwip.rig.base import StateEstimator
from rwip.data.episodes import read_episode
from rwip.rig.episode import run_episode
from rwip.rig.safety import SafeRig, guarded
from rwip.rig.twin import DigitalTwin, Faults


@pytest.fixture(scope="module")
def setup():
    cfg = compose(["plant.source=config"])
    rc = cfg.rig
    policy = lqr_policy(Plant(cfg.plant.params.to_params()), cfg.ocp.Q, cfg.ocp.R, cfg.ocp.dt, rc.safety.i_max)
    return cfg, rc, policy


def make(setup, faults=None):
    cfg, rc, _ = setup
    twin = DigitalTwin.from_config(cfg, rc, faults)
    return twin, SafeRig(twin, rc.safety), StateEstimator(rc.sensors, rc.period)


class Exploding(Policy):
    """Pushes 2 A for ``at`` ticks, then raises."""

    def __init__(self, at: int) -> None:
        self.at = at

    def reset(self, batch: int) -> None:
        self.k = 0

    def act(self, x):
        self.k += 1
        if self.k > self.at:
            raise FloatingPointError("policy diverged")
        return np.full((1, 2), 2.0)


class Interrupting(Exploding):
    def act(self, x):
        self.k += 1
        if self.k > self.at:
            raise KeyboardInterrupt
        return np.full((1, 2), 2.0)


class NanPolicy(Exploding):
    def act(self, x):
        self.k += 1
        return np.full((1, 2), np.nan if self.k > self.at else 1.0)


def assert_zero_from(twin: DigitalTwin, stop_tick: int) -> None:
    """Current written at tick k acts from k + delay: after a stop seen at tick k the drives
    carry zero on every interval from k + delay on (the interval in flight was commanded
    earlier), and the twin was stopped."""
    applied = np.array(twin.applied)
    d = twin.cfg.delay_steps
    assert np.all(applied[stop_tick + d:] == 0.0)
    assert twin.stopped and np.all(twin._written == 0)


@pytest.mark.parametrize("fault, reason", [
    (Faults(encoder_jump=(40, 1.0)), "angle_limit"),
    (Faults(nan_gyro_tick=37), "nan_sensor"),
    (Faults(late_ticks={10, 20, 30, 31, 45, 46}), "late_ticks"),
])
def test_sensor_faults_stop_with_zero_current_and_log(setup, tmp_path, fault, reason):
    twin, safe, est = make(setup, fault)
    path = tmp_path / "trial.parquet"
    with guarded(safe):
        safe.place(np.array([0.1, -0.1]), 0)
        ep = run_episode(safe, est, LinearPolicy(np.full((2, 6), -5.0), setup[1].safety.i_max), 100, {"case": reason}, path)
    expected_tick = {"angle_limit": 40, "nan_sensor": 37, "late_ticks": 45}[reason]
    assert ep.reason == reason and ep.meta["stop_tick"] == expected_tick
    assert_zero_from(twin, expected_tick)
    saved = read_episode(path)
    assert saved.reason == reason and saved.meta["case"] == reason
    assert len(saved.frame) == expected_tick + 1 and saved.frame.k.iloc[-1] == expected_tick
    assert saved.frame[["i1", "i2"]].iloc[-1].tolist() == [0.0, 0.0]
    assert np.isfinite(saved.frame.enc_theta1.iloc[-1])  # the raw reading that tripped it


def test_angle_overrange_from_the_motion(setup, tmp_path):
    """Negative damping through the wheels pumps the pendulum up to the limit: the real
    angle (not an injected reading) trips the stop."""
    twin, safe, est = make(setup)
    gain = np.zeros((2, 6))
    gain[:, 2] = [100.0, -100.0]  # both wheels push along θ̇1 (wheel axes at ±45°)
    gain[:, 3] = 100.0
    with guarded(safe):
        safe.place(np.array([0.05, 0.05]), 0)
        ep = run_episode(safe, est, LinearPolicy(gain, setup[1].safety.i_max), 1000)
    assert ep.reason == "angle_limit"
    assert np.max(np.abs(twin.state[:2])) > setup[1].safety.angle_limit
    assert_zero_from(twin, ep.meta["stop_tick"])


def test_exception_inside_policy(setup, tmp_path):
    twin, safe, est = make(setup)
    path = tmp_path / "p.parquet"
    with guarded(safe):
        safe.place(np.zeros(2), 0)
        ep = run_episode(safe, est, Exploding(at=25), 100, path=path)
    assert ep.reason == "policy_error" and "FloatingPointError: policy diverged" in ep.meta["detail"]
    assert ep.meta["stop_tick"] == 25
    assert_zero_from(twin, 25)
    assert read_episode(path).reason == "policy_error"


def test_nan_command_is_never_written(setup):
    twin, safe, est = make(setup)
    with guarded(safe):
        safe.place(np.zeros(2), 0)
        ep = run_episode(safe, est, NanPolicy(at=12), 50)
    assert ep.reason == "nan_command" and ep.meta["stop_tick"] == 12
    assert np.all(np.isfinite(np.array(twin.applied)))
    assert_zero_from(twin, 12)


def test_ctrl_c_writes_zero_and_log_then_propagates(setup, tmp_path):
    twin, safe, est = make(setup)
    path = tmp_path / "c.parquet"
    with pytest.raises(KeyboardInterrupt):
        with guarded(safe):
            safe.place(np.zeros(2), 0)
            run_episode(safe, est, Interrupting(at=30), 100, path=path)
    assert read_episode(path).reason == "interrupted"
    assert_zero_from(twin, 30)


class Exiting(Exploding):
    def act(self, x):
        self.k += 1
        if self.k > self.at:
            raise SystemExit("policy called sys.exit")
        return np.full((1, 2), 2.0)


def test_a_policy_raising_systemexit_leaves_an_aborted_log_not_a_completed_one(setup, tmp_path):
    twin, safe, est = make(setup)
    path = tmp_path / "e.parquet"
    with pytest.raises(SystemExit):
        with guarded(safe):
            safe.place(np.zeros(2), 0)
            run_episode(safe, est, Exiting(at=20), 200, path=path)
    ep = read_episode(path)
    assert ep.reason == "aborted" and not ep.completed
    assert ep.meta["stop_tick"] is not None and "SystemExit: policy called sys.exit" in ep.meta["detail"]
    assert len(ep.frame) == 20
    assert_zero_from(twin, 20)


def test_a_signal_during_the_log_write_still_leaves_the_log(setup, tmp_path, monkeypatch):
    import signal

    from rwip.data import episodes

    # Python's own Ctrl-C handler, whatever this process inherited: a shell starts a
    # background job with SIGINT ignored, and then no signal would arrive at all.
    saved = signal.signal(signal.SIGINT, signal.default_int_handler)
    twin, safe, est = make(setup)
    path = tmp_path / "s.parquet"
    real = episodes.pq.write_table

    def write_then_signal(table, where, *a, **k):
        signal.raise_signal(signal.SIGINT)  # Ctrl-C lands in the middle of the write (in this thread)
        real(table, where, *a, **k)

    monkeypatch.setattr(episodes.pq, "write_table", write_then_signal)
    with pytest.raises(KeyboardInterrupt):
        with guarded(safe):
            safe.place(np.zeros(2), 0)
            run_episode(safe, est, ZeroPolicy(), 30, path=path)
    monkeypatch.setattr(episodes.pq, "write_table", real)
    signal.signal(signal.SIGINT, saved)
    assert read_episode(path).reason == "completed"
    assert not list(tmp_path.glob(".*.tmp"))


def test_exception_outside_the_loop_still_zeroes(setup):
    twin, safe, est = make(setup)
    with pytest.raises(RuntimeError, match="boom"):
        with guarded(safe):
            safe.place(np.zeros(2), 0)
            safe.read()
            safe.write(np.array([2.5, -2.5]))
            raise RuntimeError("boom")
    assert twin.stopped and np.all(twin._written == 0)


def test_currents_clamped_at_output(setup):
    twin, safe, est = make(setup)
    with guarded(safe):
        safe.place(np.zeros(2), 0)
        safe.read()
        out = safe.write(np.array([7.0, -12.0]))
        assert out.tolist() == [3.0, -3.0] and twin._written.tolist() == [3.0, -3.0]


def test_normal_end_zeroes_and_completes(setup, tmp_path):
    twin, safe, est = make(setup)
    with guarded(safe):
        safe.place(np.array([0.05, 0.0]), 0)
        ep = run_episode(safe, est, ZeroPolicy(), 30, path=tmp_path / "z.parquet")
    assert ep.completed and ep.meta["stop_tick"] is None and len(ep.frame) == 31
    assert ep.states().shape == (31, 6) and ep.currents().shape == (30, 2)
    assert twin.stopped


class BrokenRig(DigitalTwin):
    def read(self):
        m = super().read()
        if m.tick == 15:
            raise OSError("device lost")
        return m


def test_rig_failure_zeroes_logs_and_propagates(setup, tmp_path):
    cfg, rc, _ = setup
    twin = DigitalTwin.from_config(cfg, rc)
    twin.__class__ = BrokenRig
    safe, est = SafeRig(twin, rc.safety), StateEstimator(rc.sensors, rc.period)
    with pytest.raises(OSError, match="device lost"):
        with guarded(safe):
            safe.place(np.zeros(2), 0)
            run_episode(safe, est, Exploding(at=1000), 100, path=tmp_path / "r.parquet")
    saved = read_episode(tmp_path / "r.parquet")
    assert saved.reason == "rig_error" and "device lost" in saved.meta["detail"]
    assert_zero_from(twin, 14)
