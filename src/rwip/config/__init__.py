"""Configuration: the typed schema, composition of ``conf/`` and the plant it selects."""

from rwip.config.schema import ConfigError, RwipConfig, validate
from rwip.config.load import compose, load_plant_params

__all__ = ["ConfigError", "RwipConfig", "validate", "compose", "load_plant_params"]
