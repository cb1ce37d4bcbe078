"""Shared fixtures: the real configuration, composed and shrunk."""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
import pytest

from rwip.config import RwipConfig, compose
from rwip.config.load import compose_dict

#: The real conf/, shrunk for tests: the CAD plant (no identify stage needed) and the quick
#: scale's counts and epochs. Every value not named here is the project's own default.
SMALL = ("plant.source=config", "scale=quick")


@pytest.fixture(scope="session")
def small_config() -> Callable[..., RwipConfig]:
    """``small_config(extra=())``: conf/ composed with :data:`SMALL`, then ``extra``, validated.

    One composition per distinct ``extra`` for the whole session (configurations are frozen).
    """
    cache: dict[tuple[str, ...], RwipConfig] = {}

    def make(extra: Sequence[str] = ()) -> RwipConfig:
        key = tuple(extra)
        if key not in cache:
            cache[key] = compose([*SMALL, *key])
        return cache[key]

    return make


@pytest.fixture(scope="session")
def small_params() -> Callable[..., dict]:
    """``small_params(extra=())``: the same composition as a plain dict (a stage's params.yaml)."""
    return lambda extra=(): compose_dict([*SMALL, *extra])


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(autouse=True)
def _isolated_tracking(tmp_path, monkeypatch):
    """Every test tracks into its own temporary MLflow store, never the project's."""
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    yield
