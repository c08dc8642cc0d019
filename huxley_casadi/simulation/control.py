"""The time-step control of a collocation run (docs/numerics.md, "Time step"): its
tolerances, every step's error estimate over them, the growth of steps over several sample
intervals where the estimate allows, and what a grown step reports at the samples inside
it. The functions take the :class:`~.collocation_backend.CollocationBackend` whose run
they judge (``be``: its trial, grids, layout and options).
"""
from __future__ import annotations

import numpy as np

from .. import elements
from ..model import HuxleyModel
from ..parameters import Parameters
from . import dense
from .base import energy_rows
from .plan import group_intervals

#: the tolerances of the time step that ``simulate`` applies by default (a ``Simulator``
#: applies none unless given them; docs/numerics.md, "Time step"): a step whose local
#: error estimate (collocation.local_error) of the CE force exceeds ATOL_FORCE [F_max], or
#: of the attached mass exceeds RTOL_FLUX × the trial's mean detachment flux × the step
#: (so that the estimates summed over a trial stay within RTOL_FLUX of its detachment
#: integrals), is cut into (estimate / tolerance)^{1/3} steps (the estimate is O(dt³))
ATOL_FORCE = 2e-4
RTOL_FLUX = 0.2
#: a step in which the material points move farther than this [h] is cut (2σ: the rate
#: functions' smoothed kinks are crossed in more than one step). The local error estimate
#: does not see the error of an unloaded CE sweeping its bridges past the kinks behind a
#: slack SEE, which shows only once the SEE takes up force again (animal 5's force–length
#: trial at −1 mm: 7.9e-5 F_max against 4× finer steps with 4σ, 3.7e-5 with 2σ); the
#: multi-sample merge keeps its own bound (plan.MAX_DRIFT)
STEP_DRIFT = 0.1
#: the steps a one-off ``simulate`` may grow to [sample intervals] (its
#: ``samples_per_step``): a controlled run joins the sample intervals of its one-step-
#: per-sample run into steps of up to this many where the error estimate allows (docs/
#: numerics.md, "Time step")
GROWN_SAMPLES = 4
#: m intervals are joined where m³ × the largest error ratio of their one-sample steps
#: (the estimate is O(dt³)) stays below this; a grown step whose own ratio then exceeds 1
#: is split again
GROW_SAFETY = 0.5
#: a grown step may move the material points at most this many cells Δξ: the points
#: cross the rate functions' kinks at the rate |u|/Δξ, and the force carries a ripple at
#: that rate (part of the bond-length grid's error, docs/grid_convergence.md) that the
#: interpolation inside a step resolves only with several step ends per crossing (animal
#: 6's 4-Hz sinusoid, shortening at 0.015 h per sample: 4.3e-5 F_max at the inner samples
#: of two-sample steps, alternating in sign from step to step, while the step ends were
#: within 1.2e-5)
GROW_DRIFT_CELLS = 0.25
#: ... where the cross-bridge force |F_CE| at either end of the step exceeds this [F_max]:
#: the ripple scales with the attached population (3e-4 of F_CE in that case), so below
#: it a grown step keeps the drift bound of every step, :data:`STEP_DRIFT`
RIPPLE_FORCE = 0.02
#: the samples inside a grown step: their force from the cubic of l̃_CE through the step
#: ends around them (dense.inner_outputs) may lie at most this × atol_force from the one
#: from the quadratic (dense.lower_order), or the step is split
INNER_SAFETY = 0.05


