"""Sequence windows for the imitation networks, and the split by trajectory.

A sample is one step k of one trajectory: the input is the window of the W newest
steps ``k-W+1 … k`` (``(W, F)``), the target the current ``u_k`` applied on
``[t_k, t_k+1)``. A step's features are the state and, optionally, the currents of the
interval before it (``u_{j-1}``, zero for j = 0). Before the first step the window is
padded with copies of step 0 (the first state, zero currents): the same rule
:class:`rwip.policies.neural.WindowPolicy` applies at ``reset``, so training windows
and step-by-step inference see identical inputs.

Windows are never materialised (W × larger than the data): the padded per-trajectory
features are kept once and a batch is gathered by flat indices.

Stateful recurrent networks train on whole trajectories instead (:class:`SequenceSet`):
the input of step k is the sequence of step features 0 … k, carried as the recurrent
state, and the targets are all of ``u_0 … u_{N-1}``. The step features are the same
as in window mode (:func:`step_features`), so there is no padding at all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


def step_features(x: np.ndarray, u: np.ndarray, with_currents: bool) -> np.ndarray:
    """Per-step features of whole trajectories.

    Parameters
    ----------
    x : ndarray, (B, N + 1, 6)
        States, rad and rad/s.
    u : ndarray, (B, N, 2)
        Currents, A (``u[:, k]`` applied on [t_k, t_k+1)).
    with_currents : bool
        Append the previous currents ``u_{k-1}`` (zero at k = 0) to each state.

    Returns
    -------
    ndarray, (B, N + 1, F) float32
        F = 6, or 8 with currents.
    """
    x = np.asarray(x)
    if not with_currents:
        return x.astype(np.float32)
    prev = np.zeros((x.shape[0], x.shape[1], 2))
    prev[:, 1:] = u
    return np.concatenate([x, prev], axis=2).astype(np.float32)


def pad_front(features: np.ndarray, window: int) -> np.ndarray:
    """Prepend ``window - 1`` copies of step 0: ``(B, T, F) -> (B, T + W - 1, F)``."""
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    head = np.repeat(features[:, :1], window - 1, axis=1)
    return np.concatenate([head, features], axis=1)


def all_windows(x: np.ndarray, u: np.ndarray, window: int, with_currents: bool) -> np.ndarray:
    """Every window of every step with a current (materialised; for tests and checks).

    Returns
    -------
    ndarray, (B, N, W, F) float32
        ``out[b, k]`` is the network input for step k of trajectory b.
    """
    padded = pad_front(step_features(x, u, with_currents), window)
    n = np.asarray(u).shape[1]
    idx = np.arange(n)[:, None] + np.arange(window)[None, :]
    return padded[:, idx]


def split_by_trajectory(
    groups: np.ndarray, val_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Split trajectories (never steps) into train and validation, per group.

    Parameters
    ----------
    groups : ndarray, (B,)
        A label per trajectory (e.g. its source set); each group contributes
        ``round(val_fraction · n_group)`` trajectories (at least 1 when it has 2 or more)
        to validation, so a mixed data set is split in proportion.
    val_fraction : float
        In (0, 1).
    seed : int
        Seed of the permutation.

    Returns
    -------
    train_idx, val_idx : ndarray of int
        Sorted row indices into the trajectory arrays; disjoint, together all of them.
    """
    if not 0.0 < val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in (0, 1), got {val_fraction}")
    groups = np.asarray(groups)
    if len(groups) < 2:
        raise ValueError(f"need at least 2 trajectories to split train/validation, got {len(groups)}")
    rng = np.random.default_rng(seed)
    train, val = [], []
    for g in sorted(set(groups.tolist()), key=str):
        rows = np.flatnonzero(groups == g)
        rows = rows[rng.permutation(len(rows))]
        n_val = int(np.clip(round(val_fraction * len(rows)), 1, len(rows) - 1)) if len(rows) >= 2 else 0
        val.append(rows[:n_val])
        train.append(rows[n_val:])
    train_idx, val_idx = np.sort(np.concatenate(train)), np.sort(np.concatenate(val))
    if len(val_idx) == 0:
        # Only singleton groups: validation still needs one trajectory.
        val_idx, train_idx = train_idx[:1], train_idx[1:]
    return train_idx, val_idx


