"""The built-in policies, resolved by name for one current limit.

Built-in names (every other policy name is a trained model folder):

``free``
    Zero current: the plant's free response.
``lqr``
    Discrete LQR (the OCP's Q, R on its dt) of the *nominal* plant's linearisation at
    the upright origin, saturated at ``i_max`` — one gain for every plant it runs on,
    like a deployed controller that does not know the perturbation.
``lqr_true``
    The discrete LQR of each episode's *own* plant (an oracle that knows the plant),
    saturated at ``i_max``; needs the plants (``params``).
``ocp_replay``
    The OCP's own optimal currents, open loop (:mod:`rwip.policies.replay`); needs the
    schedules (``u_ocp``).
``mpc``
    Receding-horizon OCP (:mod:`rwip.policies.mpc`); built by the evaluation, which has
    the OCP solver (:class:`rwip.evaluation.policies.PolicyFactory`), not here.

The current limit is always the caller's: the evaluation passes ``plant.i_max`` (the
drives' limit the simulation saturates at), the rig ``rig.safety.i_max`` (the clamp of
its safety layer).
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from rwip.plant.params import PlantParams
from rwip.plant.plant import Plant
from rwip.policies.base import LinearPolicy, Policy, ZeroPolicy, lqr_policy, plant_lqr_policy
from rwip.policies.replay import ReplayPolicy

#: Every built-in name (the evaluation's; :data:`STANDALONE` are the rig's).
BUILTIN = ("free", "lqr", "lqr_true", "ocp_replay", "mpc")

#: Built-ins that need nothing but the nominal plant (no per-episode plants or
#: schedules): the ones a rig can run.
STANDALONE = ("free", "lqr")


class BuiltinPolicies:
    """Makes the built-in policies of one configuration; designs the nominal LQR once.

    Parameters
    ----------
    i_max : float
        Saturation of the LQRs, A (evaluation: ``plant.i_max``; rig: ``rig.safety.i_max``).
    q_diag, r_diag : sequence of float, (6,) and (2,)
        The LQR weights (``ocp.Q``, ``ocp.R``), per step of ``dt``.
    dt : float
        Design period of the discrete LQRs, s (``ocp.dt``).
    nominal : PlantParams or callable
        The nominal plant of ``lqr``, or a function returning it (called the first time
        ``lqr`` is asked for, so a plant file is read only when needed).
    plant : Plant, optional
        Numeric front end for the per-plant designs of ``lqr_true`` (built on first use
        if omitted).
    """

    def __init__(
        self,
        i_max: float,
        q_diag: Sequence[float],
        r_diag: Sequence[float],
        dt: float,
        nominal: PlantParams | Callable[[], PlantParams],
        plant: Plant | None = None,
    ) -> None:
        self.i_max = i_max
        self.q_diag, self.r_diag, self.dt = q_diag, r_diag, dt
        self._nominal = nominal
        self._plant = plant
        self._lqr: LinearPolicy | None = None

    def nominal(self) -> PlantParams:
        """The nominal plant of ``lqr``."""
        if callable(self._nominal):
            self._nominal = self._nominal()
        return self._nominal

    def lqr(self) -> LinearPolicy:
        """``lqr``: the nominal plant's discrete LQR (designed once)."""
        if self._lqr is None:
            self._lqr = lqr_policy(Plant(self.nominal()), self.q_diag, self.r_diag, self.dt, i_max=self.i_max)
        return self._lqr

    def build(self, name: str, *, params: np.ndarray | None = None, u_ocp: np.ndarray | None = None) -> Policy:
        """The built-in policy ``name``.

        Parameters
        ----------
        name : str
            ``free``, ``lqr``, ``lqr_true`` or ``ocp_replay``.
        params : ndarray, (B, N_PARAMS), optional
            The plant of each episode (``lqr_true``).
        u_ocp : ndarray, (B, N, 2), optional
            The OCP's currents of each episode (``ocp_replay``).

        Raises
        ------
        ValueError
            For ``mpc``, a name that is not built in, or a missing ``params``/``u_ocp``.
        """
        if name == "free":
            return ZeroPolicy()
        if name == "lqr":
            return self.lqr()
        if name == "lqr_true":
            if params is None:
                raise ValueError("built-in policy 'lqr_true' needs the plant of each episode (params)")
            if self._plant is None:
                self._plant = Plant()
            return plant_lqr_policy(self._plant, params, self.q_diag, self.r_diag, self.dt, self.i_max)
        if name == "ocp_replay":
            if u_ocp is None:
                raise ValueError("built-in policy 'ocp_replay' needs the OCP's currents of each episode (u_ocp)")
            return ReplayPolicy(u_ocp)
        if name == "mpc":
            raise ValueError("built-in policy 'mpc' needs the OCP solver: rwip.evaluation.policies.PolicyFactory builds it")
        raise ValueError(f"'{name}' is not a built-in policy ({', '.join(BUILTIN)})")


__all__ = ["BUILTIN", "STANDALONE", "BuiltinPolicies"]
