"""Export contract: TorchScript and ONNX Runtime equal PyTorch to 1e-5 for every kind;
load_policy reads a folder, a .pt and an .onnx file; bad files are named."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from rwip.policies.exported import ONNX, POLICY_JSON, TORCHSCRIPT, PolicyFileError, load_network, load_policy, save_policy
from rwip.policies.networks import FNN, RecurrentNet
from rwip.policies.neural import torch_policy

# torch 2.13 marks torch.jit deprecated; TorchScript is still part of the contract.
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

KINDS = {
    "fnn": lambda: FNN([32, 32, 32], i_max=3.0),
    "rnn": lambda: RecurrentNet("rnn", 16, 2, [16, 16], 0.0, window=4),
    "lstm": lambda: RecurrentNet("lstm", 16, 2, [16, 16], 0.25, window=5, with_currents=True),
}


@pytest.fixture(scope="module", params=sorted(KINDS))
def exported(request, tmp_path_factory):
    torch.manual_seed(7)
    net = KINDS[request.param]()
    f = net.n_features
    net.set_scaling(np.linspace(-0.2, 0.3, f), np.linspace(0.5, 80.0, f))
    folder = tmp_path_factory.mktemp(request.param)
    meta = save_policy(net, folder, f"test-{request.param}")
    return net.eval(), folder, meta


def _windows(net, n=33, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (net.in_mean + 2 * net.in_std * torch.randn(n, net.window, net.n_features, generator=g)).float()


def test_onnx_and_torchscript_equal_pytorch_on_random_inputs(exported):
    net, folder, meta = exported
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


def test_every_loader_gives_the_same_policy(exported, rng):
    net, folder, meta = exported
    states = rng.standard_normal((12, 4, 6)) * np.array([0.3, 0.3, 2, 2, 100, 100])
    ref_policy = torch_policy(KINDS[meta["kind"]]().eval())
    ref_policy.runner.module.load_state_dict(net.state_dict())
    loaded = [load_policy(folder), load_policy(folder, backend="torchscript"), load_policy(folder, backend="torch"),
              load_policy(folder / TORCHSCRIPT), load_policy(folder / ONNX)]
    outs = []
    for p in [ref_policy, *loaded]:
        p.reset(4)
        outs.append(np.stack([p.act(states[k]) for k in range(len(states))]))
    for o in outs[1:]:
        np.testing.assert_allclose(o, outs[0], atol=1e-5, rtol=0)
    assert loaded[0].name == meta["name"] and loaded[0].window == net.window
    twin = load_network(folder)
    assert all(torch.equal(a, b) for a, b in zip(twin.state_dict().values(), net.state_dict().values()))


def test_policy_json_describes_the_contract(exported):
    net, folder, meta = exported
    on_disk = json.loads((folder / POLICY_JSON).read_text())
    assert on_disk["window"] == net.window and on_disk["kind"] == net.kind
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
