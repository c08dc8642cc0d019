"""Stage 2 of docs/model.md §8: the dynamic parameters.

Stage 2 fits ``f1, g2, g3, tau_act, tau_deact, kappa`` to all sinusoidal and
force–frequency trials of one animal at once (and to its isovelocity ramps, kind
``ramp``, when the lab recorded the ones ``huxley-casadi design`` recommends:
docs/design.md), minimising RMSE_rel (Eqn 14, normalised by the animal's static F_max),
as one IPOPT NLP over all trials (single shooting with exact sensitivities, see
:mod:`huxley_casadi.estimation`), from several seeded Sobol starts in
:data:`~huxley_casadi.estimation.DYNAMIC_START_BOX`.

The per-animal procedure that alternates this stage with stage 1 is
:func:`problems.procedure.identify_animal`.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from huxley_casadi.cost import Eqn14Residual
from huxley_casadi.errors import UserError
from huxley_casadi.estimation import (DYNAMIC_BOUNDS, DYNAMIC_START_BOX, LeastSquaresProblem,
                                      ParameterSpace, sample_starts)
from huxley_casadi.parameter_sets import lemaire2025
from huxley_casadi.parameters import DYNAMIC, Parameters
from huxley_casadi.trial import DYNAMIC_KINDS, Trial

#: trial kinds of the dynamic fit (docs/model.md §8 step 2, and ramps: docs/design.md)
KINDS = DYNAMIC_KINDS
#: the sensitivities of the dynamic fit (one fixed tuple: compiled once)
SENS_NAMES = DYNAMIC
#: ... and of the first round's fit, where F_max is free too
SENS_NAMES_F_MAX = DYNAMIC + ("F_max",)
#: bounds of a free F_max in stage 2, relative to the static estimate
F_MAX_RANGE = (0.5, 2.0)
#: literature prior for the dynamic parameters: geometric mean of Table 3 over the animals
PRIOR = {n: float(np.exp(np.mean([np.log(row[j]) for row in lemaire2025.TABLE3.values()])))
         for j, n in enumerate(DYNAMIC)}


def dynamic_trials(trials: Sequence[Trial], where: str = "") -> list[Trial]:
    dyn = [tr for tr in trials if tr.kind in KINDS]
    if not dyn:
        raise UserError(f"{where}: no {', '.join(KINDS[:-1])} or {KINDS[-1]} trials for the "
                        f"dynamic fit")
    for tr in dyn:
        if tr.force is None:
            raise UserError(f"{where}: trial {tr.name!r}: field 'force' missing (needed for the fit)")
    return dyn


def prepare(trials: Sequence[Trial], base: Parameters, *, animal="?", round_: int = 1,
            bounds: dict | None = None, ipopt: dict | None = None,
            free_F_max: bool = False, samples_per_step: int = 1) -> LeastSquaresProblem:
    """The dynamic problem of one animal: Eqn 14 over its trials of :data:`KINDS`
    (sinusoid, force–frequency, ramp), normalised by ``base.F_max`` (the static estimate;
    a fixed weight, also when ``free_F_max`` lets F_max vary within :data:`F_MAX_RANGE` ×
    it). ``samples_per_step``:
    see :class:`~huxley_casadi.estimation.LeastSquaresProblem`."""
    dyn = dynamic_trials(trials, f"animal {animal}")
    residual = Eqn14Residual([tr.t for tr in dyn], [tr.force for tr in dyn], base.F_max)
    b = dict(bounds or DYNAMIC_BOUNDS)
    if free_F_max:
        b["F_max"] = (F_MAX_RANGE[0] * base.F_max, F_MAX_RANGE[1] * base.F_max)
    space = ParameterSpace.from_bounds(b)
    label = f"animal {animal} dynamic{' + F_max' if free_F_max else ''}, round {round_}"
    return LeastSquaresProblem(label=label, trials=dyn, residual=residual, base=base,
                               space=space,
                               sens_names=SENS_NAMES_F_MAX if free_F_max else SENS_NAMES,
                               ipopt=dict(ipopt or {}), samples_per_step=samples_per_step)


def starts(problem: LeastSquaresProblem, n: int, seed: int, previous: dict | None = None,
           box: dict | None = None) -> np.ndarray:
    """``previous`` alone (a warm start), or ``n`` seeded Sobol points in the start box;
    a free F_max starts at the static estimate (``problem.base.F_max``)."""
    sp = problem.space
    if previous is not None:
        return sp.to_z(sp.clip({**{n: getattr(problem.base, n) for n in sp.names}, **previous}))[None, :]
    box = dict(box or DYNAMIC_START_BOX)
    for name in sp.names:
        if name not in box:
            v = getattr(problem.base, name)
            box[name] = (v, v)
    return sample_starts(sp, n, seed, box=box)
