"""Opening a rig for a stage: the right rig for ``rig.kind``, safety, gyro zero.

``with rig_session(cfg, rc) as (rig, estimator):`` gives the protected rig and its
estimator; on leaving — normally, by exception, Ctrl-C or SIGTERM — the current is
zeroed and the hardware released (:func:`rwip.rig.safety.guarded`).
"""

from __future__ import annotations

import contextlib
import logging
from typing import Iterator

import numpy as np

from rwip.config.schema import RwipConfig
from rwip.errors import ConfigError
from rwip.rig.base import Rig, StateEstimator
from rwip.config.rig import RigConfig
from rwip.rig.safety import SafeRig, guarded
from rwip.rig.twin import DigitalTwin, Faults

log = logging.getLogger(__name__)

ZERO_PROMPT = ("Hold the pendulum upright in the levelling jig (wheels still, drives enabled at 0 A) "
               "and press Enter: the link encoders are zeroed now.")
REST_PROMPT = "Let the pendulum rest on its springs, untouched, and press Enter: the gyros are zeroed next."


def make_rig(cfg: RwipConfig, rc: RigConfig, faults: Faults | None = None) -> Rig:
    """The twin (``rig.kind=twin``) or the NI-DAQ adapter (``rig.kind=daq``, opened)."""
    if rc.kind == "twin":
        return DigitalTwin.from_config(cfg, rc, faults)
    from rwip.rig.daq import DaqRig, DaqUnavailable  # the only import of the adapter (and so of nidaqmx)

    rig = DaqRig.from_config(rc)
    try:
        rig.open(zero_prompt=ZERO_PROMPT if rc.operator else None)
    except DaqUnavailable as exc:
        raise ConfigError("rig.kind", f"'daq' cannot run here: {exc} (use rig=twin)") from None
    return rig


def calibrate_gyro_zero(rig: SafeRig, estimator: StateEstimator, n: int) -> np.ndarray | None:
    """Average ``n`` ticks of gyro voltage at rest, zero current, as the gyro zero."""
    if n <= 0:
        return None
    rig.zero()
    samples = []
    for _ in range(n):
        samples.append(rig.read().gyro_v)
        rig.zero()
    zero = estimator.calibrate_gyro_zero(np.array(samples))
    log.info("gyro zero %s V (nominal %s V)", np.round(zero, 5).tolist(), estimator.sensors.gyro_zero_v)
    return zero


@contextlib.contextmanager
def rig_session(
    cfg: RwipConfig, rc: RigConfig, faults: Faults | None = None, rig: Rig | None = None
) -> Iterator[tuple[SafeRig, StateEstimator]]:
    """Open the rig (or wrap ``rig``), calibrate the gyro zero, yield, always stop."""
    raw = rig if rig is not None else make_rig(cfg, rc, faults)
    safe = SafeRig(raw, rc.safety)
    estimator = StateEstimator(rc.sensors, rc.period)
    with guarded(safe):
        if rc.operator:
            raw.place(None, 0, REST_PROMPT)
        calibrate_gyro_zero(safe, estimator, rc.sensors.gyro_zero_samples)
        yield safe, estimator
