"""Cross-validate identified animals: :func:`cross_validate` (the article's Table 4).

Every animal's sinusoid and force–frequency trials are simulated with every animal's
dynamic parameters (and the target's own static ones); the RMSE_rel matrix [% of the
target's F_max] is :mod:`huxley_casadi.problems.crossval`'s. Given an output directory,
``crossval.csv``, ``crossval.json`` and the heatmap ``crossval.png`` are written there.
The progress display (:mod:`huxley_casadi.progress`) counts the pairs (data of one
animal, parameters of another) when the matrix is done, with the elapsed time meanwhile.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

from .. import progress
from ..errors import UserError
from ..io import load_animals
from ..parameters import Parameters
from ..problems import crossval
from ..reporting.figures import figure_crossval
from .results import IdentificationResult


def _fits(fits) -> dict[str, Parameters]:
    """animal id → Parameters from a directory of ``animal_K.json`` or a mapping of
    results / Parameters."""
    if isinstance(fits, (str, Path)):
        return crossval.load_fits(fits)
    out = {}
    for k, v in dict(fits).items():
        if isinstance(v, Parameters):
            out[str(k)] = v
        elif isinstance(v, IdentificationResult):
            out[str(k)] = v.parameters
        else:
            out[str(k)] = Parameters.from_result(v)
    return out


def cross_validate(data, fits, *, workers: int = 2, out=None,
                   options: Mapping | None = None) -> crossval.CrossValidation:
    """The cross-validation matrix of the animals of ``fits`` (a directory of
    identification results, or a mapping animal id → result / Parameters) on the trials
    of the recording ``data``; written to ``out`` when given (``options`` go into its
    provenance)."""
    if workers < 1:
        raise UserError(f"--workers {workers}: need at least 1")
    params = _fits(fits)
    animals = load_animals(data)
    trials = {str(k): a.trials for k, a in animals.items()}
    n = len([k for k in params if k in trials])
    with progress.current().counter("cross-validation pairs", n * n) as pairs:
        cv = crossval.crossval_matrix(trials, params, workers=workers)
        pairs.advance(n * n)
    if out is not None:
        crossval.write(cv, out, dict(options or dict(data=str(data), workers=workers)),
                       figure=figure_crossval)
    return cv
