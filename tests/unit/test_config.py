"""The configuration: composition, the committed params.yaml, and clear errors."""

from __future__ import annotations

import re

import pytest
import yaml

from rwip.config import compose
from rwip.config.load import compose_dict
from rwip.errors import ConfigError
from rwip.paths import conf_dir, project_root


def group_options() -> list[str]:
    out = []
    for group in sorted(p for p in conf_dir().iterdir() if p.is_dir()):
        out += [f"{group.name}={f.stem}" for f in sorted(group.glob("*.yaml"))]
    return out


@pytest.mark.parametrize("override", group_options())
def test_every_config_group_option_composes_and_validates(override):
    cfg = compose([override])
    assert cfg.ocp.n_steps * cfg.ocp.dt == pytest.approx(cfg.ocp.horizon)


def test_committed_params_yaml_is_the_composition_of_conf():
    committed = yaml.safe_load((project_root() / "params.yaml").read_text())
    assert committed == compose_dict([]), "params.yaml is stale: regenerate with `python -m rwip.config > params.yaml`"


def test_quick_scale_changes_counts_only():
    thesis, quick = compose_dict([]), compose_dict(["scale=quick"])
    assert quick["sampling"]["sets"]["nominal"]["n"] < thesis["sampling"]["sets"]["nominal"]["n"]
    assert quick["ocp"] == thesis["ocp"] and quick["plant"] == thesis["plant"] and quick["model"] == thesis["model"]


@pytest.mark.parametrize(
    "override, key",
    [
        ("plant.params.m_p=-1.0", "plant.params.m_p"),
        ("ocp.horizon=4.005", "ocp.horizon"),
        ("ocp.solver=snopt_magic", "ocp.solver"),
        ("sampling.perturbation.spring_scale=[1.0,0.8]", "sampling.perturbation.spring_scale"),
        ("+ocp.horizn=4.0", "ocp.horizn"),
        ("train.lr=-0.1", "train.lr"),
        ("rig.rate_hz=0", "rig.rate_hz"),
    ],
)
def test_bad_values_stop_with_one_line_naming_the_key(override, key):
    with pytest.raises(ConfigError) as err:
        compose([override])
    message = str(err.value)
    assert "\n" not in message
    assert key in message, message


@pytest.mark.parametrize("override,key", [
    ("sampling.perturbation.mass_frac=[0,1.5]", "sampling.perturbation.mass_frac"),
    ("sampling.perturbation.spring_scale=[0.0,1.0]", "sampling.perturbation.spring_scale"),
    ("robustness.map.mass_frac=[0.0,0.9]", "robustness.map.mass_frac"),
    ("sampling.thetadot_max=50", "sampling.thetadot_max"),
    ("sampling.phidot_max=400", "sampling.phidot_max"),
])
def test_ranges_beyond_what_the_rig_and_physics_allow_are_refused(override, key):
    from rwip.errors import ConfigError

    with pytest.raises(ConfigError, match=rf"config error: {re.escape(key)}"):
        compose([override])
