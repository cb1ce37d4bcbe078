"""Identification records on a rig (thesis §4.1): free responses and spin-downs.

Records (on any :class:`~rwip.rig.base.Rig`, through the safety layer):

* **free responses** — the pendulum released at rest from ``sysid.displacement`` on
  one axis, zero current, ``sysid.duration`` s; one record per axis;
* **spin-downs** — a current pulse ``sysid.pulse_current`` A for ``sysid.pulse_time`` s
  on one wheel, then zero current for the rest of ``sysid.spindown_time`` s.

Each record is an episode log (:mod:`rwip.data.episodes`) named after
:data:`rwip.sysid.fit.FREE_RECORDS` / :data:`~rwip.sysid.fit.SPIN_RECORDS`; fitting
them is :mod:`rwip.sysid`, which needs no rig.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from rwip.config.rig import SysidSection
from rwip.data.episodes import EpisodeLog, read_episode
from rwip.policies.base import Policy, ZeroPolicy
from rwip.rig.base import StateEstimator
from rwip.rig.episode import run_episode
from rwip.rig.safety import SafeRig
from rwip.sysid.fit import FREE_RECORDS, SPIN_RECORDS

log = logging.getLogger(__name__)


class CurrentPulse(Policy):
    """Open-loop schedule: ``current`` A on one wheel for ``ticks`` ticks, then zero.

    Parameters
    ----------
    wheel : int
        0 or 1.
    current : float
        A.
    ticks : int
        Length of the pulse in control periods.
    """

    name = "pulse"

    def __init__(self, wheel: int, current: float, ticks: int) -> None:
        self.wheel, self.current, self.ticks = wheel, current, ticks

    def reset(self, batch: int) -> None:
        super().reset(batch)
        self.k = 0

    def act(self, x: np.ndarray) -> np.ndarray:
        u = np.zeros((np.atleast_2d(x).shape[0], 2))
        if self.k < self.ticks:
            u[:, self.wheel] = self.current
        self.k += 1
        return u


def record_all(
    rig: SafeRig, estimator: StateEstimator, sysid: SysidSection, folder: Path, meta: dict[str, Any] | None = None,
    prompt: bool = False,
) -> dict[str, EpisodeLog]:
    """Record the free responses and spin-downs into ``folder/<name>.parquet``.

    Records whose file already holds a finished run with the same ``meta`` fingerprint
    are kept (a killed stage resumes). Returns every record by name.
    """
    meta = dict(meta or {})
    period = rig.period
    plans: list[tuple[str, np.ndarray | None, Policy, int, str]] = []
    for axis, name in enumerate(FREE_RECORDS):
        theta = np.zeros(2)
        theta[axis] = sysid.displacement
        plans.append((name, theta, ZeroPolicy(), int(round(sysid.duration / period)),
                      f"Hold the pendulum at theta{axis + 1} = {sysid.displacement:.2f} rad "
                      f"(other axis 0), press Enter and release it."))
    for wheel, name in enumerate(SPIN_RECORDS):
        pulse = CurrentPulse(wheel, sysid.pulse_current, int(round(sysid.pulse_time / period)))
        # Spin-downs start with the pendulum resting wherever its springs hold it (None).
        plans.append((name, None, pulse, int(round(sysid.spindown_time / period)),
                      f"Let the pendulum rest upright; wheel {wheel + 1} gets a {sysid.pulse_current} A pulse. Press Enter."))
    out: dict[str, EpisodeLog] = {}
    for name, theta, policy, n, message in plans:
        path = Path(folder) / f"{name}.parquet"
        run_meta = {**meta, "record": name, "theta_start": None if theta is None else theta.tolist()}
        if path.exists():
            old = read_episode(path)
            # Only a complete record is worth keeping: a stopped one cannot be fitted.
            if old.completed and old.meta.get("fingerprint") == run_meta.get("fingerprint"):
                log.info("keeping finished record %s", path)
                out[name] = old
                continue
        rig.place(theta, 0, message if prompt else "")
        ep = run_episode(rig, estimator, policy, n, run_meta, path)
        if not ep.completed:
            raise RuntimeError(f"record {name} stopped: {ep.reason} {ep.meta.get('detail', '')} (log in {path})")
        out[name] = ep
    return out


__all__ = ["CurrentPulse", "record_all"]