@dataclass
class WindowSet:
    """Window samples of a set of trajectories, gathered by index on a device.

    Attributes
    ----------
    padded : torch.Tensor, (B · (N + W - 1), F) float32
        Front-padded features of steps 0..N-1, trajectories back to back.
    targets : torch.Tensor, (B · N, 2) float32
        Currents ``u[b, k]`` at flat sample index ``b · N + k``, A.
    window, n_steps : int
        W and N.
    """

    padded: torch.Tensor
    targets: torch.Tensor
    window: int
    n_steps: int
    #: (B · N,) float32 loss weight per sample, or None: every sample weighs 1.
    weights: torch.Tensor | None = None

    @classmethod
    def build(
        cls, x: np.ndarray, u: np.ndarray, window: int, with_currents: bool, device: str | torch.device = "cpu",
        weights: np.ndarray | None = None, u_inputs: np.ndarray | None = None,
    ) -> "WindowSet":
        """From trajectories ``x (B, N + 1, 6)`` and targets ``u (B, N, 2)``.

        ``weights (B, N)`` weighs each sample in the loss (closed-loop aggregation: the
        labelled steps); ``u_inputs (B, N, 2)`` are the currents fed back as features
        when they are not the targets (the currents a rollout applied).
        """
        b, n = np.asarray(u).shape[:2]
        # The final state (step N) has no current to imitate: only steps 0..N-1 are kept.
        feats = pad_front(step_features(x, u if u_inputs is None else u_inputs, with_currents)[:, :n], window)
        padded = torch.from_numpy(np.ascontiguousarray(feats.reshape(-1, feats.shape[2]))).to(device)
        targets = torch.from_numpy(np.asarray(u, dtype=np.float32).reshape(b * n, 2).copy()).to(device)
        w = None if weights is None else torch.from_numpy(np.asarray(weights, dtype=np.float32).reshape(b * n).copy()
                                                          ).to(device)
        ws = cls(padded=padded, targets=targets, window=int(window), n_steps=int(n), weights=w)
        ws._offsets = torch.arange(window, device=device)
        return ws

    def concat(self, other: "WindowSet") -> "WindowSet":
        """Both sets' samples (same window and horizon); unweighted samples weigh 1."""
        if (other.window, other.n_steps) != (self.window, self.n_steps):
            raise ValueError(f"cannot join window sets of (W, N) {(self.window, self.n_steps)} and "
                             f"{(other.window, other.n_steps)}")
        ws = WindowSet(torch.cat([self.padded, other.padded]), torch.cat([self.targets, other.targets]),
                       self.window, self.n_steps, _join_weights(self, other))
        ws._offsets = self._offsets
        return ws

    @property
    def total_weight(self) -> float:
        """Sum of the sample weights (the sample count when unweighted)."""
        return float(len(self)) if self.weights is None else float(self.weights.double().sum())

    def __len__(self) -> int:
        return self.targets.shape[0]

    def gather(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Windows ``(n, W, F)`` and targets ``(n, 2)`` of flat sample indices ``idx`` (n,)."""
        b = torch.div(idx, self.n_steps, rounding_mode="floor")
        k = idx - b * self.n_steps
        start = b * (self.n_steps + self.window - 1) + k  # padded row of step k-W+1
        if self.window == 1:
            return self.padded[start].unsqueeze(1), self.targets[idx]
        rows = start.unsqueeze(1) + self._offsets.unsqueeze(0)
        return self.padded[rows], self.targets[idx]

    def feature_stats(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation ``(F,)`` of the features over the samples' own
        steps (padding rows excluded, so repeats do not bias the scaling)."""
        w = self.window
        f = self.padded.shape[1]
        steps = self.padded.reshape(-1, self.n_steps + w - 1, f)[:, w - 1 : w - 1 + self.n_steps].reshape(-1, f)
        steps = steps.double()
        return steps.mean(0).cpu().numpy(), steps.std(0).cpu().numpy()


@dataclass
class SequenceSet:
    """Whole trajectories for stateful recurrent networks, on a device.

    Attributes
    ----------
    features : torch.Tensor, (B, N, F) float32
        Step features of steps 0..N-1 (:func:`step_features`; the final state N has no
        current to imitate).
    targets : torch.Tensor, (B, N, 2) float32
        Currents ``u[b, k]``, A.
    """

    features: torch.Tensor
    targets: torch.Tensor
    #: (B, N) float32 loss weight per step, or None: every step weighs 1.
    weights: torch.Tensor | None = None

    @classmethod
    def build(cls, x: np.ndarray, u: np.ndarray, with_currents: bool,
              device: str | torch.device = "cpu", weights: np.ndarray | None = None,
              u_inputs: np.ndarray | None = None) -> "SequenceSet":
        """From trajectories ``x (B, N + 1, 6)`` and targets ``u (B, N, 2)``; ``weights`` and
        ``u_inputs`` as in :meth:`WindowSet.build`."""
        n = np.asarray(u).shape[1]
        feats = np.ascontiguousarray(step_features(x, u if u_inputs is None else u_inputs, with_currents)[:, :n])
        w = None if weights is None else torch.from_numpy(np.asarray(weights, dtype=np.float32).copy()).to(device)
        return cls(features=torch.from_numpy(feats).to(device),
                   targets=torch.from_numpy(np.asarray(u, dtype=np.float32).copy()).to(device), weights=w)

    def concat(self, other: "SequenceSet") -> "SequenceSet":
        """Both sets' trajectories (same horizon); unweighted steps weigh 1."""
        if other.n_steps != self.n_steps:
            raise ValueError(f"cannot join sequences of {self.n_steps} and {other.n_steps} steps")
        return SequenceSet(torch.cat([self.features, other.features]), torch.cat([self.targets, other.targets]),
                           _join_weights(self, other))

    @property
    def total_weight(self) -> float:
        """Sum of the step weights (the sample count when unweighted)."""
        return float(len(self)) if self.weights is None else float(self.weights.double().sum())

    def __len__(self) -> int:
        """Number of samples (time steps with a target), B · N, as for :class:`WindowSet`."""
        return self.targets.shape[0] * self.targets.shape[1]

    @property
    def n_traj(self) -> int:
        return self.targets.shape[0]

    @property
    def n_steps(self) -> int:
        return self.targets.shape[1]

    def feature_stats(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation ``(F,)`` of the features over every step."""
        steps = self.features.reshape(-1, self.features.shape[2]).double()
        return steps.mean(0).cpu().numpy(), steps.std(0).cpu().numpy()


def _join_weights(a: "WindowSet | SequenceSet", b: "WindowSet | SequenceSet") -> torch.Tensor | None:
    if a.weights is None and b.weights is None:
        return None
    ones = lambda s: torch.ones(s.targets.shape[:-1], dtype=torch.float32, device=s.targets.device)  # noqa: E731
    return torch.cat([a.weights if a.weights is not None else ones(a), b.weights if b.weights is not None else ones(b)])
