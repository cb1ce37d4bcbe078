"""Build every policy named in ``evaluate.policies`` / ``evaluate.extra_policies``.

Built-in names (:mod:`rwip.policies.builtin`, with the current limit ``plant.i_max``):

``free``
    Zero current: the plant's free response.
``lqr``
    Discrete LQR (the OCP's Q, R on its dt) of the *nominal* plant's linearisation at
    the upright origin, saturated at ``plant.i_max`` — one gain for every test plant,
    like a deployed controller that does not know the perturbation.
``lqr_true``
    The discrete LQR of each test plant's *own* linearisation (an oracle that knows
    the plant), saturated at ``plant.i_max``.
``ocp_replay``
    The OCP's own optimal currents of each test trajectory, open loop (a consistency
    check of simulator vs OCP; see :mod:`rwip.policies.replay`).
``mpc``
    Receding-horizon OCP on each trajectory's true plant (``evaluate.mpc``), the
    gold-standard reference; run on the first ``evaluate.mpc.n_traj`` trajectories, an
    episode per Dask task (:mod:`rwip.evaluation.mpc`; :meth:`PolicyFactory.mpc_spec`).

Any other name is a trained model: the folder ``Paths.model(name)`` loaded with
:func:`rwip.policies.exported.load_policy` on the runtime ``evaluate.backend``
(ONNX Runtime by default: the exported file is what the rig runs). ``extra_policies`` are paths to a model
folder, a TorchScript ``.pt`` or an ``.onnx`` file (with ``policy.json`` beside it).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from rwip.errors import ConfigError
from rwip.evaluation.data import TestSet
from rwip.paths import Paths
from rwip.plant.params import PlantParams
from rwip.plant.plant import Plant
from rwip.policies.base import Policy
from rwip.policies.builtin import BUILTIN, BuiltinPolicies

log = logging.getLogger(__name__)


def extra_label(path: str, taken: set[str]) -> str:
    """Table label of an extra policy: the file name (``policy.onnx`` gets its folder's
    name in front, ``fnn_nominal/policy.onnx``), unique among ``taken``."""
    p = Path(path)
    label = p.name if p.is_dir() or p.stem not in ("policy", "model") else f"{p.parent.name}/{p.name}"
    base, i = label, 2
    while label in taken:
        label, i = f"{base}-{i}", i + 1
    return label


class PolicyFactory:
    """Makes the policy for one (name, test set) pair; builds expensive parts once.

    Parameters
    ----------
    cfg : RwipConfig
        Validated configuration.
    paths : Paths
        Where models (and the identified plant) are read.
    plant : Plant, optional
        Numeric front end shared with the rollouts.
    nominal : PlantParams, optional
        Nominal plant for the LQR design (default: :func:`rwip.config.load_plant_params`,
        read only if ``lqr`` is asked for).
    """

    def __init__(self, cfg: Any, paths: Paths, plant: Plant | None = None, nominal: PlantParams | None = None) -> None:
        self.cfg = cfg
        self.paths = paths
        self.plant = plant or Plant()
        self._nominal = nominal
        self._builtin: BuiltinPolicies | None = None
        self._mpc_spec: Any = None
        self._loaded: dict[str, Policy] = {}

    # ------------------------------------------------------------------ parts
    def nominal(self) -> PlantParams:
        if self._nominal is None:
            from rwip.config.load import load_plant_params

            self._nominal = load_plant_params(self.cfg, self.paths)
        return self._nominal

    def builtin(self) -> BuiltinPolicies:
        """The built-in policies, saturated at ``plant.i_max`` (the nominal LQR designed once)."""
        if self._builtin is None:
            ocp = self.cfg.ocp
            self._builtin = BuiltinPolicies(self.cfg.plant.i_max, ocp.Q, ocp.R, ocp.dt, nominal=self.nominal,
                                            plant=self.plant)
        return self._builtin

    def mpc_spec(self) -> Any:
        """The MPC (``evaluate.mpc``) as :class:`rwip.evaluation.mpc.MpcSpec`, checked once."""
        if self._mpc_spec is None:
            from rwip.evaluation.mpc import mpc_spec

            self._mpc_spec = mpc_spec(self.cfg)
        return self._mpc_spec

    def trained(self, name: str) -> Policy:
        """The trained model ``models/<name>`` as a policy."""
        if name not in self._loaded:
            folder = self.paths.model(name)
            if not folder.exists():
                raise ConfigError(
                    "evaluate.policies", f"'{name}' is not a built-in policy ({', '.join(BUILTIN)}) "
                    f"and its model folder {folder} does not exist (train it: dvc repro train@{name})"
                )
            from rwip.policies.exported import load_policy

            self._loaded[name] = load_policy(folder, backend=self.cfg.evaluate.backend, name=name)
        return self._loaded[name]

    def extra(self, path: str, label: str) -> Policy:
        """An exported file or folder named in ``evaluate.extra_policies``."""
        if label not in self._loaded:
            p = Path(path)
            if not p.is_absolute():
                p = self.paths.read_root / p
            if not p.exists():
                raise ConfigError("evaluate.extra_policies", f"{p} does not exist")
            from rwip.policies.exported import load_policy

            self._loaded[label] = load_policy(p, name=label)
        return self._loaded[label]

    # ----------------------------------------------------------------- public
    def build(self, name: str, test_set: TestSet, extra_path: str | None = None) -> tuple[Policy, TestSet]:
        """The policy ``name`` for ``test_set`` and the trajectories it runs on.

        Parameters
        ----------
        name : str
            Built-in name, trained model name, or (with ``extra_path``) an extra label.
        test_set : TestSet
        extra_path : str, optional
            Path of an extra policy.

        Returns
        -------
        policy : Policy
        test_set : TestSet
            ``test_set`` itself.
        """
        if extra_path is not None:
            return self.extra(extra_path, name), test_set
        if name == "mpc":
            # One episode per task on the Dask workers: the stages call rwip.evaluation.mpc.
            raise ValueError("mpc is run by rwip.evaluation.mpc.mpc_rollout(factory.mpc_spec(), …), not built here")
        if name in BUILTIN:
            # The OCP's currents only where they are replayed: a robustness group has none.
            u_ocp = test_set.u_ocp if name == "ocp_replay" else None
            return self.builtin().build(name, params=test_set.params, u_ocp=u_ocp), test_set
        return self.trained(name), test_set

    def check(self) -> None:
        """Fail early, before any rollout, on a missing model folder or extra file."""
        for name in self.cfg.evaluate.policies:
            if name not in BUILTIN:
                self.trained(name)
        taken = set(self.cfg.evaluate.policies)
        for path in self.cfg.evaluate.extra_policies:
            label = extra_label(path, taken)
            taken.add(label)
            self.extra(path, label)


def policy_specs(cfg: Any) -> list[tuple[str, str | None]]:
    """``(label, extra_path)`` of every policy to evaluate, in configuration order."""
    specs: list[tuple[str, str | None]] = [(n, None) for n in cfg.evaluate.policies]
    taken = set(cfg.evaluate.policies)
    for path in cfg.evaluate.extra_policies:
        label = extra_label(path, taken)
        taken.add(label)
        specs.append((label, path))
    return specs


__all__ = ["BUILTIN", "PolicyFactory", "policy_specs", "extra_label"]
