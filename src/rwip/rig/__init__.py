"""The rig: the Rig interface, digital twin, NI-DAQ adapter, safety, identification, trials.

``rwip.rig.daq`` is the only module importing :mod:`nidaqmx`, and only when
``rig.kind=daq``: this package imports without the NI driver. Docs: ``docs/rig.md``.
"""

from rwip.rig.base import ENCODER_NAMES, Measurement, Rig, StateEstimator
from rwip.rig.episode import EpisodeLog, read_episode, run_episode, write_episode
from rwip.rig.safety import SafeRig, SafetyStop, guarded
from rwip.rig.session import make_rig, rig_session
from rwip.rig.twin import DigitalTwin, Faults, equilibrium

__all__ = [
    "Rig", "Measurement", "StateEstimator", "ENCODER_NAMES",
    "EpisodeLog", "run_episode", "read_episode", "write_episode", "SafeRig", "SafetyStop", "guarded",
    "make_rig", "rig_session", "DigitalTwin", "Faults", "equilibrium",
]
