"""Stage 2 of MODEL.md §8 (the dynamic parameters), and the per-animal procedure.

Stage 2 fits ``f1, g2, g3, tau_act, tau_deact, kappa`` to all sinusoidal and
force–frequency trials of one animal at once, minimising RMSE_rel (Eqn 14, normalised by
the animal's static F_max), as one IPOPT NLP over all trials (single shooting with exact
sensitivities, see :mod:`huxley_casadi.identification`), from several seeded Sobol
starts in :data:`~huxley_casadi.identification.DYNAMIC_START_BOX`.

:func:`identify_animal` runs the whole of MODEL.md §8 steps 1–2 for one animal:

1. stage 1 (:mod:`problems.static`) with the dynamic parameters at a literature prior
   (:data:`PRIOR`, the geometric mean of the article's Table 3);
2. stage 2 from ``n_starts`` starts with those static values — in this first round with
   ``F_max`` free as well (``free_F_max``, when more than one round is allowed), see below;
3. stage 1 again, with the dynamic estimate (the force–length plateau depends on τ_act,
   τ_deact and κ: a 100-Hz tetanus of 4-ms pulses reaches q ≈ 0.9, not 1), warm-started;
   when no static parameter differs by more than ``static_rtol`` from the values the last
   stage 2 assumed, the procedure stops, otherwise stage 2 is re-solved (F_max fixed at
   the static estimate) from the previous optimum (one start) and 3 repeats, at most
   ``max_rounds`` times;
4. with ``joint`` (opt-in, experimental; when more than one round is allowed): the alternation
   stops after round 2's stage 1, and all ten parameters are fitted together to every
   trial from that point (:mod:`problems.joint`, one start). The alternation alone settles
   where each stage is optimal given the other, which need not be the optimum of all the
   data (see problems/joint.py); the joint fit's values are the result, and the alternation
   serves as its start. It ends with a second pass on the grid of half the spacing
   (``joint_dxi``), from the first pass's optimum, with a small fixed IPOPT barrier
   (:data:`JOINT_REFINED_IPOPT`): on the default grid the cost along the valley is rippled
   on the scale of the well. With ``joint_single_pass`` the fit is that one pass
   alone, from the alternation's point (docs/identification.md §5). With both passes
   animals 1–5 of the virtual laboratory pass the acceptance (every static parameter
   within 0.65 %; the default procedure fails animal 2 at l_SEE,0 −4.97 %; docs/identification.md §5). Not the default yet:
   animals 6–9 are not run, and the second pass costs two ~10-min compiles on first use
   (4.5 GB for gcc); the fit itself peaks at about 2 GB per process
   (docs/benchmark_memory.md).

Why F_max is free in the first stage 2: the force–length plateau is ≈ F_max · q(γ_100Hz),
and q depends on τ_act, τ_deact and κ, so stage 1 with the prior dynamics puts F_max off
by the prior's error in q (virtual animal 1: +8.3 %). A stage 2 held at that F_max makes
up for it with the activation parameters (κ +54 %, τ_act −25 %, RMSE_rel 1.10 % against a
noise floor of 0.30 %; 2026-12-16), and the alternation that must then undo it is a
coordinate descent along the F_max–κ valley: slow, one expensive round after another.
Fitting F_max with the dynamic parameters once (its sensitivity is one more column of the
same forward sweep) lets the force–frequency trials, whose plateaus at several
frequencies trace q(γ), set the scale; later rounds hold F_max at the static estimate, so
the reported parameters are one consistent set.

Every stage's starts go through one :class:`~huxley_casadi.identification.Checkpoint`,
so a rerun of the same call resumes where it stopped.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from huxley_casadi.cost import Eqn14Residual
from huxley_casadi.errors import UserError
from huxley_casadi.grid import DEFAULT_DXI
from huxley_casadi.jit import compile_many
from huxley_casadi.identification import (DYNAMIC_BOUNDS, DYNAMIC_START_BOX, Checkpoint,
                                          FitResult, LeastSquaresProblem, ParameterSpace, fit,
                                          jsonable, sample_starts)
from huxley_casadi.parameter_sets import lemaire2025
from huxley_casadi.parameters import DYNAMIC, STATIC, Parameters
from huxley_casadi.simulation import step_recipes
from huxley_casadi.trial import Trial

from . import static as static_problem

#: trial kinds of the dynamic fit (MODEL.md §8 step 2)
KINDS = ("force_frequency", "sinusoid")
#: the sensitivities of the dynamic fit (one fixed tuple: compiled once)
SENS_NAMES = DYNAMIC
#: ... and of the first round's fit, where F_max is free too
SENS_NAMES_F_MAX = DYNAMIC + ("F_max",)
#: bounds of a free F_max in stage 2, relative to the static estimate
F_MAX_RANGE = (0.5, 2.0)
#: literature prior for the dynamic parameters: geometric mean of Table 3 over the animals
PRIOR = {n: float(np.exp(np.mean([np.log(row[j]) for row in lemaire2025.TABLE3.values()])))
         for j, n in enumerate(DYNAMIC)}
#: grid spacing [h] of the joint fit's refinement pass (problems/joint.py says why)
JOINT_REFINED_DXI = DEFAULT_DXI / 2
#: IPOPT options of that pass, which starts at the first pass's optimum. With the default
#: barrier (adaptive μ from 0.1) the bound terms' gradient outweighs the cost's near an
#: optimum, and the first iterations climb away along the flat directions (animal 2,
#: 2026-12-16: RMSE_rel 0.3028 → 0.3036 → 0.3041 %); a small fixed μ and no push away from
#: the bounds make it a plain (Gauss–Newton) line-search polish.
JOINT_REFINED_IPOPT = {"mu_strategy": "monotone", "mu_init": 1e-9, "bound_push": 1e-10,
                       "bound_frac": 1e-10}


def dynamic_trials(trials: Sequence[Trial], where: str = "") -> list[Trial]:
    dyn = [tr for tr in trials if tr.kind in KINDS]
    if not dyn:
        raise UserError(f"{where}: no sinusoid or force_frequency trials for the dynamic fit")
    for tr in dyn:
        if tr.force is None:
            raise UserError(f"{where}: trial {tr.name!r}: field 'force' missing (needed for the fit)")
    return dyn


def prepare(trials: Sequence[Trial], base: Parameters, *, animal="?", round_: int = 1,
            bounds: dict | None = None, ipopt: dict | None = None,
            free_F_max: bool = False, samples_per_step: int = 1) -> LeastSquaresProblem:
    """The dynamic problem of one animal: Eqn 14 over its sinusoid and force–frequency
    trials, normalised by ``base.F_max`` (the static estimate; a fixed weight, also when
    ``free_F_max`` lets F_max vary within :data:`F_MAX_RANGE` × it). ``samples_per_step``:
    see :class:`~huxley_casadi.identification.LeastSquaresProblem`."""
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


# ---------------------------------------------------------------------------------------
# the per-animal procedure
# ---------------------------------------------------------------------------------------
@dataclass
class AnimalFit:
    """Both stages of one animal, with the rounds of the static/dynamic alternation."""

    animal: object
    params: Parameters
    static: FitResult
    dynamic: FitResult
    rounds: list[dict] = field(default_factory=list)
    multistart: list = field(default_factory=list)   # the first dynamic round's starts
    joint: FitResult | None = None                   # the joint fit, when made
    fits: list = field(default_factory=list)         # every stage fit, in order
    options: dict = field(default_factory=dict)
    wall_time: float = 0.0
    static_rmse_fmax: float = math.nan     # static RMSE in % of the fitted F_max
    rmse_rel_final: float = math.nan       # RMSE_rel at params, in % of params.F_max

    @property
    def rmse_rel(self) -> float:
        """RMSE_rel (Eqn 14) of the reported parameters: the joint fit's, else stage 2's."""
        return self.rmse_rel_final if self.joint is not None else self.dynamic.rmse

    def to_dict(self) -> dict:
        """The result file's content (issue 4 §3 keys; provenance added by the caller)."""
        return jsonable(dict(
            animal=self.animal,
            static={n: getattr(self.params, n) for n in STATIC},
            dynamic={n: getattr(self.params, n) for n in DYNAMIC},
            rmse_rel=self.rmse_rel,
            static_rmse=self.static_rmse_fmax,
            starts=[dict(index=s.index, cost=s.cost, rmse_rel=s.rmse, status=s.status,
                         success=s.success, accepted=s.accepted, flagged=s.flagged,
                         failed=s.failed, iterations=s.iterations, wall_time=s.wall_time,
                         message=s.message, start=s.start, values=s.values)
                    for s in (self.multistart or self.dynamic.starts)],
            fim=self._fim(self.joint or self.dynamic),
            static_fim=self._fim(self.joint or self.static),
            parameters=self.params.to_dict(),
            rounds=self.rounds,
            stage1=self.static.to_dict(),
            stage2=self.dynamic.to_dict(),
            joint=self.joint.to_dict() if self.joint is not None else None,
            wall_time=self.wall_time,
        ))

    @staticmethod
    def _fim(f: FitResult):
        return f.identifiability.to_dict() if f.identifiability else None


