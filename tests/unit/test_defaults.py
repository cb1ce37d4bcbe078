"""conf/ is the only place a default lives: where a library keeps a default for
convenience (tests, notebooks, a controller loaded outside the pipeline), it is pinned
here to the composed default configuration, so the two cannot drift apart."""

from __future__ import annotations

import dataclasses
import inspect

import pytest

from rwip.config import compose


@pytest.fixture(scope="module")
def cfg():
    return compose([])


def _default(fn, name):
    return inspect.signature(fn).parameters[name].default


def test_the_nominal_plant_of_plant_params_is_conf_plant_params(cfg):
    from rwip.plant import PlantParams

    assert PlantParams() == cfg.plant.params.to_params()
    assert {f.name for f in dataclasses.fields(PlantParams)} <= set(cfg.plant.params.model_dump())


def test_network_defaults_are_the_model_sections(cfg):
    from rwip.policies.networks import FNN, RecurrentNet, StatefulRecurrentNet

    assert _default(FNN.__init__, "activation") == cfg.model.fnn.activation
    assert _default(RecurrentNet.__init__, "with_currents") == cfg.model.lstm.with_currents == cfg.model.rnn.with_currents
    assert _default(StatefulRecurrentNet.__init__, "with_currents") == cfg.model.lstm.with_currents


def test_rollout_and_runtime_defaults_are_the_evaluation_and_ocp_sections(cfg):
    from rwip.plant.simulate import simulate
    from rwip.policies.mpc import MpcPolicy
    from rwip.policies.neural import OnnxRunner, OnnxStepRunner

    assert _default(simulate, "substeps") == cfg.ocp.rk4_substeps
    assert _default(MpcPolicy.__init__, "recompute_every") == cfg.evaluate.mpc.recompute_every
    for runner in (OnnxRunner, OnnxStepRunner):
        assert _default(runner.__init__, "threads") == cfg.evaluate.torch_threads