def grown_layout(be, Y: np.ndarray, z_end: np.ndarray, z0: float, y0: np.ndarray, names,
                 params, substeps: np.ndarray):
    """The layout (substeps, joined) that joins the sample intervals of a run on one
    step per sample (outputs ``Y``, l̃_CE at the step ends ``z_end``, the outputs at the
    trial's start ``y0``) into steps of up
    to ``samples_per_step`` intervals where its error estimate allows
    (:func:`.plan.group_intervals` with :data:`GROW_SAFETY`), on top of the refinement
    ``substeps`` that the same run asks for; None when nothing grows. Only intervals
    of one step in both join, at samples with no stimulus edge and no step split there
    before, and not the trial's first (the predictor's rate is the step before's)."""
    k = be.samples_per_step
    if k < 2 or be.joined.any():
        return None
    one = (be.substeps == 1) & (substeps == 1)
    pos = np.concatenate([[0], np.cumsum(be.substeps)])[:-1]    # each interval's first step
    ratio = np.where(one, error_ratio(be, Y, names)[pos], np.inf)
    z = np.concatenate([[z0], z_end])
    drift = np.abs(np.diff(z))[pos] * params.s_opt / (2 * params.h)
    B = be.substeps.size
    Ub = be.trial.interval_inputs(be.base_grid, be.pulse_width)
    is_sample = np.zeros(B + 1, dtype=bool)
    is_sample[be.base_index] = True
    joinable = np.zeros(B + 1, dtype=bool)
    joinable[2:B] = (is_sample[2:B] & one[2:] & one[1:-1] & ~be.no_join[2:B]
                     & np.all(Ub[:2, 2:] == Ub[:2, 1:-1], axis=0))
    bound = grown_drift(be, Y, names, y0, params)[pos]
    joined = group_intervals(joinable, k, drift / bound, 1.0, ratio, GROW_SAFETY)
    return (substeps, joined) if joined.any() else None


def grown_drift(be, Y: np.ndarray, names, y0: np.ndarray, params) -> np.ndarray:
    """Per step of a run, how far a grown step there may move the material points [h]:
    :data:`GROW_DRIFT_CELLS` Δξ where |F_CE| at either of its ends exceeds
    :data:`RIPPLE_FORCE` F_max, else :data:`STEP_DRIFT`."""
    i = names.index("f_ce")
    f = np.abs(np.concatenate([[y0[HuxleyModel.OUTPUTS.index("f_ce")]], Y[i]]))
    active = np.maximum(f[:-1], f[1:]) > RIPPLE_FORCE * params.F_max
    return np.where(active, min(STEP_DRIFT, GROW_DRIFT_CELLS * be.dxi), STEP_DRIFT)


def inner_ratio(be, Y: np.ndarray, names, y0: np.ndarray, params) -> np.ndarray:
    """Per step, the interpolation indicator of the force at the samples inside it
    (the force from the cubic of l̃_CE against the one from the quadratic,
    :func:`dense.lower_order`) over :data:`INNER_SAFETY` × atol_force × F_max (0 for a
    step of one interval; infinite where its stretch has too few nodes)."""
    i = names.index("l_ce")
    t_nodes = be.grid[be.step_points]
    inner, step = inner_points(be)
    t, seg = be.grid[inner], dense.segments(be.Uplain)
    l_ce = np.concatenate([[y0[HuxleyModel.OUTPUTS.index("l_ce")]], Y[i]])[None, :]
    p = params.to_vector()
    F = see_force(be, dense.inner_outputs(t_nodes, l_ce, t, step, seg)[0], t, p)
    F3 = see_force(be, dense.lower_order(t_nodes, l_ce, t, step, seg)[0], t, p)
    atol = be.atol_force if be.atol_force is not None else ATOL_FORCE
    ind = np.nan_to_num(np.abs(F - F3), nan=np.inf) / (INNER_SAFETY * atol * params.F_max)
    ratio = np.zeros(Y.shape[1])
    np.maximum.at(ratio, step, ind)
    return ratio


def see_force(be, l_ce: np.ndarray, t: np.ndarray, p: np.ndarray) -> np.ndarray:
    """F_SEE(l_MTC(t) − l_CE) (docs/model.md §2) with l_MTC from the trial's spline."""
    P = dict(zip(Parameters.NAMES, p))
    return elements.see_force(be.trial.length_spline(t) - l_ce, P["F_max"],
                              P["l_see_slack"], P["eps_see"])


def inner_points(be) -> tuple[np.ndarray, np.ndarray]:
    """The points of :attr:`grid` inside the plain runs' steps, and their steps."""
    inner = np.setdiff1d(np.arange(be.grid.size), be.step_points, assume_unique=True)
    return inner, np.searchsorted(be.step_points, inner) - 1


