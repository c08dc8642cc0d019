"""The collocation path of a simulation: Radau IIA on a moving bond-length window
(``collocation.RadauStepper`` / ``collocation_loop.LoopStepper``), the steps
``mapaccum``-ed over the trial's integration grid, with adaptive substeps, a fast and a
robust stepper tier, and compiled forward sensitivities (optionally over several samples
per step: :mod:`.plan`).
"""
from __future__ import annotations

import copy

import casadi as ca
import numpy as np

from .. import elements
from ..collocation import _TAIL, STEP_INTEGRALS, RadauStepper
from ..grid import BondGrid
from ..model import HuxleyModel
from ..parameters import Parameters
from ..trial import Trial
from . import control as ctl
from .base import Backend, cumulative_rows
from .control import ATOL_FORCE, RTOL_FLUX, STEP_DRIFT
from .plan import MAX_DRIFT, MergePlan, force_rows, step_cubic
from .result import RESIDUAL_TOL, SimulationError
from .steps import (CHORD_ITERATIONS, NEWTON_ITERATIONS, _run_chunked, _sens_trajectory,
                    _stepper, _trajectory)

#: a Newton residual (× F_max) above this is divergence, cured by shorter steps; below it
#: the next stepper tier (more iterations) is tried
DIVERGED = 1e-5
MAX_PASSES = 8
MAX_SUBSTEPS = 512


def substep_grid(g: np.ndarray, substeps: np.ndarray) -> np.ndarray:
    """The times of ``g`` with interval i cut into ``substeps[i]`` equal steps: the points
    of ``np.linspace(g[i], g[i + 1], m + 1)[:-1]``, bit for bit (k·(Δ/m) + g[i], linspace's
    arithmetic), then g[-1] (test). Written out over all intervals at once: one call of
    linspace per interval would make building a Simulator take ≈ 50 ms per trial of
    animal 9 (1.4 s for its 27 dynamic trials, against 0.05 s)."""
    m = np.asarray(substeps, dtype=int)
    base = np.repeat(np.arange(m.size), m)
    k = np.arange(base.size) - np.repeat(np.cumsum(m) - m, m)
    step = (g[1:] - g[:-1]) / m
    return np.concatenate([k * step[base] + g[base], g[-1:]])


def _copy_plan(plan: MergePlan | None) -> MergePlan | None:
    """A copy of ``plan`` that its original's later changes leave alone (its arrays are
    replaced when they change, except ``cuts``, which is changed in place)."""
    if plan is None:
        return None
    c = copy.copy(plan)
    if c.cuts is not None:
        c.cuts = c.cuts.copy()
    return c


