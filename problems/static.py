"""Stage 1 of docs/model.md §8: the static parameters from the force–length trials.

``F_max``, ``l_ce_opt`` (bounded to 0.9–1.1 × the fibre length at rest), ``l_see_slack``
and ``eps_pee`` are fitted to the active and passive force–length data of one animal: per
isometric tetanus, the *passive* force (mean before the first pulse) and the *active*
force (mean over the last ``PLATEAU`` s of the train), as the article does.

The model side is the full model, simulated trial by trial (not a steady-state formula).
This matters: a "fused" 100-Hz tetanus of 4-ms pulses does not reach q = 1. γ settles
near 0.6 (a 40 % duty cycle with τ_act < τ_deact), so q ≈ 0.9 for animal 1 and the
plateau is ≈ 0.9 · F_max · f_isom; a static fit that assumed q = 1 would put F_max ~10 %
low. The plateau depends on τ_act, τ_deact and κ, so the static fit holds the dynamic
parameters at their current estimate, and :func:`problems.procedure.identify_animal`
alternates stage 1 and stage 2 until the static parameters stop changing.

``l_pee_slack`` follows ``l_ce_opt`` (docs/model.md §9: l_PEE,0 = 1.0 · l_CE,opt) through a tie,
so its sensitivity enters the l_CE,opt column of the Jacobian. ::

    problem = prepare(animal, base)            # base: fixed + current dynamic values
    fit = estimation.fit(problem, starts(problem, animal, 4, seed=1))
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from huxley_casadi.cost import WindowResidual
from huxley_casadi.errors import UserError
from huxley_casadi.estimation import LeastSquaresProblem, ParameterSpace, sample_starts
from huxley_casadi.parameters import STATIC, Parameters
from huxley_casadi.trial import Trial

#: sensitivities computed in the static fit (one fixed tuple: it is compiled once)
SENS_NAMES = STATIC + ("l_pee_slack",)
#: averaging window at the end of each tetanus for the active force [s]
PLATEAU = 0.1
#: end the passive window this long before the first pulse [s]
PASSIVE_GUARD = 1e-3
#: bounds of l_ce_opt relative to the fibre length at rest (docs/model.md §8)
L_CE_OPT_RANGE = (0.9, 1.1)
#: bounds of F_max relative to the largest measured active plateau force
F_MAX_RANGE = (0.5, 3.0)
#: bounds of l_see_slack relative to the median l_MTC of the force–length trials
L_SEE_RANGE = (0.02, 0.6)
#: bounds of eps_pee (PEE strain at F_max)
EPS_PEE_RANGE = (0.15, 3.0)


def force_length_trials(trials: Sequence[Trial], where: str = "") -> list[Trial]:
    fl = [tr for tr in trials if tr.kind == "force_length"]
    if not fl:
        raise UserError(f"{where}: no force_length trials for the static fit")
    for tr in fl:
        if tr.force is None:
            raise UserError(f"{where}: trial {tr.name!r}: field 'force' missing (needed for the fit)")
        if tr.pulse_times.size == 0:
            raise UserError(f"{where}: trial {tr.name!r}: field 'pulse_times' is empty: a "
                            f"force–length trial needs a tetanus")
    return fl


def windows(tr: Trial, pulse_width: float, plateau: float = PLATEAU) -> list[tuple[float, float]]:
    """(passive, active) windows of one force–length trial [s]."""
    first, last = float(tr.pulse_times[0]), float(tr.pulse_times[-1]) + pulse_width
    passive = (float(tr.t[0]), first - PASSIVE_GUARD)
    active = (max(first, last - plateau), min(last, float(tr.t[-1])))
    for name, (a, b) in (("passive", passive), ("active", active)):
        if np.count_nonzero((tr.t >= a) & (tr.t <= b)) < 2:
            raise UserError(f"trial {tr.name!r}: the {name} window [{a:.4g}, {b:.4g}] s holds "
                            f"fewer than 2 samples")
    return [passive, active]


def measured_features(trials: Sequence[Trial], pulse_width: float):
    """Per trial the measured (passive, active) window means [N]."""
    out = []
    for tr in trials:
        (p0, p1), (a0, a1) = windows(tr, pulse_width)
        mp = (tr.t >= p0) & (tr.t <= p1)
        ma = (tr.t >= a0) & (tr.t <= a1)
        out.append((float(np.mean(tr.force[mp])), float(np.mean(tr.force[ma]))))
    return out


def bounds(trials: Sequence[Trial], fibre_length_rest: float, pulse_width: float) -> dict:
    """Documented bounds of the static parameters (SI), from the animal's data."""
    feats = measured_features(trials, pulse_width)
    f_act = max(a for _, a in feats)
    if not f_act > 0:
        raise UserError("force–length trials: no positive active force")
    l_mtc = float(np.median([np.median(tr.l_mtc) for tr in trials]))
    return {
        "F_max": (F_MAX_RANGE[0] * f_act, F_MAX_RANGE[1] * f_act),
        "l_ce_opt": (L_CE_OPT_RANGE[0] * fibre_length_rest, L_CE_OPT_RANGE[1] * fibre_length_rest),
        "l_see_slack": (L_SEE_RANGE[0] * l_mtc, L_SEE_RANGE[1] * l_mtc),
        "eps_pee": EPS_PEE_RANGE,
    }