def error_ratio(be, Y: np.ndarray, names) -> np.ndarray:
    """Per step, the local error estimate over its tolerance (the larger of force and
    attached mass, :data:`ATOL_FORCE`, :data:`RTOL_FLUX`); zeros for a stepper without
    the estimate (the force-output steps) or without tolerances."""
    ratio = np.zeros(Y.shape[1])
    if "err_force" not in names:
        return ratio
    if be.atol_force is not None:
        ratio = np.maximum(ratio, Y[names.index("err_force")] / be.atol_force)
    if be.rtol_flux is not None:
        dt = np.diff(be.grid[be.step_points])
        flux = Y[names.index("int_j1")] + Y[names.index("int_j2")]
        mean = np.sum(flux) / np.sum(dt)
        if mean > 0:
            ratio = np.maximum(ratio, Y[names.index("err_mass")] / (be.rtol_flux * mean * dt))
    return np.nan_to_num(ratio, nan=0.0, posinf=0.0)


def on_grid(be, Y: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The outputs ``Y`` of a run at its step ends (and the trial's start) on every
    point of :attr:`grid`. At the samples inside grown steps: the outputs interpolated
    (:func:`dense.inner_outputs`), except F_SEE and F_PEE, which are their elements'
    forces (docs/model.md §2) at the interpolated l_CE and the spline's l_MTC (exact
    through the elements' kinks at their slack lengths), γ, exact (Eqn 6 at the step's
    constant stimulus), and what follows from γ (``model.activation_outputs``);
    ``n_edge`` the larger of the step's ends; the cumulative integrals from the
    step's own and the rates at its ends (:func:`dense.inner_cumulative`), the
    energies from those. The reported residual there is the step ends' interpolated:
    the force balance is solved at the step ends."""
    O = HuxleyModel.OUTPUTS
    no = len(O)
    names = Parameters.NAMES
    P = dict(zip(names, p))
    inner, step = inner_points(be)
    t_nodes, t = be.grid[be.step_points], be.grid[inner]
    full = np.empty((Y.shape[0], be.grid.size))
    full[:, be.step_points] = Y
    out = dense.inner_outputs(t_nodes, Y[:no], t, step, dense.segments(be.Uplain))
    l_ce = out[O.index("l_ce")]
    out[O.index("force")] = see_force(be, l_ce, t, p)
    out[O.index("f_pee")] = elements.pee_force(l_ce, P["F_max"], P["l_pee_slack"],
                                               P["eps_pee"])
    e = O.index("n_edge")
    out[e] = np.maximum(Y[e, step], Y[e, step + 1])
    stim = be.Uplain[0, step]
    tau = elements.activation_tau(stim, P["tau_act"], P["tau_deact"])
    gamma = elements.gamma_after(Y[O.index("gamma"), step], stim, t - t_nodes[step], tau)
    # (rows of inputs: CasADi evaluates the function once per column)
    derived = be.model.activation_outputs(gamma[None, :], out[O.index("j1")][None, :],
                                          out[O.index("j2")][None, :], p)
    out[O.index("gamma")] = gamma
    for name, v in zip(("q", "p_cb", "p_act", "p_tot"), derived):
        out[O.index(name)] = np.asarray(v).ravel()
    full[:no, inner] = out
    # int_j1, int_j2, int_gamma: Hermite with their integrands at the ends; n_lost
    # (left at the step's end or inside it: not resolved) linear
    C = Y[no: no + 4]
    D = Y[[O.index("j1"), O.index("j2"), O.index("gamma")]]
    s = (t - t_nodes[step]) / (t_nodes[step + 1] - t_nodes[step])
    I = np.vstack([dense.inner_cumulative(t_nodes, C[:3], D, t, step),
                   C[3, step] + s * (C[3, step + 1] - C[3, step])])
    full[no:, inner] = np.vstack([I, energy_rows(I, p)])
    return full

