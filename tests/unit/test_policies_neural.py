"""Neural policies: windows line up with training, step-by-step act() equals the
network on the whole sequence (window and stateful modes), outputs stay within the
current limit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rwip.config import compose
from rwip.data.windows import SequenceSet, WindowSet, all_windows, split_by_trajectory, step_features
from rwip.policies.base import Policy
from rwip.policies.networks import FNN, RecurrentNet, StatefulRecurrentNet, network_from_config, network_from_spec
from rwip.policies.neural import StatefulPolicy, torch_policy


def _trajectories(rng, b=3, n=25):
    scale = np.array([0.4, 0.4, 3.0, 3.0, 200.0, 200.0])
    x = np.cumsum(rng.standard_normal((b, n + 1, 6)), axis=1) * scale / np.sqrt(n)
    u = rng.uniform(-3, 3, (b, n, 2))
    return x, u


def _scaled(net, x):
    net.set_scaling(x.reshape(-1, 6).mean(0).tolist() + [0.0] * (net.n_features - 6),
                    x.reshape(-1, 6).std(0).tolist() + [1.5] * (net.n_features - 6))
    return net.eval()


def test_windows_are_aligned_and_padded_with_the_first_step(rng):
    x, u = _trajectories(rng)
    w = all_windows(x, u, window=4, with_currents=True)
    assert w.shape == (3, 25, 4, 8)
    np.testing.assert_allclose(w[:, :, -1, :6], x[:, :25], rtol=1e-6)  # newest step last
    np.testing.assert_allclose(w[:, 10, 0, :6], x[:, 7], rtol=1e-6)  # oldest = k - W + 1
    np.testing.assert_allclose(w[:, 5, -1, 6:], u[:, 4], rtol=1e-6)  # currents of the interval before
    np.testing.assert_allclose(w[:, 1, :3, :6], np.repeat(x[:, :1], 3, axis=1), rtol=1e-6)  # padding
    assert np.all(w[:, 0, :, 6:] == 0) and np.all(w[:, 2, :2, 6:] == 0)


def test_window_set_gathers_the_same_windows(rng):
    x, u = _trajectories(rng)
    ref = all_windows(x, u, 5, True).reshape(-1, 5, 8)
    ws = WindowSet.build(x, u, 5, True)
    idx = torch.tensor([0, 1, 24, 25, 49, 74, 3])
    xb, yb = ws.gather(idx)
    np.testing.assert_array_equal(xb.numpy(), ref[idx.numpy()])
    np.testing.assert_allclose(yb.numpy(), u.reshape(-1, 2)[idx.numpy()], rtol=1e-6)
    mean, std = ws.feature_stats()
    np.testing.assert_allclose(mean, step_features(x, u, True)[:, :25].reshape(-1, 8).mean(0), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("cell, with_currents", [("lstm", False), ("lstm", True), ("rnn", False)])
def test_step_by_step_act_equals_the_network_on_the_whole_sequence(rng, cell, with_currents):
    torch.manual_seed(0)
    x, _ = _trajectories(rng)
    net = _scaled(RecurrentNet(cell, 16, 2, [16, 16], 0.25, window=6, with_currents=with_currents, i_max=3.0), x)
    policy = torch_policy(net)
    assert isinstance(policy, Policy)
    policy.reset(3)
    u_steps = np.stack([policy.act(x[:, k]) for k in range(x.shape[1] - 1)], axis=1)  # (B, N, 2)
    # The whole sequence at once, windows built as in training; with currents, the
    # currents fed back are the policy's own outputs.
    windows = torch.from_numpy(all_windows(x, u_steps, 6, with_currents).reshape(-1, 6, net.n_features))
    with torch.no_grad():
        u_seq = net(windows).numpy().reshape(u_steps.shape)
    np.testing.assert_allclose(u_steps, u_seq, atol=1e-5)
    assert np.abs(u_steps).max() > 0.05  # not a trivially zero network
    # reset starts new episodes: the same states give the same first currents again
    policy.reset(3)
    np.testing.assert_allclose(policy.act(x[:, 0]), u_steps[:, 0], atol=1e-6)


def test_dropout_is_off_at_inference(rng):
    torch.manual_seed(1)
    x, _ = _trajectories(rng)
    net = _scaled(RecurrentNet("lstm", 16, 1, [16], 0.5, window=3, i_max=3.0), x)
    policy = torch_policy(net)
    policy.reset(3)
    a = policy.act(x[:, 0])
    policy.reset(3)
    np.testing.assert_array_equal(a, policy.act(x[:, 0]))


def test_outputs_saturate_at_i_max(rng):
    torch.manual_seed(2)
    net = FNN([32, 32], i_max=2.5)
    with torch.no_grad():
        net.out.weight.mul_(1e3)  # drive the output far past the limit
    policy = torch_policy(net)
    u = policy.act(rng.standard_normal((50, 6)) * 10)
    assert u.shape == (50, 2) and u.dtype == np.float64
    assert np.abs(u).max() <= 2.5 and np.abs(u).max() > 2.49


def test_spec_round_trip_rebuilds_the_same_architecture():
    net = RecurrentNet("lstm", 24, 2, [32, 16], 0.25, window=7, with_currents=True, i_max=3.0)
    twin = network_from_spec(net.spec())
    assert [p.shape for p in twin.parameters()] == [p.shape for p in net.parameters()]
    assert twin.spec() == net.spec()
    with pytest.raises(ValueError, match="kind"):
        network_from_spec({"kind": "gru"})


def test_split_never_shares_a_trajectory_and_is_seeded():
    groups = np.array(["nominal"] * 30 + ["perturbed"] * 70)
    tr, va = split_by_trajectory(groups, 0.2, seed=3)
    assert len(np.intersect1d(tr, va)) == 0
    assert sorted(np.concatenate([tr, va]).tolist()) == list(range(100))
    assert np.sum(groups[va] == "nominal") == 6 and np.sum(groups[va] == "perturbed") == 14  # per set
    tr2, va2 = split_by_trajectory(groups, 0.2, seed=3)
    assert np.array_equal(va, va2)
    assert not np.array_equal(va, split_by_trajectory(groups, 0.2, seed=4)[1])
    _, va_small = split_by_trajectory(np.array(["a", "a"]), 0.01, seed=0)
    assert len(va_small) == 1  # validation never empty


@pytest.mark.parametrize("cell, with_currents", [("lstm", False), ("lstm", True), ("rnn", False)])
def test_stateful_step_by_step_act_equals_the_full_sequence_forward(rng, cell, with_currents):
    """The issue's test for the stateful mode: one recurrent step per act() with (h, c)
    carried equals the network run over the whole sequence from t = 0, to 1e-6 A."""
    torch.manual_seed(0)
    x, _ = _trajectories(rng, n=60)
    net = _scaled(StatefulRecurrentNet(cell, 16, 2, [16, 16], 0.25, with_currents=with_currents, i_max=3.0), x)
    policy = torch_policy(net)
    assert isinstance(policy, StatefulPolicy) and isinstance(policy, Policy)
    policy.reset(3)
    u_steps = np.stack([policy.act(x[:, k]) for k in range(x.shape[1] - 1)], axis=1)  # (B, N, 2)
    # With currents the sequence's "previous currents" are the policy's own outputs.
    seq = torch.from_numpy(step_features(x, u_steps, with_currents)[:, :-1])
    with torch.no_grad():
        u_seq = net(seq).numpy()
    np.testing.assert_allclose(u_steps, u_seq, atol=1e-6, rtol=0)
    assert np.abs(u_steps).max() > 0.05  # not a trivially zero network
    assert np.abs(u_steps[:, 30] - u_steps[:, 29]).max() > 1e-4  # the state changes the output
    policy.reset(3)  # zeroes the state: the first currents again
    np.testing.assert_allclose(policy.act(x[:, 0]), u_steps[:, 0], atol=1e-6, rtol=0)
    assert all(np.abs(s).max() > 0 for s in policy.states)
    policy.reset(2)
    assert all(s.shape == (2, 2, 16) and not s.any() for s in policy.states)


def test_chunks_with_carried_state_equal_the_whole_sequence(rng):
    """Truncated-BPTT chunks see the same forward pass as the whole trajectory."""
    torch.manual_seed(3)
    x, u = _trajectories(rng, n=50)
    net = _scaled(StatefulRecurrentNet("lstm", 16, 2, [16], 0.0, with_currents=True, i_max=3.0), x)
    seq = SequenceSet.build(x, u, with_currents=True)
    assert seq.features.shape == (3, 50, 8) and len(seq) == 150
    np.testing.assert_allclose(seq.features.numpy(), step_features(x, u, True)[:, :50], rtol=1e-6)
    with torch.no_grad():
        whole = net(seq.features)
        state, parts = None, []
        for c0 in range(0, 50, 17):
            out, state = net.run(seq.features[:, c0 : c0 + 17], state)
            parts.append(out)
    np.testing.assert_allclose(torch.cat(parts, 1).numpy(), whole.numpy(), atol=1e-6, rtol=0)


def test_config_mode_picks_the_network_and_spec_round_trips():
    stateful = network_from_config(compose([]).model, "lstm", 3.0, seed=0)
    window = network_from_config(compose(["model.lstm.mode=window"]).model, "lstm", 3.0, seed=0)
    assert isinstance(stateful, StatefulRecurrentNet) and stateful.mode == "stateful"
    assert isinstance(window, RecurrentNet) and window.mode == "window" and window.window == 10
    assert isinstance(network_from_config(compose([]).model, "rnn", 3.0), StatefulRecurrentNet)
    twin = network_from_spec(stateful.spec())
    assert isinstance(twin, StatefulRecurrentNet) and twin.spec() == stateful.spec()
    old = dict(window.spec())
    del old["mode"]  # a spec written before modes existed is a window model
    assert isinstance(network_from_spec(old), RecurrentNet)
