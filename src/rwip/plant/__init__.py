"""Plant model: parameters, the symbolic Lagrangian derivation, batched simulation."""

from rwip.plant.model import INPUT_NAMES, INPUT_UNITS, NU, NX, STATE_NAMES, STATE_UNITS
from rwip.plant.params import N_PARAMS, PARAM_NAMES, PlantParams, stack_params
from rwip.plant.plant import Plant
from rwip.plant.simulate import simulate, SimulationResult

__all__ = [
    "Plant", "PlantParams", "PARAM_NAMES", "N_PARAMS", "stack_params", "simulate", "SimulationResult",
    "STATE_NAMES", "STATE_UNITS", "INPUT_NAMES", "INPUT_UNITS", "NX", "NU",
]
