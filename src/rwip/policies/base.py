"""The Policy interface (do-mpc's ``make_step`` idea) and the model-based baselines.

A policy maps a batch of states to a batch of currents and carries whatever state it
needs (an LSTM's hidden state, a window of past states, an open-loop schedule's clock)::

    policy.reset(batch)          # start B independent episodes
    u = policy.act(x)            # x: (B, 6) rad, rad/s  ->  u: (B, 2) A

Evaluation, simulation and rig code call only these two methods and never branch on
the kind of policy.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
import scipy.linalg
from scipy.signal import cont2discrete


class Policy(ABC):
    """Base class of every controller.

    Attributes
    ----------
    name : str
        Label used in tables and MLflow.
    """

    name: str = "policy"

    def reset(self, batch: int) -> None:
        """Start ``batch`` independent episodes (clear any carried state)."""
        self.batch = batch

    @abstractmethod
    def act(self, x: np.ndarray) -> np.ndarray:
        """Currents for the current states: ``(B, 6) -> (B, 2)`` in A."""


class ZeroPolicy(Policy):
    """Free response: zero current."""

    name = "free"

    def act(self, x: np.ndarray) -> np.ndarray:
        return np.zeros((np.atleast_2d(x).shape[0], 2))


class LinearPolicy(Policy):
    """State feedback ``u = -K x``, saturated at ±``i_max``.

    Parameters
    ----------
    gain : ndarray, (2, 6)
        Feedback gain, A per state unit.
    i_max : float
        Saturation, A.
    """

    def __init__(self, gain: np.ndarray, i_max: float, name: str = "lqr") -> None:
        self.gain = np.asarray(gain, dtype=float)
        self.i_max = i_max
        self.name = name

    def act(self, x: np.ndarray) -> np.ndarray:
        return np.clip(-np.atleast_2d(x) @ self.gain.T, -self.i_max, self.i_max)


def lqr_gain(
    a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, dt: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Infinite-horizon LQR gain and Riccati solution.

    Parameters
    ----------
    a, b : ndarray, (6, 6) and (6, 2)
        Continuous-time linearisation.
    q, r : ndarray, (6, 6) and (2, 2)
        Weights (per second in continuous time; per step if ``dt`` is given they are
        used as the discrete stage weights of ``Σ x'Qx + u'Ru``).
    dt : float, optional
        Discretise with a zero-order hold first (the OCP's sampled problem).

    Returns
    -------
    K : ndarray, (2, 6)
    P : ndarray, (6, 6)
        Riccati solution: the optimal cost-to-go is ``x' P x``.
    """
    if dt is None:
        p = scipy.linalg.solve_continuous_are(a, b, q, r)
        return np.linalg.solve(r, b.T @ p), p
    ad, bd, *_ = cont2discrete((a, b, np.eye(a.shape[0]), np.zeros((a.shape[0], b.shape[1]))), dt, method="zoh")
    p = scipy.linalg.solve_discrete_are(ad, bd, q, r)
    k = np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad)
    return k, p


def lqr_policy(plant, q_diag, r_diag, dt: float, i_max: float) -> LinearPolicy:
    """Discrete LQR on the plant's linearisation at the upright origin, saturated at
    ±``i_max`` A (the caller's limit: ``plant.i_max`` or ``rig.safety.i_max``)."""
    a, b = plant.linearize()
    k, _ = lqr_gain(a, b, np.diag(q_diag), np.diag(r_diag), dt)
    return LinearPolicy(k, i_max=i_max, name="lqr")


class PlantLqrPolicy(Policy):
    """Per-episode state feedback ``u_b = -K_b x_b``: each row has its own gain.

    ``lqr_true`` of the evaluation: the discrete LQR of each test plant's *own*
    linearisation, an oracle baseline that knows the plant it runs on.

    Parameters
    ----------
    gains : ndarray, (B, 2, 6)
        Feedback gain of each episode, A per state unit.
    i_max : float
        Saturation, A.
    """

    def __init__(self, gains: np.ndarray, i_max: float, name: str = "lqr_true") -> None:
        self.gains = np.asarray(gains, dtype=float)
        if self.gains.ndim != 3 or self.gains.shape[1:] != (2, 6):
            raise ValueError(f"gains must have shape (B, 2, 6), got {self.gains.shape}")
        self.i_max = i_max
        self.name = name

    def act(self, x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(x)
        if x.shape[0] != self.gains.shape[0]:
            raise ValueError(f"{self.name}: {x.shape[0]} states for {self.gains.shape[0]} plant gains")
        return np.clip(-np.einsum("bij,bj->bi", self.gains, x), -self.i_max, self.i_max)


def plant_lqr_policy(plant, params: np.ndarray, q_diag, r_diag, dt: float, i_max: float,
                     name: str = "lqr_true") -> PlantLqrPolicy:
    """:class:`PlantLqrPolicy` with the discrete LQR of every row's plant (one design per
    distinct plant).

    Parameters
    ----------
    plant : Plant
        Numeric front end (``linearize(params=…)``).
    params : ndarray, (B, N_PARAMS)
        The plant of each episode.
    q_diag, r_diag : array_like, (6,) and (2,)
        The OCP's weights, used per step on the grid ``dt``.
    dt : float
        Control period, s.
    i_max : float
        Saturation, A.
    """
    params = np.atleast_2d(np.asarray(params, dtype=float))
    unique, inverse = np.unique(params, axis=0, return_inverse=True)
    q, r = np.diag(q_diag), np.diag(r_diag)
    designs = np.stack([lqr_gain(*plant.linearize(params=p), q, r, dt)[0] for p in unique])
    return PlantLqrPolicy(designs[np.ravel(inverse)], i_max=i_max, name=name)
