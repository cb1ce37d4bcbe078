"""Bring-your-own controller: policy.json's channel order and units, and the error for a
bare model file."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from rwip.policies.exported import PolicyFileError, load_policy, save_policy
from rwip.policies.networks import FNN

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

#: The foreign model's input order: wheels first, then angles in degrees, rates in deg/s.
FOREIGN_INPUTS = ["phi2_dot", "phi1_dot", "theta2", "theta1", "theta2_dot", "theta1_dot"]
PERM = [5, 4, 1, 0, 3, 2]  # rwip index of each foreign input


class Foreign(torch.nn.Module):
    """The same FNN behind another convention: inputs in FOREIGN_INPUTS order, angles in
    degrees, pendulum rates in deg/s, wheel speeds in rpm; outputs [i2, i1] in mA."""

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net = net
        to_si = torch.tensor([2 * math.pi / 60] * 2 + [math.pi / 180] * 4)
        self.register_buffer("to_si", to_si)
        self.register_buffer("back", torch.tensor(np.argsort(PERM)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # x: (B, 1, 6) foreign
        rw = (x * self.to_si)[..., self.back]
        u = self.net(rw)
        return torch.stack([u[:, 1], u[:, 0]], dim=1) * 1000.0


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    torch.manual_seed(3)
    net = FNN([16, 16], i_max=3.0)
    net.set_scaling(np.zeros(6), np.array([0.5, 0.5, 3.0, 3.0, 150.0, 150.0]))
    root = tmp_path_factory.mktemp("byo")
    save_policy(net, root / "ours", "ours")
    foreign = root / "foreign"
    foreign.mkdir()
    with torch.no_grad():
        traced = torch.jit.trace(Foreign(net.eval()).eval(), torch.zeros(3, 1, 6))
    traced.save(str(foreign / "controller.pt"))
    return root


def test_channel_order_and_units_in_policy_json_give_the_same_controller(models, rng):
    meta = {"kind": "fnn", "window": 1, "with_currents": False, "state_order": FOREIGN_INPUTS,
            "state_units": {"theta1": "deg", "theta2": "deg", "theta1_dot": "deg/s", "theta2_dot": "deg/s",
                            "phi1_dot": "rpm", "phi2_dot": "rpm"},
            "current_order": ["i2", "i1"], "current_units": "mA"}
    (models / "foreign" / "policy.json").write_text(json.dumps(meta))
    ours = load_policy(models / "ours", backend="torch")
    theirs = load_policy(models / "foreign" / "controller.pt")
    x = rng.uniform(-1, 1, (50, 6)) * np.array([0.7, 0.7, 4, 4, 250, 250])
    ours.reset(50)
    theirs.reset(50)
    np.testing.assert_allclose(theirs.act(x), ours.act(x), atol=2e-5)


def test_a_channel_map_that_is_not_a_permutation_is_named(models):
    meta = {"kind": "fnn", "window": 1, "with_currents": False, "current_order": ["i1", "i1"]}
    (models / "foreign" / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyFileError, match='"current_order" must list each of'):
        load_policy(models / "foreign" / "controller.pt")
    meta = {"kind": "fnn", "window": 1, "with_currents": False, "state_units": {"theta1": "grad"}}
    (models / "foreign" / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyFileError, match="state_units.*theta1.*grad"):
        load_policy(models / "foreign" / "controller.pt")


def test_a_bare_model_file_says_which_fields_to_write(models, tmp_path):
    bare = tmp_path / "controller.pt"
    bare.write_bytes((models / "foreign" / "controller.pt").read_bytes())
    with pytest.raises(PolicyFileError) as err:
        load_policy(bare)
    msg = str(err.value)
    assert str(tmp_path / "policy.json") in msg
    for field in ('"kind"', '"window"', '"with_currents"', '"state_order"', '"current_order"', "docs/evaluation.md"):
        assert field in msg
