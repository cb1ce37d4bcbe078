"""One error format: ``config error: <key>: <message>``, kept when Dask pickles it."""

import pickle

import pytest

from rwip.config import compose
from rwip.errors import ConfigError


def test_a_config_error_is_one_line_naming_the_key():
    err = ConfigError("ocp.dt", "must be > 0 (got -1)")
    assert str(err) == "config error: ocp.dt: must be > 0 (got -1)"
    assert (err.key, err.message) == ("ocp.dt", "must be > 0 (got -1)")
    assert isinstance(err, ValueError)


def test_a_config_error_survives_pickling_as_a_worker_exception_does():
    back = pickle.loads(pickle.dumps(ConfigError("parallel.scheduler", "cannot reach 'tcp://x'")))
    assert type(back) is ConfigError
    assert (back.key, str(back)) == ("parallel.scheduler", "config error: parallel.scheduler: cannot reach 'tcp://x'")


def test_validation_raises_the_same_error_with_the_key_it_names():
    with pytest.raises(ConfigError) as info:
        compose(["ocp.dt=-1"])
    assert info.value.key == "ocp.dt"
    assert str(info.value).startswith("config error: ocp.dt: ")
