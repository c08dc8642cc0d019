"""Simulating a trial: the :class:`Simulator` (built once, re-run with new parameters), the
:class:`SimulationResult`, and the convenience function :func:`simulate`.

Two integrators, one model (``model.HuxleyModel``), each a backend of the Simulator:

``"collocation"`` (default; :mod:`.collocation_backend`)
    Radau IIA on a moving bond-length window (``collocation.RadauStepper``), mapaccum-ed
    over the intervals of the trial's integration grid (:mod:`.steps`; steps over several
    samples: :mod:`.plan`). Fast; used for identification.
``"idas"`` (:mod:`.idas_backend`)
    CasADi's IDAS on a fixed grid covering the trial's CE excursion (``idas``). The
    reference.

The integration grid is the sample times plus every stimulus edge; outputs are reported
on the sample times (:mod:`.result`). Initial state: the bundle at rest (docs/model.md
§6), computed by a rootfinder on the passive force balance.
"""
from .collocation_backend import (DIVERGED, MAX_PASSES, MAX_SUBSTEPS, CollocationBackend,
                                  substep_grid)
from .control import ATOL_FORCE, GROWN_SAMPLES, RTOL_FLUX
from .idas_backend import IdasBackend, ce_length_bounds
from .plan import MAX_DRIFT, MERGE_FORCE_TOL, MergePlan
from .result import EDGE_TOL, RESIDUAL_TOL, SimulationError, SimulationResult
from .simulator import METHODS, Simulator, precompile, simulate, step_recipes
from .steps import CHORD_ITERATIONS, DEFAULT_STEP_LAYOUT, NEWTON_ITERATIONS, STEP_LAYOUTS
# the step caches, for the tests and benchmarks that clear or call them
from .steps import (_Buffered, _compiled_sens_step, _compiled_step,  # noqa: F401
                    _run_chunked, _sens_step, _sens_trajectory, _stepper, _trajectory)

__all__ = [
    "ATOL_FORCE", "RTOL_FLUX", "CHORD_ITERATIONS", "DEFAULT_STEP_LAYOUT", "DIVERGED", "EDGE_TOL",
    "GROWN_SAMPLES", "MAX_DRIFT",
    "MAX_PASSES", "MAX_SUBSTEPS", "MERGE_FORCE_TOL", "METHODS", "NEWTON_ITERATIONS",
    "RESIDUAL_TOL", "STEP_LAYOUTS", "CollocationBackend", "IdasBackend", "MergePlan",
    "SimulationError", "SimulationResult", "Simulator", "ce_length_bounds", "precompile",
    "simulate", "step_recipes", "substep_grid",
]
