"""huxley_casadi: a Huxley-type cross-bridge model of the muscle–tendon complex in CasADi.

The model of MODEL.md (Lemaire et al. 2025), simulated as an index-1 DAE with IDAS or
Radau collocation, with steady states, energetics, identification and export.
"""
from .grid import BondGrid
from .parameters import DYNAMIC, ENERGETIC, STATIC, Parameters
from .simulation import SimulationError, SimulationResult, Simulator, simulate
from .steady_state import force_velocity, steady_state
from .trial import Trial

__version__ = "0.1.0"

__all__ = ["BondGrid", "Parameters", "DYNAMIC", "STATIC", "ENERGETIC", "SimulationError",
           "SimulationResult", "Simulator", "simulate", "steady_state", "force_velocity",
           "Trial", "__version__"]
