"""Export contract: TorchScript and ONNX Runtime equal PyTorch to 1e-5 for every kind
and mode (windows; the stateful single-step cell with its state); load_policy reads a
folder, a .pt and an .onnx file and carries the window or the state; bad files are named."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from rwip.policies.exported import ONNX, POLICY_JSON, TORCHSCRIPT, PolicyFileError, load_network, load_policy, save_policy
from rwip.policies.networks import FNN, RecurrentNet, StatefulRecurrentNet
from rwip.policies.neural import StatefulPolicy, torch_policy

# torch 2.13 marks torch.jit deprecated; TorchScript is still part of the contract.
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

KINDS = {
    "fnn": lambda: FNN([32, 32, 32], i_max=3.0),
    "rnn": lambda: RecurrentNet("rnn", 16, 2, [16, 16], 0.0, window=4, i_max=3.0),
    "lstm": lambda: RecurrentNet("lstm", 16, 2, [16, 16], 0.25, window=5, with_currents=True, i_max=3.0),
    "rnn_stateful": lambda: StatefulRecurrentNet("rnn", 16, 2, [16, 16], 0.0, i_max=3.0),
    "lstm_stateful": lambda: StatefulRecurrentNet("lstm", 16, 2, [16, 16], 0.25, with_currents=True, i_max=3.0),
}


@pytest.fixture(scope="module", params=sorted(KINDS))
def exported(request, tmp_path_factory):
    torch.manual_seed(7)
    net = KINDS[request.param]()
    f = net.n_features
    net.set_scaling(np.linspace(-0.2, 0.3, f), np.linspace(0.5, 80.0, f))
    folder = tmp_path_factory.mktemp(request.param)
    meta = save_policy(net, folder, f"test-{request.param}")
    return net.eval(), folder, {**meta, "key": request.param}


def _windows(net, n=33, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (net.in_mean + 2 * net.in_std * torch.randn(n, net.window, net.n_features, generator=g)).float()


def _step_inputs(net, n=33, seed=0):
    """Random raw steps and random states (h in (-1, 1), c unbounded), (L, n, H) each."""
    g = torch.Generator().manual_seed(seed)
    x = (net.in_mean + 2 * net.in_std * torch.randn(n, net.n_features, generator=g)).float()
    states = [torch.rand(net.layers, n, net.hidden, generator=g) * 2 - 1]
    if net.kind == "lstm":
        states.append(3 * torch.randn(net.layers, n, net.hidden, generator=g))
    return x, states


def test_onnx_and_torchscript_equal_pytorch_on_random_inputs(exported):
    net, folder, meta = exported
    if net.mode == "stateful":
        pytest.skip("stateful cell: test_stateful_cell_exports_equal_pytorch")
    x = _windows(net)
    with torch.no_grad():
        ref = net(x).numpy()
    assert np.abs(ref).max() > 0.1  # outputs are not trivially zero
    import onnxruntime as ort

    onnx_out = ort.InferenceSession(str(folder / ONNX), providers=["CPUExecutionProvider"]).run(None, {"x": x.numpy()})[0]
    ts_out = torch.jit.load(str(folder / TORCHSCRIPT))(x).detach().numpy()
    np.testing.assert_allclose(onnx_out, ref, atol=1e-5, rtol=0)
    np.testing.assert_allclose(ts_out, ref, atol=1e-5, rtol=0)
    assert meta["parity_onnx"] < 1e-5 and meta["parity_torchscript"] < 1e-5


def test_stateful_cell_exports_equal_pytorch(exported):
    """The exported single-step cell (x, h, c) -> (u, h', c') equals the eager step to
    1e-5 in ONNX Runtime and TorchScript, one step from random states and along a
    40-step sequence with the state fed back (errors must not grow through the state)."""
    net, folder, meta = exported
    if net.mode != "stateful":
        pytest.skip("window models: test_onnx_and_torchscript_equal_pytorch_on_random_inputs")
    import onnxruntime as ort

    session = ort.InferenceSession(str(folder / ONNX), providers=["CPUExecutionProvider"])
    names = ["x", *meta["state"]["names"]]
    assert [i.name for i in session.get_inputs()] == names
    assert [o.name for o in session.get_outputs()] == ["u", *(f"{k}_out" for k in meta["state"]["names"])]
    script = torch.jit.load(str(folder / TORCHSCRIPT))
    x, states = _step_inputs(net)
    with torch.no_grad():
        u, new = net.step(x, tuple(states))
        ref = [u.numpy(), *(t.numpy() for t in new)]
        ts = [t.numpy() for t in script(x, *states)]
    ox = session.run(None, dict(zip(names, [x.numpy(), *(t.numpy() for t in states)])))
    assert np.abs(ref[0]).max() > 0.1
    for got in (ox, ts):
        assert len(got) == len(ref)
        for a, b in zip(got, ref):
            np.testing.assert_allclose(a, b, atol=1e-5, rtol=0)
    assert meta["parity_onnx"] < 1e-5 and meta["parity_torchscript"] < 1e-5
    # along a sequence from the zero state, each runtime feeding back its own state
    seq = _windows(net, n=4)[:, 0]
    st_ref = net.initial_state(4)
    st_ox = [t.numpy() for t in st_ref]
    for k in range(40):
        xk = seq + 0.1 * k * net.in_std
        with torch.no_grad():
            u_ref, st_ref = net.step(xk, st_ref)
        out = session.run(None, dict(zip(names, [xk.numpy(), *st_ox])))
        st_ox = out[1:]
        np.testing.assert_allclose(out[0], u_ref.numpy(), atol=1e-5, rtol=0)


def test_every_loader_gives_the_same_policy(exported, rng):
    net, folder, meta = exported
    states = rng.standard_normal((12, 4, 6)) * np.array([0.3, 0.3, 2, 2, 100, 100])
    ref_policy = torch_policy(KINDS[meta["key"]]().eval())
    (ref_policy.runner.net if net.mode == "stateful" else ref_policy.runner.module).load_state_dict(net.state_dict())
    loaded = [load_policy(folder), load_policy(folder, backend="torchscript"), load_policy(folder, backend="torch"),
              load_policy(folder / TORCHSCRIPT), load_policy(folder / ONNX)]
    outs = []
    for p in [ref_policy, *loaded]:
        p.reset(4)
        outs.append(np.stack([p.act(states[k]) for k in range(len(states))]))
    for o in outs[1:]:
        np.testing.assert_allclose(o, outs[0], atol=1e-5, rtol=0)
    assert loaded[0].name == meta["name"] and loaded[0].window == net.window
    if net.mode == "stateful":  # every backend carries (L, B, H) states, reset zeroes them
        assert all(isinstance(p, StatefulPolicy) for p in loaded)
        for p in loaded:
            assert [s.shape for s in p.states] == [(net.layers, 4, net.hidden)] * len(net.state_names)
            p.reset(4)
            assert not any(s.any() for s in p.states)
    twin = load_network(folder)
    assert all(torch.equal(a, b) for a, b in zip(twin.state_dict().values(), net.state_dict().values()))


def test_policy_json_describes_the_contract(exported):
    net, folder, meta = exported
    on_disk = json.loads((folder / POLICY_JSON).read_text())
    assert on_disk["kind"] == net.kind and on_disk["mode"] == net.mode
    if net.mode == "stateful":
        assert on_disk["window"] is None and on_disk["input"]["shape"] == ["batch", net.n_features]
        shape = [net.layers, "batch", net.hidden]
        assert on_disk["state"]["names"] == list(net.state_names) and on_disk["state"]["shape"] == shape
        assert [i["name"] for i in on_disk["inputs"]] == ["x", *net.state_names]
        assert [o["name"] for o in on_disk["outputs_spec"]] == ["u", *(f"{k}_out" for k in net.state_names)]
    else:
        assert on_disk["window"] == net.window
        assert on_disk["input"]["shape"] == ["batch", net.window, net.n_features]
    assert len(on_disk["features"]) == net.n_features and on_disk["i_max"] == 3.0
    np.testing.assert_allclose(on_disk["scaling"]["std"], net.in_std.numpy(), rtol=1e-6)


def test_missing_or_corrupt_files_are_named(tmp_path, exported):
    _, folder, _ = exported
    with pytest.raises(PolicyFileError, match="nowhere"):
        load_policy(tmp_path / "nowhere")
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / ONNX).write_bytes((folder / ONNX).read_bytes())
    with pytest.raises(PolicyFileError, match=str(bare / POLICY_JSON)):
        load_policy(bare / ONNX)
    (bare / POLICY_JSON).write_text((folder / POLICY_JSON).read_text())
    (bare / ONNX).write_bytes(b"not an onnx model")
    with pytest.raises(PolicyFileError, match=str(bare / ONNX)):
        load_policy(bare)
    with pytest.raises(PolicyFileError, match=str(bare / TORCHSCRIPT)):
        load_policy(bare, backend="torchscript")