def _max_rel_change(a: dict, b: dict) -> float:
    return max(abs(a[n] / b[n] - 1.0) for n in a)


def joint_options(joint: bool, joint_dxi: float | None, max_rounds: int,
                  single_pass: bool = False) -> tuple[bool, float | None, bool]:
    """(joint, joint_dxi, single_pass) as :func:`identify_animal` applies them: the joint
    fit follows round 2's stage 1, so it needs more than one round; its second pass needs
    the joint fit and a spacing other than 0 (None: no second pass); a single pass needs
    that second pass's grid."""
    joint = bool(joint and max_rounds > 1)
    joint_dxi = float(joint_dxi) if joint and joint_dxi else None
    return joint, joint_dxi, bool(single_pass and joint_dxi is not None)


def compile_steps(*, free_F_max: bool = True, max_rounds: int = 4, joint: bool = False,
                  joint_dxi: float | None = JOINT_REFINED_DXI, jobs: int | None = None,
                  progress=None, samples_per_step: int = 1,
                  joint_single_pass: bool = False) -> list[str]:
    """Compile side by side the collocation steps that :func:`identify_animal` with these
    options will load (``simulation.precompile``): the step and the sensitivity steps of
    stage 1, of stage 2 (with F_max free or not) and, with ``joint``, both groups of the
    joint fit on its refinement grid (first: they take gcc longest, ~10 min each).
    ``samples_per_step`` > 1: stage 2's steps are those over several samples.
    ``joint_single_pass`` (with a ``joint_dxi``): no joint pass on the default grid, so
    not its dynamic step of one sample per step.
    Returns the names of the functions compiled (none when the cache holds them)."""
    stage2 = [SENS_NAMES_F_MAX if free_F_max and max_rounds > 1 else SENS_NAMES]
    if max_rounds > 1:
        stage2.append(SENS_NAMES)       # later rounds' stage 2
    joint, joint_dxi, joint_single_pass = joint_options(joint, joint_dxi, max_rounds,
                                                        joint_single_pass)
    per_sample = [static_problem.SENS_NAMES]        # stage 1 and the joint fit
    if joint and not joint_single_pass:
        per_sample.append(SENS_NAMES)
    recipes = []
    if joint_dxi is not None:
        recipes += step_recipes((SENS_NAMES, static_problem.SENS_NAMES), joint_dxi)
    if samples_per_step > 1:           # (without its plain step: the one below)
        recipes += step_recipes(stage2, DEFAULT_DXI, samples_per_step=samples_per_step)[:-1]
    else:
        per_sample = stage2 + per_sample
    recipes += step_recipes(list(dict.fromkeys(map(tuple, per_sample))), DEFAULT_DXI)
    return compile_many(recipes, jobs=jobs, progress=progress)


