"""Compose ``conf/`` (as DVC does) and resolve the nominal plant it selects."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import yaml

from rwip.config.schema import RwipConfig, validate
from rwip.errors import ConfigError
from rwip.paths import Paths, conf_dir
from rwip.plant.params import PlantParams


def compose_dict(overrides: Sequence[str] = (), config_dir: Path | None = None,
                 config_name: str = "config") -> dict[str, Any]:
    """Compose ``conf/config.yaml`` with Hydra overrides into a plain dict.

    ``config_dir=<project>, config_name="params"`` composes a project's ``params.yaml``
    instead, as a stage run by hand (``--config-dir . --config-name params``) does.
    """
    from hydra import compose as hydra_compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(Path(config_dir or conf_dir()).resolve()), version_base=None):
        cfg = hydra_compose(config_name=config_name, overrides=list(overrides))
    return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]


def compose(overrides: Sequence[str] = (), config_dir: Path | None = None, config_name: str = "config") -> RwipConfig:
    """Compose and validate; what a stage sees for the same overrides."""
    return validate(compose_dict(overrides, config_dir, config_name))


def write_params(path: Path, overrides: Sequence[str] = ()) -> None:
    """Write the composed configuration as ``params.yaml`` (what ``dvc exp run`` does)."""
    data = compose_dict(overrides)
    path.write_text(yaml.safe_dump(data, sort_keys=False))


def load_plant_params(cfg: RwipConfig, paths: Paths | None = None) -> PlantParams:
    """The nominal plant selected by ``plant.source``.

    ``config`` uses ``plant.params``; ``identified`` reads the identify stage's
    ``data/identify/plant.yaml`` and fails, naming the file, if it is absent.
    """
    if cfg.plant.source == "config":
        return cfg.plant.params.to_params()
    path = (paths or Paths.tracked()).identified_plant()
    if not path.exists():
        raise ConfigError(
            "plant.source", f"'identified' needs {path} (run the identify stage, "
            "or set plant.source=config)"
        )
    data = yaml.safe_load(path.read_text())
    return PlantParams.from_mapping(data["params"] if "params" in data else data)


