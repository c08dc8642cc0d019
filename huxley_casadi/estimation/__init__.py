"""Parameter estimation: least-squares fits of the model to measured forces.

A :class:`LeastSquaresProblem` describes one fit (trials, residual, fixed values, the free
parameters' :class:`ParameterSpace`, solver options); :func:`fit` solves it from several
starts (:func:`sample_starts`, :func:`run_starts`) with IPOPT or scipy's TRF and checks the
optimum (:func:`identifiability`). See ``docs/identification.md`` for the method and
measured numbers.

Modules, each importing only those before it: :mod:`.options` (solver options and
statuses), :mod:`.space`, :mod:`.problem` (and this process's simulators),
:mod:`.evaluation`, :mod:`.callbacks` (the IPOPT NLP), :mod:`.solvers` (one start),
:mod:`.checkpoint`, :mod:`.multistart`, :mod:`.fitting`; :mod:`.fisher` (identifiability)
imports none of them.
"""
from .checkpoint import Checkpoint
from .evaluation import Evaluation, Evaluator
from .fisher import Identifiability, identifiability
from .fitting import FitResult, best_start, fit
from .multistart import run_starts, warm_up
from .options import ACCEPTABLE, IPOPT_OPTIONS, SOLVERS, SUCCESS
from .problem import LeastSquaresProblem, clear_simulators, fresh_simulator, simulator
from .solvers import StartResult, solve_start
from .space import DYNAMIC_BOUNDS, DYNAMIC_START_BOX, ParameterSpace, sample_starts

__all__ = ["ACCEPTABLE", "Checkpoint", "DYNAMIC_BOUNDS", "DYNAMIC_START_BOX", "Evaluation",
           "Evaluator", "FitResult", "IPOPT_OPTIONS", "Identifiability", "LeastSquaresProblem",
           "ParameterSpace", "SOLVERS", "SUCCESS", "StartResult", "best_start",
           "clear_simulators", "fit", "fresh_simulator", "identifiability", "run_starts",
           "sample_starts", "simulator", "solve_start", "warm_up"]
