"""Which epoch becomes the model: lowest validation MSE, or best in closed loop.

``train.select.by``:

``val_loss``
    The epoch of the lowest teacher-forced validation MSE (the thesis's choice).
``closed_loop``
    Every ``train.select.every`` epochs (and at the last one) the network is rolled out
    in closed loop, exactly as the ``evaluate`` stage does (:mod:`rwip.evaluation.rollout`:
    RK4, saturation, wheel-speed limit, ``evaluate.success``), from the initial states of
    the *validation* trajectories, each on the plant it was solved on. The epoch with the
    highest success rate wins; ties go to the smaller mean *settling margin*
    (:func:`rwip.criteria.settling_margin`: a run's largest final-window
    |θ| / θ_max, |θ̇| / θ̇_max, at most 1 when it settles; capped at
    :data:`MARGIN_CAP` so that one diverged run does not outweigh the rest), then to the
    lower validation MSE. The margin separates epochs that settle every check run
    but with different reserves, and it measures the failure seen at thesis scale
    (a residual oscillation at the upright) directly.

Why closed loop: teacher-forced MSE scores the network on the OCP's own states, the
closed loop on the states the network itself produces. At thesis scale the two
disagree: the robust LSTM's lowest-MSE epoch (76 of 100) settled 59.4 % / 65.6 % of the
test runs, its epoch 100 63.4 % / 82.6 %, and a 10-epoch model on a twentieth of the data
100 % / 97.8 % (``docs/evaluation.md``). A check costs one batched rollout of the
validation set (seconds), small against an epoch.

``train.select.patience`` stops a run once that many epochs have passed without a
better checkpoint; the stop is a function of the history alone, so a resumed run stops
where an uninterrupted one would.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rwip.criteria import settling_margin
from rwip.criteria import trajectory_cost
from rwip.evaluation.rollout import RolloutSettings, rollout, score
from rwip.plant.plant import Plant
from rwip.policies.neural import torch_policy

#: History keys a closed-loop check adds to an epoch's entry.
CHECK_KEYS = ("val_success", "val_margin", "val_cost_ratio")
#: A run's settling margin counts at most this much in the mean (diverged runs: inf).
MARGIN_CAP = 10.0


@dataclass
class ClosedLoopCheck:
    """Closed-loop score of a network from fixed initial states on their own plants.

    Attributes
    ----------
    x0 : ndarray, (B, 6)
        Initial states, rad and rad/s.
    params : ndarray, (B, N_PARAMS)
        Plant parameters per initial state.
    cost_ref : ndarray, (B,)
        Cost of the reference (OCP) trajectories from the same states.
    settings : RolloutSettings
    plant : Plant
    """

    x0: np.ndarray
    params: np.ndarray
    cost_ref: np.ndarray
    settings: RolloutSettings
    plant: Plant

    @classmethod
    def from_trajectories(cls, x: np.ndarray, u: np.ndarray, params: np.ndarray, settings: RolloutSettings,
                          n_traj: int, plant: Plant | None = None) -> "ClosedLoopCheck":
        """From reference trajectories (the validation split).

        Parameters
        ----------
        x : ndarray, (B, N + 1, 6)
            Reference states; row 0 gives the initial states.
        u : ndarray, (B, N, 2)
            Reference currents, A (for J_ref).
        params : ndarray, (B, N_PARAMS)
        settings : RolloutSettings
            Integrator, limits, cost weights and success criterion; the horizon is
            replaced by the trajectories' own, N · dt.
        n_traj : int
            Use the first ``n_traj`` trajectories; 0: all (``train.select.n_traj``).
        plant : Plant, optional
        """
        # The rollouts span the references' own horizon (ocp.horizon for OCP data), so
        # J / J_ref compares equal horizons.
        settings = dataclasses.replace(settings, horizon=(x.shape[1] - 1) * settings.dt)
        n = len(x) if n_traj <= 0 else min(n_traj, len(x))
        cost = trajectory_cost(x[:n], u[:n], settings.q_diag, settings.r_diag, settings.dt)
        return cls(np.asarray(x[:n, 0], float), np.asarray(params[:n], float), np.asarray(cost, float),
                   settings, plant or Plant())

    def __call__(self, net: Any) -> dict[str, float]:
        """Roll ``net`` out (a CPU copy in eval mode; ``net`` itself is untouched).

        Returns
        -------
        dict
            ``val_success`` (fraction of successful runs), ``val_margin`` (mean settling
            margin, capped per run at :data:`MARGIN_CAP`) and ``val_cost_ratio`` (median
            J / J_ref, inf when more than half blew up).
        """
        policy = torch_policy(copy.deepcopy(net).cpu(), name="validation")
        result = rollout(policy, self.x0, self.params, self.settings, self.plant)
        table = score(result, self.settings, self.cost_ref)
        margin = np.minimum(settling_margin(result.x, self.settings.dt, self.settings.criterion), MARGIN_CAP)
        return {"val_success": float(table["success"].mean()), "val_margin": float(margin.mean()),
                "val_cost_ratio": float(np.median(table["cost_ratio"].to_numpy()))}


def selection_key(entry: dict[str, Any], by: str) -> tuple[float, float, float]:
    """Sort key of a history entry (or the best record): larger is better.

    ``val_loss``: (−MSE, 0, 0). ``closed_loop``: (success rate, −margin, −MSE); an epoch
    that was not checked ranks below every checked one.
    """
    loss = -float(entry["val_loss"])
    if by == "val_loss":
        return (loss, 0.0, 0.0)
    success = entry.get("val_success")
    if success is None:
        return (-math.inf, -math.inf, loss)
    return (float(success), -float(entry.get("val_margin") or 0.0), loss)


def is_check_epoch(epoch: int, every: int, last: int) -> bool:
    """Whether epoch ``epoch`` (1-based) gets a closed-loop check."""
    return epoch % every == 0 or epoch == last


def patience_exhausted(last_epoch: int, best_epoch: int, patience: int) -> bool:
    """Whether ``patience`` epochs have passed since the best one (0: never)."""
    return patience > 0 and last_epoch - best_epoch >= patience


__all__ = ["ClosedLoopCheck", "CHECK_KEYS", "selection_key", "is_check_epoch", "patience_exhausted"]