def optimum_length_guess(trials: Sequence[Trial], pulse_width: float) -> float:
    """l_MTC,opt as the experimenter recorded it: the median of ``l_MTC − meta['offset']``
    (docs/experiment.md: lengths relative to l_MTC,opt), or, without offsets, the length of the
    strongest tetanus [m]."""
    offs = [(float(np.median(tr.l_mtc)) - float(tr.meta["offset"])) for tr in trials
            if isinstance(tr.meta.get("offset"), (int, float))]
    if offs:
        return float(np.median(offs))
    feats = measured_features(trials, pulse_width)
    return float(np.median(trials[int(np.argmax([a for _, a in feats]))].l_mtc))


def initial_guess(trials: Sequence[Trial], fibre_length_rest: float, base: Parameters) -> dict:
    """A data-driven start: F_max from the largest plateau (q ≈ 0.9 at 100 Hz), l_CE,opt =
    the fibre length at rest, l_SEE,0 from the optimum MTC length
    (``l_MTC,opt = l_CE,opt + l_SEE,0 (1 + ε_SEE)``), ε_PEE mid-range."""
    feats = measured_features(trials, base.pulse_width)
    f_act = max(a for _, a in feats)
    lce = fibre_length_rest
    l_opt = optimum_length_guess(trials, base.pulse_width)
    lsee = max((l_opt - lce) / (1.0 + base.eps_see), 0.05 * l_opt)
    return {"F_max": f_act / 0.9, "l_ce_opt": lce, "l_see_slack": lsee, "eps_pee": 0.6}


def prepare(trials: Sequence[Trial], fibre_length_rest: float, base: Parameters, *,
            animal="?", round_: int = 1, ipopt: dict | None = None,
            F_ref: float | None = None) -> LeastSquaresProblem:
    """The static problem of one animal.

    Parameters
    ----------
    trials : the animal's trials (those of kind "force_length" are used).
    fibre_length_rest : fibre length at rest [m] (bounds l_ce_opt).
    base : every other parameter value, including the current dynamic estimate.
    F_ref : normalising force of the residual [N] (default: the largest plateau / 0.9).
    """
    where = f"animal {animal}"
    fl = force_length_trials(trials, where)
    pw = base.pulse_width
    b = bounds(fl, fibre_length_rest, pw)
    space = ParameterSpace.from_bounds(b)
    guess = initial_guess(fl, fibre_length_rest, base)
    F_ref = float(F_ref if F_ref is not None else guess["F_max"])
    residual = WindowResidual([tr.t for tr in fl], [tr.force for tr in fl],
                              [windows(tr, pw) for tr in fl], F_ref,
                              labels=[["passive", "active"]] * len(fl))
    ratio = base.l_pee_slack / base.l_ce_opt
    # the start values of the base are irrelevant for the free ones; keep them in bounds
    base = base.replace(**space.clip({n: getattr(base, n) for n in space.names}))
    base = base.replace(l_pee_slack=ratio * base.l_ce_opt)
    return LeastSquaresProblem(label=f"animal {animal} static, round {round_}", trials=fl,
                               residual=residual, base=base, space=space,
                               sens_names=SENS_NAMES, ties={"l_pee_slack": ("l_ce_opt", ratio)},
                               ipopt=dict(ipopt or {}))


def starts(problem: LeastSquaresProblem, fibre_length_rest: float, n: int, seed: int,
           previous: dict | None = None) -> np.ndarray:
    """Start 0: ``previous`` (a warm start) or the data-driven guess; the others Sobol
    points in a box about the guess (F_max, l_SEE,0 ± 30 %, l_CE,opt over its bounds,
    ε_PEE 0.3–1.2)."""
    sp = problem.space
    fl = problem.trials
    guess = previous or initial_guess(fl, fibre_length_rest, problem.base)
    z = [sp.to_z(sp.clip(guess))]
    if n > 1:
        g = initial_guess(fl, fibre_length_rest, problem.base)
        box = {"F_max": (0.7 * g["F_max"], 1.3 * g["F_max"]),
               "l_ce_opt": dict(zip(sp.names, zip(sp.lower, sp.upper)))["l_ce_opt"],
               "l_see_slack": (0.7 * g["l_see_slack"], 1.3 * g["l_see_slack"]),
               "eps_pee": (0.3, 1.2)}
        z.extend(sample_starts(sp, n - 1, seed, box=box))
    return np.array(z)


def rmse_percent_fmax(fit_rmse_ref: float, F_ref: float, F_max: float) -> float:
    """RMSE of the window means in % of the fitted F_max, from the one in % of F_ref."""
    return fit_rmse_ref * F_ref / F_max
