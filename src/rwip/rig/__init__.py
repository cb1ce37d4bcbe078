"""The rig: the Rig interface, digital twin, NI-DAQ adapter, safety, identification records, trials.

``rwip.rig.daq`` is the only module importing :mod:`nidaqmx`, and only when
``rig.kind=daq``: this package imports without the NI driver. The episode log's file
format is :mod:`rwip.data.episodes` and the identification fits :mod:`rwip.sysid`
(neither needs this package). Docs: ``docs/rig.md``.
"""

from rwip.rig.base import ENCODER_NAMES, Measurement, Rig, StateEstimator
from rwip.rig.episode import run_episode
from rwip.rig.safety import SafeRig, SafetyStop, guarded
from rwip.rig.session import make_rig, rig_session
from rwip.rig.twin import DigitalTwin, Faults, equilibrium

__all__ = [
    "Rig", "Measurement", "StateEstimator", "ENCODER_NAMES",
    "run_episode", "SafeRig", "SafetyStop", "guarded",
    "make_rig", "rig_session", "DigitalTwin", "Faults", "equilibrium",
]
