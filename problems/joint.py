"""The joint fit: static and dynamic parameters together, on every trial of one animal.

docs/model.md §8 fits the static parameters to the force–length data (stage 1) and then
the dynamic ones to the sinusoid and force–frequency trials (stage 2). The two stages
share parameters through the model: the tetanic plateau depends on τ_act, τ_deact and κ
(a 100-Hz train reaches q ≈ 0.9), while the dynamic trials depend on l_SEE,0 and
l_CE,opt. Alternating the stages converges to the point where each stage is optimal given
the other, which need not be the optimum of the data as a whole (docs/identification.md).

This problem is the last step of :func:`problems.procedure.identify_animal` (the
settings' ``joint``, ``identify --joint``, on by default): all ten free parameters
(``f1, g2, g3, tau_act, tau_deact, kappa, F_max, l_ce_opt, l_see_slack, eps_pee``;
l_PEE,0 tied to l_CE,opt) fitted to one residual, :class:`~huxley_casadi.cost.JointResidual`
— the dynamic trials' Eqn 14 and the static window means, each window weighted by the
precision of its mean — from the alternation's end point (one start). Its sensitivities
are computed in two passes that re-use the compiled steps of the static and the dynamic
fit (``sens_groups``).

Why the grid of half the spacing (:data:`REFINED_DXI`): along the valley that joins
l_SEE,0, l_CE,opt and the dynamic parameters, the cost on the default grid (Δξ = 0.05 h,
as wide as the rates' smoothing σ) carries a ripple of about 1e-6 (relative 2e-5) on a
well only 7e-6 deep, and a local solver stops in one of its dimples; at Δξ = 0.025 h the
cost along that line is a smooth parabola (docs/identification.md). The pass on the
refined grid starts at an optimum or near one, where the gradient of IPOPT's default
barrier outweighs the cost's, so with IPOPT it runs with a small fixed barrier
(``problems.procedure.JOINT_REFINED_IPOPT``); by trust-region least squares
(``solver="trf"``, the default ``refine_solver``) it takes the Gauss–Newton steps
whole. ::

    problem = prepare(trials, fibre_length_rest, params)     # params: the alternation's
    fit = estimation.fit(problem, starts(problem))            # one start, at params
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from huxley_casadi.cost import Eqn14Residual, JointResidual, WindowResidual
from huxley_casadi.grid import DEFAULT_DXI
from huxley_casadi.estimation import DYNAMIC_BOUNDS, LeastSquaresProblem, ParameterSpace
from huxley_casadi.parameters import DYNAMIC, STATIC, Parameters
from huxley_casadi.trial import Trial

from . import dynamic as dynamic_problem
from . import static as static_problem
from .settings import JOINT_REFINED_DXI

#: the free parameters, in this order
NAMES = DYNAMIC + STATIC
#: one sensitivity pass per stage's compiled step
SENS_GROUPS = (dynamic_problem.SENS_NAMES, static_problem.SENS_NAMES)
#: the grid spacing [h] of the refinement pass (see the module docstring)
REFINED_DXI = JOINT_REFINED_DXI


def prepare(trials: Sequence[Trial], fibre_length_rest: float, base: Parameters, *,
            animal="?", ipopt: dict | None = None, bounds: dict | None = None,
            dxi: float = DEFAULT_DXI, solver: str = "ipopt") -> LeastSquaresProblem:
    """The joint problem of one animal.

    Parameters
    ----------
    trials : the animal's trials (force_length ones for the windows, those of
        ``problems.dynamic.KINDS`` — sinusoid, force_frequency, ramp — for Eqn 14; others
        are ignored).
    fibre_length_rest : fibre length at rest [m] (bounds l_ce_opt, as in stage 1).
    base : every parameter value; ``base.F_max`` normalises both parts of the residual
        (a fixed weight; F_max itself is free).
    bounds : the dynamic parameters' bounds (default ``DYNAMIC_BOUNDS``); the static ones
        are stage 1's (:func:`problems.static.bounds`).
    dxi : bond-length grid spacing [h] of the simulations (default: the library's; the
        refinement pass uses ``DEFAULT_DXI / 2``, see :data:`REFINED_DXI`).
    solver : "ipopt" or "trf" (``estimation.SOLVERS``).
    """
    where = f"animal {animal}"
    dyn = dynamic_problem.dynamic_trials(trials, where)
    fl = static_problem.force_length_trials(trials, where)
    pw = base.pulse_width
    b = {**dict(bounds or DYNAMIC_BOUNDS), **static_problem.bounds(fl, fibre_length_rest, pw)}
    space = ParameterSpace.from_bounds({n: b[n] for n in NAMES})
    F = base.F_max
    residual = JointResidual(
        Eqn14Residual([tr.t for tr in dyn], [tr.force for tr in dyn], F),
        WindowResidual([tr.t for tr in fl], [tr.force for tr in fl],
                       [static_problem.windows(tr, pw) for tr in fl], F,
                       labels=[["passive", "active"]] * len(fl)))
    ratio = base.l_pee_slack / base.l_ce_opt
    base = base.replace(**space.clip({n: getattr(base, n) for n in space.names}))
    base = base.replace(l_pee_slack=ratio * base.l_ce_opt)
    label = f"animal {animal} joint" + ("" if dxi == DEFAULT_DXI else f", grid {dxi:g} h")
    return LeastSquaresProblem(label=label, trials=list(dyn) + list(fl),
                               residual=residual, base=base, space=space,
                               sens_names=tuple(n for g in SENS_GROUPS for n in g),
                               sens_groups=SENS_GROUPS,
                               ties={"l_pee_slack": ("l_ce_opt", ratio)},
                               ipopt=dict(ipopt or {}), dxi=float(dxi), solver=solver)


def starts(problem: LeastSquaresProblem, values: dict | None = None) -> np.ndarray:
    """One start: ``values`` over the base (default: the base, i.e. the alternation's
    end point)."""
    sp = problem.space
    v = {n: getattr(problem.base, n) for n in sp.names}
    v.update({n: x for n, x in (values or {}).items() if n in sp.names})
    return sp.to_z(sp.clip(v))[None, :]


def split_rmse(problem: LeastSquaresProblem, fit) -> tuple[float, float]:
    """(RMSE_rel of the dynamic trials, RMS static window-mean error), both in % of the
    fitted F_max, from the parts of the joint residual (normalised by the base's F_max)."""
    scale = problem.residual.dynamic.F_max / fit.params.F_max
    return fit.part_rmse["dynamic"] * scale, fit.part_rmse["static"] * scale
