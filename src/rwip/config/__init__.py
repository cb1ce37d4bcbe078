"""Configuration: the typed schema, composition of ``conf/`` and the plant it selects."""

from rwip.config.load import compose, load_plant_params
from rwip.config.schema import RwipConfig, validate

__all__ = ["RwipConfig", "validate", "compose", "load_plant_params"]
