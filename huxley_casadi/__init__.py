"""huxley_casadi: a Huxley-type cross-bridge model of the muscle–tendon complex in CasADi.

The model of docs/model.md (Lemaire et al. 2025), simulated as an index-1 DAE with IDAS
or Radau collocation, with steady states, energetics, identification and export.

Simulation: :class:`Parameters`, :class:`Trial`, :func:`simulate`, :class:`Simulator`,
:func:`steady_state`, :func:`force_velocity`. Workflows (the command line's, from
Python; :mod:`huxley_casadi.workflows`): :func:`identify`, :func:`fit_energetics`,
:func:`cross_validate`, :func:`run_study`, :func:`write_report`, :func:`design_experiments`,
each with its settings
dataclass; recordings: :func:`load_animals`.
"""
from ._version import __version__
from .grid import BondGrid
from .io import load_animals
from .parameters import DYNAMIC, ENERGETIC, STATIC, Parameters
from .simulation import SimulationError, SimulationResult, Simulator, simulate
from .steady_state import force_velocity, steady_state
from .trial import Trial
from .workflows import (DesignResult, DesignSettings, EnergeticsResult, EnergeticsSettings,
                        IdentificationResult, IdentifySettings, StudySettings, StudySummary,
                        collect_energetics, cross_validate, design_experiments, fit_energetics,
                        identify, run_study, write_report)

__all__ = ["BondGrid", "Parameters", "DYNAMIC", "STATIC", "ENERGETIC", "SimulationError",
           "SimulationResult", "Simulator", "simulate", "steady_state", "force_velocity",
           "Trial", "load_animals", "identify", "fit_energetics", "collect_energetics",
           "cross_validate", "run_study", "write_report", "IdentifySettings",
           "EnergeticsSettings", "StudySettings", "IdentificationResult", "EnergeticsResult",
           "StudySummary", "design_experiments", "DesignSettings", "DesignResult",
           "__version__"]
