"""Model files are byte-reproducible: the same weights written by two processes give the
same bytes, so DVC sees an unchanged retrain as unchanged.

Not ``policy.pt``: TorchScript's writer stores a random ``.data/serialization_id`` and
orders each module's constants by Python's (per-process seeded) string hash."""

from __future__ import annotations

import hashlib
import subprocess
import sys

import pytest

WRITE = """
import sys, numpy as np, torch
from pathlib import Path
from rwip.policies.exported import save_policy
from rwip.policies.networks import FNN
from rwip.training.loop import _save
torch.manual_seed(0)
net = FNN([8, 8], i_max=3.0)
net.set_scaling(np.zeros(6), np.ones(6))
out = Path(sys.argv[1])
save_policy(net, out, "same")
_save(out / "checkpoint.pt", {"epoch": 3, "model": net.state_dict()})
"""


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_the_same_weights_written_by_two_processes_are_the_same_bytes(tmp_path):
    digests = []
    for run in ("a", "b"):  # two processes: two PIDs, two temporary file names
        subprocess.run([sys.executable, "-c", WRITE, str(tmp_path / run)], check=True, timeout=300)
        digests.append({name: hashlib.sha256((tmp_path / run / name).read_bytes()).hexdigest()
                        for name in ("weights.pt", "checkpoint.pt", "policy.onnx", "scaling.json")})
    assert digests[0] == digests[1]