def identify_animal(trials: Sequence[Trial], fibre_length_rest: float, *, animal="?",
                    base: Parameters | None = None, n_starts: int = 4, n_static_starts: int = 4,
                    seed: int = 0, workers: int = 1, scheduler: str | None = None,
                    checkpoint: Checkpoint | None = None, max_rounds: int = 4,
                    static_rtol: float = 1e-3, prior: dict | None = None,
                    free_F_max: bool = True, joint: bool = False,
                    joint_dxi: float | None = JOINT_REFINED_DXI, ipopt: dict | None = None,
                    progress: bool = False, stream=None, samples_per_step: int = 1,
                    refine_solver: str = "ipopt", joint_single_pass: bool = False) -> AnimalFit:
    """MODEL.md §8 steps 1–2 for one animal (see the module docstring).

    Parameters
    ----------
    trials : the animal's trials (force_length for stage 1; sinusoid and force_frequency
        for stage 2; others are ignored).
    fibre_length_rest : [m], bounds l_ce_opt to 0.9–1.1 × it.
    base : the fixed parameter values (default: MODEL.md §9, ``Parameters()``).
    n_starts, n_static_starts : starts of stage 2 (first round) and of stage 1 (first
        round); later rounds are warm-started from the previous optimum.
    seed : seeds the Sobol starts (stage 1 uses ``seed``, stage 2 ``seed + 1``).
    workers, scheduler : processes for the starts, or a Dask scheduler address.
    checkpoint : finished starts are read from and written to it.
    max_rounds, static_rtol : the stage 1 / stage 2 alternation.
    prior : the dynamic values stage 1 first assumes (default :data:`PRIOR`).
    free_F_max : fit F_max with the dynamic parameters in the first stage 2 (only when
        ``max_rounds`` > 1: a later stage 1 and stage 2 must bring the set back to the
        static F_max).
    joint : end with the joint fit of all parameters after round 2's stage 1 (only when
        ``max_rounds`` > 1).
    joint_dxi : grid spacing [h] of the joint fit's refinement pass, from the first pass's
        optimum (default ``DEFAULT_DXI / 2``; None or 0 skips it). See problems/joint.py.
    samples_per_step : stage 2's sensitivity passes step over up to this many samples
        where that keeps the force within ``simulation.MERGE_FORCE_TOL`` (stage 1 and the
        joint fit step once per sample). See docs/numerics.md.
    refine_solver : the solver of the joint fit's refinement pass: "ipopt" or "trf"
        (Gauss–Newton in a trust region, ``identification.SOLVERS``; it takes the step
        from the first pass's optimum whole).
    joint_single_pass : with a ``joint_dxi``, fit once, on that grid with ``refine_solver``,
        from round 2's stage 1 (no first pass on the default grid; docs/identification.md
        §5, "One pass on Δξ = 0.0375 h").
    """
    t0 = time.perf_counter()
    base = base or Parameters()
    dyn = dict(prior or PRIOR)
    ckpt = checkpoint or Checkpoint(None)
    free_F_max = bool(free_F_max and max_rounds > 1)
    joint, joint_dxi, joint_single_pass = joint_options(joint, joint_dxi, max_rounds,
                                                        joint_single_pass)
    opts = dict(n_starts=n_starts, n_static_starts=n_static_starts, seed=seed,
                max_rounds=max_rounds, static_rtol=static_rtol, prior=dyn,
                free_F_max=free_F_max, joint=joint, ipopt=ipopt or {})
    if joint_dxi is not None:      # (only then: results made without it keep their options)
        opts["joint_dxi"] = joint_dxi
    if samples_per_step != 1:      # (likewise)
        opts["samples_per_step"] = int(samples_per_step)
    if joint_dxi is not None and refine_solver != "ipopt":     # (likewise)
        opts["refine_solver"] = refine_solver
    if joint_single_pass:                                         # (likewise)
        opts["joint_single_pass"] = True
    rounds: list[dict] = []
    static_vals = None      # the static values the last stage 2 assumed
    sfit = dfit = None
    multistart = None
    fits: list[FitResult] = []
    kw = dict(workers=workers, scheduler=scheduler, checkpoint=ckpt, progress=progress,
              stream=stream)
    for k in range(1, max_rounds + 1):
        # stage 1 with the current dynamic values
        sb = base.replace(**dyn)
        sp = static_problem.prepare(trials, fibre_length_rest, sb, animal=animal, round_=k,
                                    ipopt=ipopt)
        z_s = static_problem.starts(sp, fibre_length_rest, n_static_starts if k == 1 else 1,
                                    seed, previous=static_vals)
        sfit = fit(sp, z_s, **kw)
        fits.append(sfit)
        new_static = {n: sfit.values[n] for n in STATIC}
        change = math.inf if static_vals is None else _max_rel_change(new_static, static_vals)
        rounds.append(dict(round=k, stage="static", values=new_static, rmse=sfit.rmse,
                           max_rel_change=change, wall_time=sfit.wall_time))
        if dfit is not None and (change <= static_rtol or joint):
            break
        # stage 2 with those static values (F_max free in the first round, see above)
        free = free_F_max and dfit is None
        db = sfit.params
        dp = prepare(trials, db, animal=animal, round_=k, ipopt=ipopt, free_F_max=free,
                     samples_per_step=samples_per_step)
        z_d = starts(dp, n_starts, seed + 1, previous=None if dfit is None else dfit.values)
        dfit = fit(dp, z_d, **kw)
        fits.append(dfit)
        if multistart is None:
            multistart = dfit.starts
        dyn = {n: dfit.values[n] for n in DYNAMIC}
        static_vals = {**new_static, "F_max": dfit.params.F_max}
        rounds.append(dict(round=k, stage="dynamic", values=dyn, F_max=dfit.params.F_max,
                           F_max_free=free, rmse_rel=dfit.rmse, wall_time=dfit.wall_time))
    if joint:
        from . import joint as joint_problem      # (it builds on this module)

        start_params, start_values = sfit.params.replace(**dyn), None
        passes = [] if joint_single_pass else [(DEFAULT_DXI, "joint", dict(ipopt or {}), "ipopt")]
        if joint_dxi is not None:
            passes.append((joint_dxi, f"joint, grid {joint_dxi:g} h",
                           {**JOINT_REFINED_IPOPT, **(ipopt or {})}, refine_solver))
        for dxi, stage, opt, solver in passes:
            jp = joint_problem.prepare(trials, fibre_length_rest, start_params, animal=animal,
                                       ipopt=opt, dxi=dxi, solver=solver)
            jfit = fit(jp, joint_problem.starts(jp, start_values), **kw)
            fits.append(jfit)
            rmse_rel, static_rmse = joint_problem.split_rmse(jp, jfit)
            before = start_values or {n: getattr(jp.base, n) for n in STATIC}
            rounds.append(dict(round=k, stage=stage,
                               values={n: jfit.values[n] for n in joint_problem.NAMES},
                               F_max=jfit.params.F_max, rmse_rel=rmse_rel,
                               static_rmse=static_rmse, dxi=jp.dxi,
                               max_rel_change=_max_rel_change(
                                   {n: jfit.values[n] for n in STATIC},
                                   {n: before[n] for n in STATIC}),
                               wall_time=jfit.wall_time))
            # the next pass starts at this optimum (its base, whose F_max normalises the
            # residual, stays the same)
            start_values = {n: jfit.values[n] for n in joint_problem.NAMES}
        return AnimalFit(animal=animal, params=jfit.params, static=sfit, dynamic=dfit,
                         rounds=rounds, multistart=multistart, fits=fits, options=opts,
                         wall_time=time.perf_counter() - t0, static_rmse_fmax=static_rmse,
                         joint=jfit, rmse_rel_final=rmse_rel)
    # the last static round moved by at most static_rtol: its values stand, with the
    # dynamic values fitted under the previous (practically equal) ones
    params = sfit.params.replace(**dyn)
    return AnimalFit(animal=animal, params=params, static=sfit, dynamic=dfit, rounds=rounds,
                     multistart=multistart, fits=fits, options=opts, wall_time=time.perf_counter() - t0,
                     static_rmse_fmax=static_problem.rmse_percent_fmax(
                         sfit.rmse, sp.residual.F_ref, params.F_max))
