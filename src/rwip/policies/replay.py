"""Open-loop replay of precomputed current schedules (the OCP's optimal currents).

Replaying the OCP's own currents through the simulator checks that the simulator and
the OCP agree (same RK4, same parameters: the replayed trajectory *is* the optimum,
cost ratio 1) and, on the rig's speed limit, shows what an open-loop plan does when
the drive intervenes. It ignores the measured state: it is not a controller.
"""

from __future__ import annotations

import numpy as np

from rwip.policies.base import Policy


class ReplayPolicy(Policy):
    """Apply ``schedule[b, k]`` at the k-th call of :meth:`act`, for every row b.

    Parameters
    ----------
    schedule : ndarray, (B, N, 2)
        Currents of each episode on each interval, A (e.g. ``to_arrays(steps)[2]``).
    name : str
        Label in tables.

    Notes
    -----
    ``reset(batch)`` requires ``batch == B`` and restarts the clock; calling
    :meth:`act` more than N times raises, because a schedule has nothing to say
    past its end and silently holding a current would hide a horizon mismatch.
    """

    def __init__(self, schedule: np.ndarray, name: str = "ocp_replay") -> None:
        sched = np.asarray(schedule, dtype=float)
        if sched.ndim != 3 or sched.shape[2] != 2:
            raise ValueError(f"ReplayPolicy: schedule must have shape (B, N, 2), got {sched.shape}")
        if not np.isfinite(sched).all():
            bad = np.unique(np.nonzero(~np.isfinite(sched))[0])
            raise ValueError(f"ReplayPolicy: schedule rows {bad[:5].tolist()} hold NaN/inf currents")
        self.schedule = sched
        self.name = name
        self.k = 0

    @property
    def n_steps(self) -> int:
        """Length N of the schedules."""
        return self.schedule.shape[1]

    def reset(self, batch: int) -> None:
        if batch != self.schedule.shape[0]:
            raise ValueError(f"ReplayPolicy: reset({batch}) but the schedule holds {self.schedule.shape[0]} episodes")
        super().reset(batch)
        self.k = 0

    def act(self, x: np.ndarray) -> np.ndarray:
        if self.k >= self.n_steps:
            raise IndexError(f"ReplayPolicy: schedule of {self.n_steps} steps is exhausted")
        u = self.schedule[:, self.k]
        self.k += 1
        return u.copy()


__all__ = ["ReplayPolicy"]
