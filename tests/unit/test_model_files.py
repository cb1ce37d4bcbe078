"""Model files are byte-reproducible: the same weights written by two processes give the
same bytes, so DVC sees an unchanged retrain as unchanged. ``policy.pt`` included:
TorchScript's writer stores a random ``.data/serialization_id`` and orders each module's
constants by Python's (per-process seeded) string hash, which
:func:`rwip.policies.networks.canonical_torchscript` removes."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys

import pytest

WRITE = """
import sys, numpy as np, torch
from pathlib import Path
from rwip.policies.exported import save_policy
from rwip.policies.networks import FNN, StatefulRecurrentNet
from rwip.training.loop import _save
torch.manual_seed(0)
net = FNN([8, 8], i_max=3.0) if sys.argv[2] == "fnn" else StatefulRecurrentNet("lstm", 8, 2, [8], 0.0, False, i_max=3.0)
net.set_scaling(np.zeros(6), np.ones(6))
out = Path(sys.argv[1])
save_policy(net, out, "same")
_save(out / "checkpoint.pt", {"epoch": 3, "model": net.state_dict()})
"""


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.parametrize("arch", ["fnn", "lstm"])
def test_the_same_weights_written_by_two_processes_are_the_same_bytes(tmp_path, arch):
    digests = []
    # Two processes: two PIDs, two temporary file names, two string-hash seeds.
    for run, seed in (("a", "1"), ("b", "2")):
        env = {**os.environ, "PYTHONHASHSEED": seed}
        subprocess.run([sys.executable, "-c", WRITE, str(tmp_path / run), arch], check=True, timeout=300, env=env)
        digests.append({name: hashlib.sha256((tmp_path / run / name).read_bytes()).hexdigest()
                        for name in ("weights.pt", "checkpoint.pt", "policy.pt", "policy.onnx", "scaling.json")})
    assert digests[0] == digests[1]


def test_the_canonical_torchscript_loads_and_computes_what_the_network_does():
    import io

    import torch

    from rwip.policies.networks import canonical_torchscript

    torch.manual_seed(0)
    module = torch.jit.script(torch.nn.Sequential(torch.nn.Linear(6, 5), torch.nn.Tanh(), torch.nn.Linear(5, 2)))
    buf = io.BytesIO()
    torch.jit.save(module, buf)
    raw = buf.getvalue()
    canon = canonical_torchscript(raw)
    assert canon != raw and canonical_torchscript(canon) == canon  # idempotent
    x = torch.randn(4, 6)
    torch.testing.assert_close(torch.jit.load(io.BytesIO(canon))(x), module(x), rtol=0, atol=0)