class CollocationBackend(Backend):
    """A trial's collocation runs and sensitivity passes (the options are
    :class:`~huxley_casadi.simulation.Simulator`'s).

    ``substeps[i]``: the equal steps base interval i is integrated in (refined where a
    step moved the material points too far or Newton failed, and kept for later runs until
    :meth:`reset`); ``Ustep`` the steps' inputs; ``settled``: a run succeeded with the fast
    stepper; ``plan``: the multi-sample steps of the sensitivity passes (None for one sample
    per step)."""

    method = "collocation"

    def __init__(self, trial: Trial, pulse_width: float, *, dxi: float, x_lo: float,
                 x_hi: float, max_shift: int, newton: str, jit: bool, samples_per_step: int,
                 layout: str, atol_force: float | None = ATOL_FORCE,
                 rtol_flux: float | None = RTOL_FLUX):
        super().__init__(trial, pulse_width, dxi, x_lo, x_hi)
        self.atol_force, self.rtol_flux = atol_force, rtol_flux
        self.max_shift, self.newton, self.jit = max_shift, newton, jit
        self.samples_per_step, self.layout = samples_per_step, layout
        self._n_window = BondGrid(dxi, x_lo, x_hi).n_points
        self.stepper = self._get_stepper(newton)
        self.model = self.stepper.model
        self.reset()

    def reset(self):
        """The adaptive state of a new backend: one step per base interval, no tier
        settled, a new multi-sample plan (what earlier runs refined is forgotten)."""
        self.plan = (MergePlan(self.trial, self.pulse_width, self.base_grid, self.base_index,
                               self.samples_per_step) if self.samples_per_step > 1 else None)
        self.settled = False
        # the time step's accuracy control is applied at the first plain run only (_run)
        self.controlled = False
        # base points where a grown step had to be split: never inside a step again
        self.no_join = np.zeros(self.base_grid.size, dtype=bool)
        self.set_substeps(np.ones(self.base_grid.size - 1, dtype=int))

    def adaptive_state(self) -> tuple:
        """What :meth:`reset` forgets (substeps, joined, settled, plan, controlled), for
        :meth:`set_adaptive_state`; later runs do not change it."""
        return (self.substeps, self.joined, self.no_join, self.settled,
                _copy_plan(self.plan), self.controlled)

    def set_adaptive_state(self, state: tuple):
        substeps, joined, no_join, self.settled, plan, self.controlled = state
        self.plan = _copy_plan(plan)
        self.no_join = no_join.copy()
        self.set_substeps(substeps, joined)

    # -- steppers and the time grid -----------------------------------------------------
    def _get_stepper(self, newton: str) -> RadauStepper:
        return _stepper(self._n_window, self.dxi, self.x_lo, self.max_shift, newton,
                        "all", NEWTON_ITERATIONS, CHORD_ITERATIONS, 1, self.layout)

    @property
    def sens_stepper(self) -> RadauStepper:
        """The stepper of the sensitivity passes: force outputs only (the energetics
        outputs are neither needed nor differentiated)."""
        return _stepper(self._n_window, self.dxi, self.x_lo, self.max_shift, "unrolled",
                        "force", self.stepper.iterations, self.stepper.chord,
                        self.samples_per_step, self.layout)

    def _tiers(self):
        """Steppers tried in turn: fast (``NEWTON_ITERATIONS`` Newton iterations, and
        extra ones on the steps that need them), robust (CasADi rootfinder)."""
        if self.stepper.newton == "rootfinder":
            return [self.stepper]
        return [self.stepper, self._get_stepper("rootfinder")]

    def set_substeps(self, substeps: np.ndarray, joined: np.ndarray | None = None):
        """Integrate base interval i in ``substeps[i]`` equal steps and, in plain runs,
        join the two intervals at every base point ``joined`` (where both are one step)
        into one step; the outputs stay on every point of :attr:`grid`.

        ``Ustep``: the inputs of one step per interval of :attr:`grid` (what the
        sensitivity passes and the symbolic outputs step on); ``step_points``: the points
        of :attr:`grid` where the plain runs' steps end, and ``Uplain`` their inputs."""
        self.substeps = np.asarray(substeps, dtype=int)
        self.grid = substep_grid(self.base_grid, self.substeps)
        starts = np.concatenate([[0], np.cumsum(self.substeps)])
        self.sample_index = starts[self.base_index]
        self.U = self.trial.interval_inputs(self.grid, self.pulse_width)
        Ustep = self.U.copy()
        Ustep[2] = np.diff(self.grid)   # (stim, xb, dt, a0..a3)
        self.Ustep = Ustep
        B = self.substeps.size
        j = np.zeros(B + 1, dtype=bool) if joined is None else np.array(joined, dtype=bool)
        one = self.substeps == 1
        j[1:B] &= one[1:] & one[:-1]
        j[0] = j[B] = False
        self.joined = j
        keep = np.ones(self.grid.size, dtype=bool)
        keep[starts[j]] = False
        self.step_points = np.flatnonzero(keep)
        if not j.any():
            self.Uplain = self.Ustep
            return
        sg = self.grid[self.step_points]
        U = self.trial.interval_inputs(sg, self.pulse_width)
        U[2] = np.diff(sg)
        grown = np.diff(self.step_points) > 1
        U[3:7, grown] = step_cubic(self.trial.length_spline, sg[:-1][grown], U[2, grown])
        self.Uplain = U

    def _refinement(self, z_end: np.ndarray, Y: np.ndarray, z0: float, stepper,
                    params, control: bool = False, y0: np.ndarray | None = None):
        """The next layout (substeps, joined) where a step moved the material points
        farther than :data:`MAX_DRIFT` (the rates are not resolved), Newton did not
        converge or the window lagged; None when every step is fine. ``z_end``: l̃_CE at
        the end of every step, ``Y`` the step outputs. With ``control``, also where the
        local error estimate exceeds its tolerance (:func:`.control.error_ratio`), the
        points moved farther than :data:`STEP_DRIFT` or, in a grown step, farther than
        :func:`.control.grown_drift` allows or the samples inside are not resolved
        (:func:`.control.inner_ratio`; ``y0``: the outputs at the trial's start). A grown
        step that fails any of these is split into its sample intervals for good
        (``no_join``); an interval of one step is cut into substeps."""
        names = stepper.output_names
        z = np.concatenate([[z0], z_end])
        drift = np.abs(np.diff(z)) * params.s_opt / (2 * params.h)      # units of h
        nres = Y[names.index("newton_res")]
        lag = Y[names.index("lag")]
        # a diverged Newton (not one converging slowly at a kink) or a lagging window: the
        # step is too long for the motion
        failed = ~(nres <= DIVERGED) | ~(lag <= stepper.band)
        error = ctl.error_ratio(self, Y, names) if control else np.zeros(Y.shape[1])
        if control and self.joined.any():
            error = np.maximum(error, ctl.inner_ratio(self, Y, names, y0, params))
        bound = STEP_DRIFT if control else MAX_DRIFT
        pts = self.step_points
        span = np.diff(pts)                  # grid intervals (= base intervals) per step
        if control and (span > 1).any():
            bound = np.where(span > 1, np.minimum(bound, ctl.grown_drift(self, Y, names, y0,
                                                                         params)), bound)
        bad = failed | (drift > bound) | (error > 1)
        if not bad.any():
            return None
        if failed.any():   # after a failure the states are garbage: refine up to it only
            first = int(np.argmax(failed))
            bad[first + 40:] = False
        factor = np.where(failed, 4, np.ceil(np.nan_to_num(
            np.maximum(drift / bound, np.cbrt(error)), nan=4.0, posinf=4.0)))
        factor = np.where(bad, np.maximum(factor, 2), 1)
        base_of = np.repeat(np.arange(self.substeps.size), self.substeps)[pts[:-1]]
        joined = self.joined.copy()
        for j in np.flatnonzero(bad & (span > 1)):     # grown steps: split
            inner = np.arange(base_of[j] + 1, base_of[j] + span[j])
            joined[inner] = False
            self.no_join[inner] = True
        single = bad & (span == 1)
        need = np.ones(self.substeps.size)
        np.maximum.at(need, base_of[single], factor[single])
        new = np.minimum(self.substeps * need.astype(int), MAX_SUBSTEPS)
        if np.array_equal(new, self.substeps) and np.array_equal(joined, self.joined):
            return None
        return new, joined

    @staticmethod
    def _converged(Y: np.ndarray, stepper) -> bool:
        """Whether every step of a run converged (Newton residual at most
        :data:`DIVERGED`, the window not lagging)."""
        names = stepper.output_names
        return bool(np.all(Y[names.index("newton_res")] <= DIVERGED)
                    and np.all(Y[names.index("lag")] <= stepper.band))

    # -- plain runs ---------------------------------------------------------------------
    @property
    def tolerances(self) -> bool:
        """Whether runs are held to a time-step tolerance (and fail where bridges leave
        the window: ``result.check_edge``)."""
        return self.atol_force is not None or self.rtol_flux is not None

    def check_window(self, params: Parameters):
        """Refuse a window whose left edge is not far enough below the kink at x = 0 for
        the reservoir to be exact (f = 0 and g = g2 there: x_lo ≤ −8.5σ, RadauStepper._pre)
        — bridges leaving it would carry the wrong rates — with a one-line ValueError."""
        bound = -_TAIL * params.sigma
        if self.x_lo > bound:
            raise ValueError(f"trial {self.trial.name!r}: the bond-length window starts at "
                             f"x_lo = {self.x_lo:g} h, above −8.5σ = {bound:.3g} h, where "
                             f"bridges leave it into the reservoir; lower x_lo")

    def run(self, params: Parameters):
        self.check_window(params)
        z0, g0 = self.initial_state(params)
        control, self.controlled = self.tolerances and not self.controlled, True
        return self._run(params, z0, g0, params.to_vector(), control)

    def _run(self, params, z0, g0, p, control: bool = False):
        """Fast stepper with adaptive substeps; the robust stepper if that fails.

        ``control``: refine for the time step's accuracy too (:meth:`_refinement`) and,
        with ``samples_per_step`` > 1, grow the steps where the estimate of the run on one
        step per sample allows (:func:`.control.grown_layout`). It is applied at the first
        plain run of a backend (after :meth:`reset`) and the layout it finds
        is kept, so that a simulator re-run at other parameter values computes on the
        same steps (its numbers are a function of the parameters and of its first run; a
        fit's starts reset their simulators). Every run reports the largest ratio of its
        error estimate to the tolerance (``stats["time_error"]``). The nominal run of the
        sensitivity passes (fitting) does not apply it: there only the force counts, and
        the multi-sample merge of those passes needs steps of one sample
        (docs/numerics.md, "Time step")."""
        stats: dict = {"newton": self.stepper.newton}
        X0 = self.stepper.initial_state(z0, g0, params)
        y0 = np.asarray(self.model.output_function(
            np.concatenate([X0[: self.model.N], [g0]]), z0, self.U[3, 0], X0[self.model.N + 2],
            p)).ravel()
        tiers = self._tiers()
        # always from the fast tier: that a trial needed the robust one at some parameter
        # values (a fit's far start) says nothing of the next ones, and the robust tier
        # runs in CasADi's virtual machine, which a fit would then pay at every evaluation
        # (and for finite-difference gradients: it has no compiled sensitivities)
        grow = control
        for stepper in tiers:
            if not stepper.accepts(params):
                stats["fallback"] = "sigma or x_split differ from the pruned stepper's"
                continue
            names = stepper.output_names
            for attempt in range(MAX_PASSES + 1):
                jit = self.jit and stepper.newton == "unrolled"
                Y, z_end = _run_chunked(lambda n: _trajectory(stepper, n, jit), X0, self.Uplain,
                                        p, self.model.N + 1)
                new = (self._refinement(z_end, Y, z0, stepper, params, control, y0)
                       if attempt < MAX_PASSES
                       else None)
                if grow and attempt < MAX_PASSES and self._converged(Y, stepper):
                    # grown in the same pass as the first refinement, from the same run
                    # (one whose every step converged: after a failure the states are
                    # garbage, and so are the estimates)
                    grown = ctl.grown_layout(self, Y, z_end, z0, y0, names, params,
                                             self.substeps if new is None else new[0])
                    new, grow = grown or new, False
                if new is None:
                    break
                self.set_substeps(*new)
            nres = Y[names.index("newton_res")]
            if np.all(nres <= RESIDUAL_TOL) and np.all(Y[names.index("lag")] <= stepper.band):
                stats["newton"] = stepper.newton
                stats["iterations"] = (stepper.iterations, stepper.chord)
                stats["newton_extra"] = int(np.sum(Y[names.index("newton_extra")]))
                stats["time_error"] = float(np.max(ctl.error_ratio(self, Y, names),
                                                   initial=0.0))
                self.settled = stepper is tiers[0]
                break
            stats["fallback"] = (f"Newton residual {np.nanmax(nres):.3g} after "
                                 f"{int(self.step_points.size - 1)} steps")
        stats["steps"] = int(self.step_points.size - 1)
        inc = Y[[names.index(v) for v in STEP_INTEGRALS]]
        Y = np.vstack([np.column_stack([y0, Y[: len(HuxleyModel.OUTPUTS)]]),
                       cumulative_rows(inc, p)])
        return (ctl.on_grid(self, Y, p) if self.joined.any() else Y), stats

    # -- symbolic use -------------------------------------------------------------------
    def symbolic_outputs(self, p: ca.MX, params: Parameters) -> ca.MX:
        z0 = self.rest_z(p, params)
        g0 = p[Parameters.NAMES.index("gamma_rest")]
        mdl = self.model
        k = p[Parameters.NAMES.index("s_opt")] / (2 * p[Parameters.NAMES.index("h")]
                                                  * p[Parameters.NAMES.index("l_ce_opt")])
        l_opt = p[Parameters.NAMES.index("l_ce_opt")]
        c0 = k * z0 * l_opt - mdl.grid.x_lo
        X0 = ca.vertcat(ca.MX.zeros(mdl.N), g0, z0, c0, 0, 0, 0)
        # the SX trajectory (a compiled one has no derivatives)
        _, Y = self.stepper.trajectory(self.grid.size - 1)(X0, self.Ustep, p)
        y0 = mdl.output_function(ca.vertcat(ca.MX.zeros(mdl.N), g0), z0, self.U[3, 0], c0, p)
        Y = ca.horzcat(y0, Y[: len(HuxleyModel.OUTPUTS), :])
        return Y[:, self.sample_index.tolist()]

    # -- sensitivities ------------------------------------------------------------------
    def sensitivities(self, params: Parameters, names: tuple):
        """The compiled sensitivity trajectory on the current integration grid. A nominal
        run first fixes the substeps and the stepper tier the trial needs — but only when
        this simulator has not run yet, or when the sensitivity run shows that the grid
        does not suit these parameters (a step drifted too far or did not converge): in
        an optimisation the parameters change little between evaluations, so the
        sensitivity pass alone usually suffices."""
        self.check_window(params)
        z0, g0 = self.initial_state(params)
        p = params.to_vector()
        plan = self.plan
        merged = plan is not None
        # (multi-sample steps are grouped from, and checked against, such a run)
        if not self.settled or (merged and plan.steps is None):
            self._nominal_for_sensitivities(params, z0, g0, p)
        renominal = done = False
        drift = np.zeros(1)
        for attempt in range(MAX_PASSES + 2 if merged else 2):
            stepper = self.sens_stepper
            X0 = stepper.initial_state(z0, g0, params)
            S0 = self.initial_sensitivity(params, z0, names)
            if merged and plan.steps is None:
                plan.build(self.substeps)
            U = plan.steps["U"] if merged else self.Ustep
            Y, z_end = _run_chunked(lambda n: _sens_trajectory(stepper, names, n, self.jit),
                                    stepper.sens_state(X0, S0), U, p,
                                    self.model.N + 1)
            onames = stepper.output_names
            nres = Y[onames.index("newton_res")]
            lag = Y[onames.index("lag")]
            ok = np.all(nres <= RESIDUAL_TOL) and np.all(lag <= stepper.band)
            if merged:
                drift = np.abs(np.diff(np.concatenate([[z0], z_end]))) * params.s_opt / (2 * params.h)
                bad = ~(nres <= RESIDUAL_TOL) | ~(lag <= stepper.band) | ~(drift <= MAX_DRIFT)
                if not bad.any():
                    # converged; now the accuracy against one step per sample, once per
                    # such run: split the steps that are off, or accept
                    rows = force_rows(onames, self.samples_per_step)
                    if not plan.split(plan.off_reference(Y, rows, params, p)):
                        plan.reference = None
                        done = True
                        break
                    plan.build(self.substeps)
                    continue
                if plan.split(bad):     # multi-sample steps failed: one per sample there
                    plan.build(self.substeps)
                    continue
                if renominal:
                    break
                # single-sample steps failed: the grid itself needs refining for these values
                self._nominal_for_sensitivities(params, z0, g0, p)
                plan.build(self.substeps)
                renominal = True
                continue
            if ok and self._refinement(z_end, Y, z0, stepper, params) is None:
                done = True
                break
            if attempt == 0:
                self._nominal_for_sensitivities(params, z0, g0, p)
        if not done:
            more = f", drift {np.nanmax(drift):.3g} h" if merged else ""
            raise SimulationError(f"trial {self.trial.name!r}: collocation sensitivities: Newton "
                                  f"residual {np.nanmax(nres):.3g} or window lag "
                                  f"{np.nanmax(lag):.3g} h{more} out of bounds")
        force0 = self._force0(params, z0, g0, X0)
        dforce0 = self._dforce0(params, z0, S0, names)
        if merged:
            return plan.outputs(Y, len(onames), force_rows(onames, self.samples_per_step),
                                force0, dforce0)
        force = np.concatenate([[force0], Y[0]])
        dforce = np.vstack([dforce0, Y[len(onames):].T])
        return force[self.sample_index], dforce[self.sample_index]

    def _nominal_for_sensitivities(self, params, z0, g0, p):
        # (no accuracy control: see _run; a later plain run does not add it either)
        self.controlled = True
        Y, stats = self._run(params, z0, g0, p)
        if self.plan is not None:
            self.plan.record(Y, self.substeps, params, p)
        if stats["newton"] != "unrolled":
            raise SimulationError(f"trial {self.trial.name!r}: collocation sensitivities need "
                                  f"the unrolled stepper; this run needed {stats['newton']} "
                                  f"({stats.get('fallback', '')})")

    def _force0(self, params, z0, g0, X0):
        y0 = self.model.output_function(np.concatenate([X0[: self.model.N], [g0]]), z0,
                                        self.U[3, 0], X0[self.model.N + 2], params.to_vector())
        return float(y0[HuxleyModel.OUTPUTS.index("force")])

    def _dforce0(self, params, z0, S0, theta: tuple):
        """d F_SEE(t0)/dθ at rest: F_SEE depends on p and on z0 only (n = 0)."""
        names = self.model.param_names
        zs, ps = ca.SX.sym("z"), ca.SX.sym("p", len(names))
        P = dict(zip(names, ca.vertsplit(ps)))
        f = elements.see_force(float(self.U[3, 0]) - zs * P["l_ce_opt"], P["F_max"],
                               P["l_see_slack"], P["eps_see"])
        J = ca.Function("df0", [zs, ps], [ca.jacobian(f, ca.vertcat(zs, ps))])(z0, params.to_vector())
        J = np.asarray(J).ravel()
        dz = S0[self.model.N + 1]
        idx = [names.index(n) for n in theta]
        return J[0] * dz + J[1:][idx]

    def initial_sensitivity(self, params: Parameters, z0: float, names: tuple) -> np.ndarray:
        """dX0/dθ: n = 0, γ = γ_rest, l̃_CE from the passive balance, c from l̃_CE."""
        mdl = self.model
        N = mdl.N
        pn = mdl.param_names
        idx = [pn.index(n) for n in names]
        zs, ps = ca.SX.sym("z"), ca.SX.sym("p", len(pn))
        R = mdl.rest_residual(zs, float(self.U[3, 0]), ps)
        Jf = ca.Function("dR", [zs, ps], [ca.jacobian(R, zs), ca.jacobian(R, ps)])
        Rz, Rp = (np.asarray(v) for v in Jf(z0, params.to_vector()))
        dz = -Rp.ravel()[idx] / Rz.item()
        S0 = np.zeros((self.stepper.n_state, len(names)))
        S0[N] = [1.0 if n == "gamma_rest" else 0.0 for n in names]
        S0[N + 1] = dz
        # c0 = (s_opt / 2h) z0 − x_lo
        P = dict(zip(pn, ca.vertsplit(ps)))
        c0 = P["s_opt"] / (2 * P["h"]) * zs
        Jc = ca.Function("dc", [zs, ps], [ca.jacobian(c0, zs), ca.jacobian(c0, ps)])
        cz, cp = (np.asarray(v) for v in Jc(z0, params.to_vector()))
        S0[N + 2] = cz.item() * dz + cp.ravel()[idx]
        return S0
