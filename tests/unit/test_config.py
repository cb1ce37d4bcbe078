"""The configuration: composition, the committed params.yaml, and clear errors."""

from __future__ import annotations

import re

import pytest
import yaml
from omegaconf import OmegaConf

from rwip.config import compose
from rwip.config.load import compose_dict
from rwip.errors import ConfigError
from rwip.paths import conf_dir, project_root


def group_options() -> list[str]:
    out = []
    for group in sorted(p for p in conf_dir().iterdir() if p.is_dir()):
        out += [f"{group.name}={f.stem}" for f in sorted(group.glob("*.yaml"))]
    return out


def _leaves(d: dict, prefix: tuple = ()):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _leaves(v, prefix + (k,))
        else:
            yield prefix + (k,), v


@pytest.mark.parametrize("override", group_options())
def test_every_config_group_option_composes_validates_and_takes_effect(override):
    group, option = override.split("=")
    compose([override])  # validates
    composed = compose_dict([override])
    path = conf_dir() / group / f"{option}.yaml"
    text = path.read_text()
    own = OmegaConf.to_container(OmegaConf.load(path)) or {}  # YAML as Hydra reads it (5.0e4 is a float)
    own.pop("defaults", None)
    # An option's own values must arrive where its package directive puts them.
    root = composed if text.startswith("# @package _global_") else composed[group]
    checked = 0
    for path, value in _leaves(own):
        if isinstance(value, str) and "${" in value:
            continue
        node = root
        for k in path:
            node = node[k]
        assert node == value, f"{override}: {'.'.join(path)} is {node!r}, the option says {value!r}"
        checked += 1
    assert checked > 0


def test_shared_values_follow_the_key_they_interpolate():
    cfg = compose(["plant.i_max=2.5", "plant.wheel_speed_max=250", "evaluate.success.theta_max=0.05"])
    assert cfg.ocp.u_max == cfg.rig.safety.i_max == 2.5
    assert cfg.ocp.phidot_max == cfg.sampling.phidot_max == 250
    assert cfg.filter.final.theta_max == 0.05
    assert compose(["ocp.dt=0.02"]).rig.period == 0.02
    # Each stays its own key: one side alone may be overridden within the limits.
    assert compose(["filter.final.window=0.3"]).evaluate.success.window == 0.5


@pytest.mark.parametrize("override, key", [
    ("rig.period=0.02", "rig.period"),            # the rig must run on the OCP grid
    ("rig.safety.i_max=3.5", "rig.safety.i_max"),  # above the drives' limit
    ("ocp.u_max=3.5", "ocp.u_max"),
])
def test_a_derived_value_overridden_against_its_source_is_refused(override, key):
    with pytest.raises(ConfigError, match=rf"^config error: {re.escape(key)}:"):
        compose([override])


def test_committed_params_yaml_is_the_composition_of_conf():
    committed = yaml.safe_load((project_root() / "params.yaml").read_text())
    assert committed == compose_dict([]), "params.yaml is stale: regenerate with `python -m rwip.config > params.yaml`"


def test_a_projects_params_yaml_composes_with_overrides_as_a_stage_run_by_hand_sees_it(tmp_path):
    """compose(config_dir=<project>, config_name="params"): what `--config-dir . --config-name
    params` gives a stage (the scripts use it): the file's values, the override applied."""
    from hydra.errors import ConfigCompositionException

    values = compose_dict(["scale=quick"])  # a params.yaml unlike the committed one
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(values, sort_keys=False))
    got = compose_dict(["evaluate.mpc.horizon=2.0"], config_dir=tmp_path, config_name="params")
    assert got["evaluate"]["mpc"]["horizon"] == 2.0
    got["evaluate"]["mpc"]["horizon"] = values["evaluate"]["mpc"]["horizon"]
    assert got == values
    with pytest.raises(ConfigCompositionException, match="evaluate.mpc.horizn"):
        compose_dict(["evaluate.mpc.horizn=2.0"], config_dir=tmp_path, config_name="params")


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
        ("rig.period=0", "rig.period"),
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


def _fields_with_defaults(model, prefix=""):
    import pydantic

    for name, field in model.model_fields.items():
        if not field.is_required():
            yield prefix + name
        for t in getattr(field.annotation, "__args__", (field.annotation,)):
            if isinstance(t, type) and issubclass(t, pydantic.BaseModel):
                yield from _fields_with_defaults(t, prefix + name + ".")


def test_the_schema_holds_no_default_so_conf_is_the_only_place_one_lives():
    from rwip.config.schema import RwipConfig

    assert list(_fields_with_defaults(RwipConfig)) == []
