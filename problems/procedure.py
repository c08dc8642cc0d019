"""One animal's identification: docs/model.md §8 steps 1–2, stage by stage.

:func:`identify_animal` runs, with the options of an
:class:`~huxley_casadi.problems.settings.IdentifySettings`:

1. stage 1 (:mod:`problems.static`) with the dynamic parameters at a literature prior
   (:data:`problems.dynamic.PRIOR`, the geometric mean of the article's Table 3);
2. stage 2 (:mod:`problems.dynamic`) from ``starts`` starts with those static values — in
   this first round with ``F_max`` free as well (``free_F_max``, with more than one
   round), see below;
3. stage 1 again, with the dynamic estimate (the force–length plateau depends on τ_act,
   τ_deact and κ: a 100-Hz tetanus of 4-ms pulses reaches q ≈ 0.9, not 1), warm-started;
   when no static parameter differs by more than ``static_rtol`` from the values the last
   stage 2 assumed, the procedure stops, otherwise stage 2 is re-solved (F_max fixed at
   the static estimate) from the previous optimum (one start) and 3 repeats, at most
   ``max_rounds`` times;
4. with ``joint`` (with more than one round): the alternation stops after round 2's
   stage 1, and all ten parameters are fitted together to every trial from that point
   (:mod:`problems.joint`, one start). The alternation alone settles where each stage is
   optimal given the other, which need not be the optimum of all the data; the joint
   fit's values are the result, and the alternation serves as its start. By default the
   joint fit is one pass on the grid of half the spacing (``joint_dxi``) by trust-region
   least squares; without ``joint_single_pass`` it is a first pass on the default grid
   with IPOPT and a second, from the first's optimum, on the refined grid with a small
   fixed IPOPT barrier (:data:`JOINT_REFINED_IPOPT`) or the ``refine_solver``.

Why F_max is free in the first stage 2: the force–length plateau is ≈ F_max · q(γ_100Hz),
and q depends on τ_act, τ_deact and κ, so stage 1 with the prior dynamics puts F_max off
by the prior's error in q (virtual animal 1: +8.3 %). A stage 2 held at that F_max makes
up for it with the activation parameters, and the alternation that must then undo it is a
coordinate descent along the F_max–κ valley: slow, one expensive round after another.
Fitting F_max with the dynamic parameters once (its sensitivity is one more column of the
same forward sweep) lets the force–frequency trials, whose plateaus at several
frequencies trace q(γ), set the scale; later rounds hold F_max at the static estimate, so
the reported parameters are one consistent set.

Every stage's starts go through one :class:`~huxley_casadi.estimation.Checkpoint`, so a
rerun of the same call resumes where it stopped.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Sequence

from huxley_casadi.estimation import Checkpoint, FitResult, fit
from huxley_casadi.estimation.options import IPOPT_OPTIONS, TRF_MAX_NFEV
from huxley_casadi.grid import DEFAULT_DXI
from huxley_casadi.jit import compile_many
from huxley_casadi.parameters import DYNAMIC, STATIC, Parameters
from huxley_casadi.records import jsonable
from huxley_casadi.simulation import step_recipes
from huxley_casadi.trial import Trial

from . import dynamic as dynamic_problem
from . import joint as joint_problem
from . import static as static_problem
from .settings import IdentifySettings

#: IPOPT options of the joint fit's refinement pass, which starts at the first pass's
#: optimum. With the default barrier (adaptive μ from 0.1) the bound terms' gradient
#: outweighs the cost's near an optimum, and the first iterations climb away along the
#: flat directions; a small fixed μ and no push away from the bounds make it a plain
#: (Gauss–Newton) line-search polish.
JOINT_REFINED_IPOPT = {"mu_strategy": "monotone", "mu_init": 1e-9, "bound_push": 1e-10,
                       "bound_frac": 1e-10}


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
        """The result file's content (docs/identification.md; provenance added by the
        caller). The energetic costs are not identified here: ``parameters`` leaves them
        out."""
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
            parameters=self.params.to_dict(known_only=True),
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


def compile_steps(settings: IdentifySettings | None = None, *, jobs: int | None = None,
                  progress=None) -> list[str]:
    """Compile side by side the collocation steps that :func:`identify_animal` with these
    settings will load (``simulation.precompile``): the step and the sensitivity steps of
    stage 1, of stage 2 (with F_max free or not) and, with the joint fit, both groups of
    it on its refinement grid (first: they take gcc longest). ``samples_per_step`` > 1:
    stage 2's steps are those over several samples. A single joint pass needs no joint
    dynamic step of one sample per step on the default grid.
    Returns the names of the functions compiled (none when the cache holds them)."""
    s = settings or IdentifySettings()
    a = s.applied()
    stage2 = [dynamic_problem.SENS_NAMES_F_MAX if s.free_F_max and s.max_rounds > 1
              else dynamic_problem.SENS_NAMES]
    if s.max_rounds > 1:
        stage2.append(dynamic_problem.SENS_NAMES)       # later rounds' stage 2
    per_sample = [static_problem.SENS_NAMES]            # stage 1 and the joint fit
    if a.joint and not a.joint_single_pass:
        per_sample.append(dynamic_problem.SENS_NAMES)
    recipes = []
    if a.joint_dxi is not None:
        recipes += step_recipes((dynamic_problem.SENS_NAMES, static_problem.SENS_NAMES),
                                a.joint_dxi)
    if s.samples_per_step > 1:           # (without its plain step: the one below)
        recipes += step_recipes(stage2, DEFAULT_DXI, samples_per_step=s.samples_per_step)[:-1]
    else:
        per_sample = stage2 + per_sample
    recipes += step_recipes(list(dict.fromkeys(map(tuple, per_sample))), DEFAULT_DXI)
    return compile_many(recipes, jobs=jobs, progress=progress)


def planned_stages(settings: IdentifySettings | None = None) -> list[tuple[str, int, int]]:
    """The fits :func:`identify_animal` runs at most with these settings, in order, as
    ``(label, starts, max_iter)`` (the progress display's budget, huxley_casadi.progress):
    stage 1 and stage 2 of every round (stage 1 alone in round 2 with the joint fit), then
    the joint passes. The alternation may stop after fewer rounds. ``max_iter`` is the
    settings' IPOPT limit, or the trust-region solver's evaluation limit."""
    s = settings or IdentifySettings()
    a = s.applied()
    ipopt_iter = int(s.max_iter or IPOPT_OPTIONS["max_iter"])
    out = []
    for k in range(1, s.max_rounds + 1):
        out.append((f"static, round {k}", s.static_starts if k == 1 else 1, ipopt_iter))
        if k > 1 and a.joint:
            break
        out.append((f"dynamic, round {k}", s.starts if k == 1 else 1, ipopt_iter))
    if a.joint:
        if not a.joint_single_pass:
            out.append(("joint", 1, ipopt_iter))
        if a.joint_dxi is not None:
            out.append((f"joint, grid {a.joint_dxi:g} h", 1,
                        TRF_MAX_NFEV if a.refine_solver == "trf" else ipopt_iter))
    return out


def identify_animal(trials: Sequence[Trial], fibre_length_rest: float,
                    settings: IdentifySettings | None = None, *, animal="?",
                    base: Parameters | None = None, prior: dict | None = None,
                    checkpoint: Checkpoint | None = None, progress: bool = False,
                    stream=None) -> AnimalFit:
    """docs/model.md §8 steps 1–2 for one animal (see the module docstring).

    Parameters
    ----------
    trials : the animal's trials (force_length for stage 1; sinusoid, force_frequency
        and ramp for stage 2, ``problems.dynamic.KINDS``; others are ignored).
    fibre_length_rest : [m], bounds l_ce_opt to 0.9–1.1 × it.
    settings : the procedure (default: ``IdentifySettings()``, the command line's).
    base : the fixed parameter values (default: docs/model.md §9, ``Parameters()``).
    prior : the dynamic values stage 1 first assumes (default
        :data:`problems.dynamic.PRIOR`).
    checkpoint : finished starts are read from and written to it.
    progress, stream : progress lines of the fits, to ``stream`` (default stderr).
    """
    t0 = time.perf_counter()
    s = (settings or IdentifySettings()).validate()
    a = s.applied()
    base = base or Parameters()
    dyn = dict(prior or dynamic_problem.PRIOR)
    ckpt = checkpoint or Checkpoint(None)
    ipopt = s.ipopt
    opts = s.recorded_options(dyn)
    rounds: list[dict] = []
    static_vals = None      # the static values the last stage 2 assumed
    sfit = dfit = None
    multistart = None
    fits: list[FitResult] = []
    kw = dict(workers=s.workers, scheduler=s.scheduler, checkpoint=ckpt, progress=progress,
              stream=stream)
    for k in range(1, s.max_rounds + 1):
        # stage 1 with the current dynamic values
        sb = base.replace(**dyn)
        sp = static_problem.prepare(trials, fibre_length_rest, sb, animal=animal, round_=k,
                                    ipopt=ipopt)
        z_s = static_problem.starts(sp, fibre_length_rest, s.static_starts if k == 1 else 1,
                                    s.seed, previous=static_vals)
        sfit = fit(sp, z_s, **kw)
        fits.append(sfit)
        new_static = {n: sfit.values[n] for n in STATIC}
        change = math.inf if static_vals is None else _max_rel_change(new_static, static_vals)
        rounds.append(dict(round=k, stage="static", values=new_static, rmse=sfit.rmse,
                           max_rel_change=change, wall_time=sfit.wall_time))
        if dfit is not None and (change <= s.static_rtol or a.joint):
            break
        # stage 2 with those static values (F_max free in the first round, see above)
        free = a.free_F_max and dfit is None
        dp = dynamic_problem.prepare(trials, sfit.params, animal=animal, round_=k, ipopt=ipopt,
                                     free_F_max=free, samples_per_step=s.samples_per_step)
        z_d = dynamic_problem.starts(dp, s.starts, s.seed + 1,
                                     previous=None if dfit is None else dfit.values)
        dfit = fit(dp, z_d, **kw)
        fits.append(dfit)
        if multistart is None:
            multistart = dfit.starts
        dyn = {n: dfit.values[n] for n in DYNAMIC}
        static_vals = {**new_static, "F_max": dfit.params.F_max}
        rounds.append(dict(round=k, stage="dynamic", values=dyn, F_max=dfit.params.F_max,
                           F_max_free=free, rmse_rel=dfit.rmse, wall_time=dfit.wall_time))
    common = dict(animal=animal, static=sfit, dynamic=dfit, rounds=rounds,
                  multistart=multistart, fits=fits, options=opts)
    if a.joint:
        jfit, rmse_rel, static_rmse = _joint(trials, fibre_length_rest, sfit.params.replace(**dyn),
                                             a, ipopt, animal, k, rounds, fits, kw)
        return AnimalFit(params=jfit.params, wall_time=time.perf_counter() - t0,
                         static_rmse_fmax=static_rmse, joint=jfit, rmse_rel_final=rmse_rel,
                         **common)
    # the last static round moved by at most static_rtol: its values stand, with the
    # dynamic values fitted under the previous (practically equal) ones
    params = sfit.params.replace(**dyn)
    return AnimalFit(params=params, wall_time=time.perf_counter() - t0,
                     static_rmse_fmax=static_problem.rmse_percent_fmax(
                         sfit.rmse, sp.residual.F_ref, params.F_max), **common)


def _joint(trials, fibre_length_rest, start_params: Parameters, a, ipopt: dict, animal,
           k: int, rounds: list, fits: list, kw: dict):
    """The joint fit's passes from ``start_params`` (step 4 of the module docstring);
    appends each pass to ``rounds`` and ``fits``. Returns (the last pass's fit, its
    RMSE_rel [%], its static RMSE [% F_max])."""
    start_values = None
    passes = [] if a.joint_single_pass else [(DEFAULT_DXI, "joint", dict(ipopt), "ipopt")]
    if a.joint_dxi is not None:
        passes.append((a.joint_dxi, f"joint, grid {a.joint_dxi:g} h",
                       {**JOINT_REFINED_IPOPT, **ipopt}, a.refine_solver))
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
    return jfit, rmse_rel, static_rmse
