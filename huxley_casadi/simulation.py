"""Simulating a trial: the :class:`Simulator` (built once, re-run with new parameters), the
:class:`SimulationResult`, and the convenience function :func:`simulate`.

Two integrators, one model (``model.HuxleyModel``):

``"collocation"`` (default)
    Radau IIA on a moving bond-length window (``collocation.RadauStepper``), mapaccum-ed
    over the intervals of the trial's integration grid. Fast; used for identification.
``"idas"``
    CasADi's IDAS on a fixed grid covering the trial's CE excursion (``idas``). The
    reference.

The integration grid is the sample times plus every stimulus edge; outputs are reported
on the sample times. Initial state: the bundle at rest (MODEL.md §6), computed by a
rootfinder on the passive force balance.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from . import elements
from .errors import SolverFailure
from .collocation import RadauStepper
from .collocation_loop import LoopStepper
from .grid import DEFAULT_DXI, DEFAULT_X_HI, DEFAULT_X_LO, BondGrid
from .idas import make_integrator
from .jit import compile_many, compiled, source_hash
from .model import HuxleyModel, rest_state
from .parameters import DYNAMIC, Parameters
from .trial import Trial

METHODS = ("collocation", "idas")
#: force-balance residual above this (× F_max) at any sample means the solve failed
RESIDUAL_TOL = 1e-8
#: attached fraction above this at a window edge means the window was too narrow for the
#: force criterion of the grid (≤ 1e-3 F_max, docs/grid_convergence.md). The force error
#: of a truncated window is ≈ 3 × that fraction × F_max (part B there, animal 5's
#: sin_0.50mm_3Hz_ecc: fraction 4e-3, 3e-4, 2e-5 → error 1.1e-2, 9.8e-4, 5.5e-5 F_max), so
#: 1e-4 warns from ≈ 3e-4 F_max on. (It was 1e-5, and warned on animal 5's own truth at
#: the default window: fraction 1.7e-5, error 5.5e-5 F_max against x_hi = 7.5.)
EDGE_TOL = 1e-4
#: a collocation step may move the material points at most this far [h]; farther and the
#: step is subdivided (the rates vary on the scale σ = 0.05; an unloaded CE behind a slack
#: SEE shortens at ~50 l_CE,opt/s, i.e. ~3 h per 0.5-ms sample)
MAX_DRIFT = 0.2
#: a Newton residual (× F_max) above this is divergence, cured by shorter steps; below it
#: the next stepper tier (more iterations) is tried
DIVERGED = 1e-5
MAX_PASSES = 8
#: the fast stepper's fixed Newton and chord iterations per step (docs/numerics.md): the
#: few steps still above NEWTON_TOL after two Newton iterations (74 of the benchmark
#: trial's 2000) take the refinement branch, which costs less than a chord iteration on
#: every step (2026-12-20, the steps in loops: plain runs 20–30 % faster, sensitivities
#: as fast). Plain and sensitivity steps iterate alike, so their forces agree to rounding
NEWTON_ITERATIONS, CHORD_ITERATIONS = 2, 0
MAX_SUBSTEPS = 512
#: a step over several samples is kept only where its force (at its end and inside) is
#: within this (× F_max) of the one-step-per-sample run with the same parameters; else it
#: is split (checked after every such run; docs/numerics.md)
MERGE_FORCE_TOL = 2e-4


class SimulationError(SolverFailure):
    """An integrator or Newton solve failed; the message names the trial and the status."""


@dataclass
class SimulationResult:
    """Outputs on the trial's sample times (SI; powers in W kg⁻¹, fluxes in s⁻¹)."""

    trial: str
    method: str
    t: np.ndarray
    force: np.ndarray        # F_SEE, what the transducer measures [N]
    f_ce: np.ndarray
    f_pee: np.ndarray
    l_ce: np.ndarray
    gamma: np.ndarray
    q: np.ndarray
    j1: np.ndarray
    j2: np.ndarray
    p_cb: np.ndarray
    p_act: np.ndarray
    p_tot: np.ndarray
    residual: np.ndarray     # force-balance residual [N]
    n_edge: np.ndarray       # attached fraction at the grid's edges (window adequacy)
    n_states: int
    wall_time: float
    stats: dict = field(default_factory=dict)

    @property
    def max_residual(self) -> float:
        return float(np.max(np.abs(self.residual)))


@lru_cache(maxsize=16)
def _model(n_points: int, dxi: float) -> HuxleyModel:
    return HuxleyModel(BondGrid(dxi=dxi, x_lo=0.0, x_hi=(n_points - 1) * dxi))


#: the layout of the fast (unrolled-Newton) steps, plain and with sensitivities: "loop"
#: (the per-point work in loops, ``collocation_loop.LoopStepper``: code that does not grow
#: with the window) or "unrolled" (``RadauStepper``'s straight-line SX). Measured by
#: ``scripts/benchmark_loop_step.py`` and ``scripts/benchmark_simulation.py``
#: (docs/numerics.md)
STEP_LAYOUT = "loop"


@lru_cache(maxsize=16)
def _stepper(n_points: int, dxi: float, x_lo: float, max_shift: int, newton: str,
             outputs: str = "all", iterations: int = NEWTON_ITERATIONS,
             chord: int = CHORD_ITERATIONS, samples: int = 1,
             layout: str | None = None) -> RadauStepper:
    model = HuxleyModel(BondGrid(dxi=dxi, x_lo=x_lo, x_hi=x_lo + (n_points - 1) * dxi))
    layout = layout or STEP_LAYOUT
    loop = layout == "loop" and newton == "unrolled"
    return (LoopStepper if loop else RadauStepper)(
        model, max_shift=max_shift, newton=newton, outputs=outputs, iterations=iterations,
        chord=chord, samples=samples)


@lru_cache(maxsize=32)
def _compiled_step(stepper: RadauStepper, jit: bool) -> ca.Function:
    return compiled(stepper.step) if jit and stepper.newton == "unrolled" else stepper.step


@lru_cache(maxsize=32)
def _sens_step(stepper: RadauStepper, theta: tuple) -> ca.Function:
    return stepper.sensitivity_step(theta)


@lru_cache(maxsize=32)
def _compiled_sens_step(stepper: RadauStepper, theta: tuple, jit: bool) -> ca.Function:
    f = _sens_step(stepper, theta)
    return compiled(f) if jit else f


def step_recipes(sens_groups=(), dxi: float = DEFAULT_DXI, *, x_lo: float = DEFAULT_X_LO,
                 x_hi: float = DEFAULT_X_HI, max_shift: int = 63,
                 samples_per_step: int = 1) -> list:
    """The compile recipes (:func:`jit.compile_many`) of the collocation steps that a
    :class:`Simulator` with default options (and ``samples_per_step``) loads on this grid:
    the step, and for each tuple of parameter names in ``sens_groups`` the sensitivity
    step with respect to them. Sensitivity steps come first (they take the compiler
    longest)."""
    dxi, x_lo = float(dxi), float(x_lo)
    n = BondGrid(dxi, x_lo, float(x_hi)).n_points

    def stepper(outputs, samples=1):
        # the arguments of Simulator._get_stepper / sens_stepper, so the same objects
        return _stepper(n, dxi, x_lo, int(max_shift), "unrolled", outputs, NEWTON_ITERATIONS,
                        CHORD_ITERATIONS, samples)

    # "label | what else the code depends on" (the label is what progress messages show)
    grid = f"{n}-point window, Δξ {dxi!r} h"
    multi = f", {int(samples_per_step)} samples per step" if samples_per_step > 1 else ""
    more = f" | x_lo {x_lo!r}, max_shift {int(max_shift)}, sources {source_hash()}"
    recipes = [(f"radau_sens_step d/d({', '.join(g)}), {grid}{multi}{more}",
                lambda g=tuple(g): _sens_step(stepper("force", int(samples_per_step)), g))
               for g in sens_groups]
    # (the plain step always steps once per sample: run and simulate)
    return recipes + [(f"radau_step, {grid}{more}", lambda: stepper("all").step)]


def precompile(sens_groups=(), dxi: float = DEFAULT_DXI, *, jobs: int | None = None,
               progress=None, **window) -> list[str]:
    """Compile, side by side, the steps of :func:`step_recipes` (``window``: its x_lo,
    x_hi, max_shift). What is in the cache is skipped without building it, and a later
    Simulator only loads it. Call it before handing fits to worker processes, which would
    otherwise each compile one step after another (or wait for another's). ``jobs``:
    compilers at once (default: the CPUs). Returns the names of the functions compiled."""
    return compile_many(step_recipes(sens_groups, dxi, **window), jobs=jobs,
                        progress=progress)


def substep_grid(g: np.ndarray, substeps: np.ndarray) -> np.ndarray:
    """The times of ``g`` with interval i cut into ``substeps[i]`` equal steps: the points
    of ``np.linspace(g[i], g[i + 1], m + 1)[:-1]``, bit for bit (k·(Δ/m) + g[i], linspace's
    arithmetic), then g[-1] (test). Written out over all intervals at once: a call of
    linspace per interval made building a Simulator take ≈ 50 ms per trial of animal 9
    (1.4 s for its 27 dynamic trials, 0.05 s now)."""
    m = np.asarray(substeps, dtype=int)
    base = np.repeat(np.arange(m.size), m)
    k = np.arange(base.size) - np.repeat(np.cumsum(m) - m, m)
    step = (g[1:] - g[:-1]) / m
    return np.concatenate([k * step[base] + g[base], g[-1:]])


class _Buffered:
    """A CasADi Function evaluated in place on numpy arrays (``Function.buffer``).

    Converting a long trajectory's outputs from DM to numpy the usual way costs more than
    simulating it (16 ms of 70 ms for 1 s of trial, measured); binding numpy memory
    costs nothing. Inputs and outputs are dense; ``outputs`` selects which are returned
    (copies, so that a later call does not overwrite them).
    """

    def __init__(self, fun: ca.Function):
        self.fun = fun
        self._buf, self._eval = fun.buffer()
        # CasADi memory is column-major: a C-ordered array of the transposed shape
        self._out = [np.zeros((fun.size2_out(i), fun.size1_out(i))) for i in range(fun.n_out())]
        for i, o in enumerate(self._out):
            if not fun.sparsity_out(i).is_dense():
                raise ValueError(f"{fun.name()}: output {i} is sparse")
            self._buf.set_res(i, memoryview(o))

    def __call__(self, *args, outputs=None) -> list[np.ndarray]:
        keep = []
        for i, a in enumerate(args):
            a = np.asarray(a, dtype=float)
            n1, n2 = self.fun.size1_in(i), self.fun.size2_in(i)
            if a.ndim == 2 and a.shape == (n1, n2):
                a = a.T
            elif a.size == n1 and n2 > 1:          # the same column for every map index
                a = np.broadcast_to(a.ravel(), (n2, n1))
            elif a.size != n1 * n2:
                raise ValueError(f"{self.fun.name()}: input {i} has shape {a.shape}, "
                                 f"expected ({n1}, {n2})")
            a = np.ascontiguousarray(a).reshape(n2, n1)
            keep.append(a)                      # alive until the evaluation is done
            self._buf.set_arg(i, memoryview(a))
        self._eval()
        if self._buf.ret():
            raise RuntimeError(f"{self.fun.name()}: evaluation failed (status {self._buf.ret()})")
        idx = range(len(self._out)) if outputs is None else outputs
        return [self._out[i].T.copy() for i in idx]

    def view(self, i: int) -> np.ndarray:
        """Output ``i`` of the last call, without a copy (overwritten by the next call)."""
        return self._out[i].T


#: steps per evaluation of a compiled trajectory. Its buffers hold the state (with the
#: sensitivities) after every step, so a whole trial in one ``mapaccum`` kept gigabytes per
#: process (the joint fit: tens of trials × two sensitivity groups × two grids, each buffer
#: 10⁵ steps × a state of several hundred numbers). In chunks they are bounded and shared
#: by every trial of a stepper; the arithmetic is the same step after step.
CHUNK_STEPS = 1024


@lru_cache(maxsize=128)
def _trajectory(stepper: RadauStepper, n_steps: int, jit: bool = True) -> _Buffered:
    return _Buffered(_compiled_step(stepper, jit).mapaccum("radau_traj", n_steps, [0], [0]))


@lru_cache(maxsize=64)
def _sens_trajectory(stepper: RadauStepper, theta: tuple, n_steps: int, jit: bool = True):
    return _Buffered(_compiled_sens_step(stepper, theta, jit).mapaccum("radau_sens", n_steps,
                                                                       [0], [0]))


def _run_chunked(chunk_fun, X0: np.ndarray, U: np.ndarray, p: np.ndarray,
                 row: int) -> tuple[np.ndarray, np.ndarray]:
    """Integrate over the columns of ``U`` in chunks of :data:`CHUNK_STEPS` steps.

    ``chunk_fun(n)`` is the buffered ``mapaccum`` of ``n`` steps, (X0, U, p) → (X, Y).
    Returns the step outputs ``Y`` (n_out × n_steps) and row ``row`` of the state after
    every step (l̃_CE, for the step-size control)."""
    n = U.shape[1]
    Ys, rows = [], []
    X = np.asarray(X0, dtype=float)
    for a in range(0, n, CHUNK_STEPS):
        b = min(a + CHUNK_STEPS, n)
        traj = chunk_fun(b - a)
        Y, = traj(X, U[:, a:b], p, outputs=[1])
        Xs = traj.view(0)
        rows.append(Xs[row].copy())
        X = Xs[:, -1].copy()
        Ys.append(Y)
    return np.hstack(Ys), np.concatenate(rows)


def ce_length_bounds(params: Parameters, trial: Trial, force_bound: float = 2.0) -> tuple[float, float]:
    """Bounds on l_CE over a trial, from its l_MTC range (for a fixed grid, IDAS).

    Shortest: l_MTC,min less the SEE at ``force_bound`` × F_max. Longest: the SEE at its
    slack length, or the CE at rest when the SEE is slack (then l_CE = l_CE,opt).
    """
    P = params
    l_see_hi = elements.see_length(force_bound * P.F_max, P.F_max, P.l_see_slack, P.eps_see)
    lo = float(trial.l_mtc.min()) - float(l_see_hi)
    hi = max(float(trial.l_mtc.max()) - P.l_see_slack, P.l_ce_opt)
    margin = 0.005 * P.l_ce_opt
    return lo - margin, hi + margin


class Simulator:
    """A trial's simulation, built once and re-run with any parameter values.

    Parameters
    ----------
    trial : Trial
    method : "collocation" or "idas"
    dxi, x_lo, x_hi : bond-length grid spacing and extent (units of h); for
        "collocation" the moving window, for "idas" the region kept covered by the fixed
        grid over the trial's CE excursion (sized from ``params_for_grid``).
    max_shift : collocation: largest re-anchoring per step, in cells.
    newton : collocation: "unrolled" (fast, pruned; falls back to "rootfinder" for a run
        whose Newton residual or window lag is out of bounds) or "rootfinder" (robust).
    jit : collocation: compile the step with the C compiler (cached on disk, see jit.py).
    samples_per_step : collocation sensitivities (fitting): a step may span up to this
        many sampling intervals where the material points move little (at most
        :data:`MAX_DRIFT` over the step) and no stimulus edge lies inside; the force at the
        samples inside comes from the step's collocation polynomial. ``run`` (every
        output, the force balance solved at every sample) always steps once per sample.
        See docs/numerics.md, "Steps over several samples".
    idas_options : extra options for CasADi's IDAS.
    params_for_grid : IDAS only: the parameters whose CE excursion the fixed grid covers
        (default: those of the first run).
    """

    def __init__(self, trial: Trial, method: str = "collocation", *, dxi: float = DEFAULT_DXI,
                 x_lo: float = DEFAULT_X_LO, x_hi: float = DEFAULT_X_HI, max_shift: int = 63,
                 idas_options: dict | None = None, pulse_width: float | None = None,
                 params_for_grid: Parameters | None = None, newton: str = "unrolled",
                 jit: bool = True, samples_per_step: int = 1):
        if method not in METHODS:
            raise ValueError(f"method {method!r}: expected one of {', '.join(METHODS)}")
        if not isinstance(trial, Trial):
            raise TypeError(f"trial must be a Trial, got {type(trial).__name__}")
        self.trial = trial
        self.method = method
        self.dxi, self.x_lo, self.x_hi = float(dxi), float(x_lo), float(x_hi)
        BondGrid(self.dxi, self.x_lo, self.x_hi)  # validates
        self.max_shift = int(max_shift)
        self.newton = newton
        self.jit = bool(jit)
        if int(samples_per_step) != samples_per_step or samples_per_step < 1:
            raise ValueError(f"samples_per_step {samples_per_step!r}: expected a whole "
                             "number ≥ 1")
        self.samples_per_step = int(samples_per_step)
        self._merge = None         # the multi-sample steps of the sensitivity pass
        self._cuts = None          # base points where such a step has had to end
        self.idas_options = dict(idas_options or {})
        self.pulse_width = pulse_width if pulse_width is not None else Parameters().pulse_width
        self.base_grid, self.base_index = trial.time_grid(self.pulse_width)
        self.grid, self.sample_index = self.base_grid, self.base_index
        self.U = trial.interval_inputs(self.grid, self.pulse_width)
        self.substeps = np.ones(self.base_grid.size - 1, dtype=int)
        self._settled = False      # a collocation run succeeded with the fast stepper
        self._idas = None
        self._idas_grid = None
        self.build_time = 0.0
        t0 = time.perf_counter()
        if method == "collocation":
            self._n_window = BondGrid(self.dxi, self.x_lo, self.x_hi).n_points
            self.stepper = self._get_stepper(self.newton)
            self.model = self.stepper.model
            self._set_substeps(self.substeps)
        elif params_for_grid is not None:
            self._build_idas(params_for_grid)
        self.build_time = time.perf_counter() - t0

    # -- IDAS set-up ---------------------------------------------------------------------
    def _build_idas(self, params: Parameters):
        lo, hi = ce_length_bounds(params, self.trial)
        bg = BondGrid.covering(lo, hi, params.x_per_m, self.dxi, self.x_lo, self.x_hi)
        self._idas_grid = (bg, hi)
        self.model = _model(bg.n_points, self.dxi)
        self._idas = make_integrator(self.model, self.grid, self.idas_options)

    def _check_params(self, params: Parameters):
        if params.pulse_width != self.pulse_width:
            raise ValueError(f"trial {self.trial.name!r}: the simulator was built for pulse width "
                             f"{self.pulse_width} s, parameters have {params.pulse_width} s")

    @property
    def n_states(self) -> int:
        return self.model.N + 2

    # -- running -------------------------------------------------------------------------
    def initial_state(self, params: Parameters):
        z0, g0 = rest_state(params, float(self.trial.length_spline(self.grid[0])))
        return z0, g0

    def run(self, params: Parameters) -> SimulationResult:
        """Simulate with ``params``; raises :class:`SimulationError` on a failed solve."""
        self._check_params(params)
        t0 = time.perf_counter()
        z0, g0 = self.initial_state(params)
        p = params.to_vector()
        stats: dict = {}
        if self.method == "collocation":
            Y, stats = self._run_collocation(params, z0, g0, p)
        else:
            if self._idas is None:
                t_b = time.perf_counter()
                self._build_idas(params)
                self.build_time += time.perf_counter() - t_b
                t0 = time.perf_counter()
            bg, l_ref = self._idas_grid
            c = bg.anchor(l_ref, params.x_per_m)
            x0 = np.concatenate([np.zeros(self.model.N), [g0]])
            try:
                res = self._idas(x0=x0, z0=z0, p=np.concatenate([p, [c]]), u=self.U)
            except RuntimeError as e:
                raise SimulationError(f"trial {self.trial.name!r}: IDAS failed: {_first_line(e)}") from None
            xf = np.column_stack([x0, np.asarray(res["xf"])])
            z_idas = np.concatenate([[z0], np.asarray(res["zf"]).ravel()])
            lm = np.concatenate([self.U[3], [float(self.trial.length_spline(self.grid[-1]))]])
            outf = self.model.output_function.map(xf.shape[1])
            res_idas = np.asarray(outf(xf, z_idas, lm, c, p))[HuxleyModel.OUTPUTS.index("residual")]
            # l̃_CE is re-solved from the force balance at every output, as on the
            # sensitivity path: IDAS's Newton test is a WRMS norm over all N + 2 states, in
            # which the one algebraic component weighs 1/√N, and with M₀ at the current
            # phase (Eqn 10) the balance is curved on the scale of a cell, so IDAS leaves
            # residuals up to ~2e-8 F_max (a nonlin_conv_coeff 100× smaller still left
            # 5e-9, for +30 % evaluations). The state x is IDAS's; z is then consistent.
            try:
                zf = np.asarray(self._z_polish(xf.shape[1])(
                    z_idas.reshape(1, -1), np.vstack([xf, lm.reshape(1, -1),
                                                      np.tile(np.r_[c, p][:, None], xf.shape[1])]))).ravel()
            except RuntimeError as e:
                raise SimulationError(f"trial {self.trial.name!r}: IDAS output: force balance "
                                      f"not solved: {_first_line(e)}") from None
            Y = np.asarray(outf(xf, zf, lm, c, p))
            st = self._idas.stats()
            stats = {k: st[k] for k in ("nsteps", "nfevals", "nlinsetups", "netfails", "nniters")
                     if k in st}
            stats["idas_max_residual_rel"] = float(np.max(np.abs(res_idas))) / params.F_max
            stats["max_dz_polish"] = float(np.max(np.abs(zf - z_idas)))
        wall = time.perf_counter() - t0
        Y = Y[:, self.sample_index]
        out = dict(zip(HuxleyModel.OUTPUTS, Y))
        result = SimulationResult(trial=self.trial.name, method=self.method, t=self.trial.t.copy(),
                                  n_states=self.n_states, wall_time=wall, stats=stats, **out)
        self._verify(result, params)
        return result

    def _verify(self, r: SimulationResult, params: Parameters):
        bad = ~np.isfinite(r.force) | (np.abs(r.residual) > RESIDUAL_TOL * params.F_max)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise SimulationError(
                f"trial {self.trial.name!r}: {self.method} solve failed at t = {r.t[i]:.6g} s "
                f"(force-balance residual {r.residual[i]:.3g} N > {RESIDUAL_TOL:g} F_max)")
        if float(np.max(r.n_edge)) > EDGE_TOL:
            warnings.warn(f"trial {self.trial.name!r}: attached fraction {np.max(r.n_edge):.2g} at "
                          f"the edge of the bond-length grid; widen x_lo/x_hi", RuntimeWarning,
                          stacklevel=3)

    def _get_stepper(self, newton: str, iterations: int = NEWTON_ITERATIONS,
                     chord: int = CHORD_ITERATIONS) -> RadauStepper:
        return _stepper(self._n_window, self.dxi, self.x_lo, self.max_shift, newton,
                        "all", iterations, chord)

    @property
    def sens_stepper(self) -> RadauStepper:
        """The stepper of the collocation sensitivity passes: force outputs only (the
        energetics outputs are neither needed nor differentiated)."""
        return _stepper(self._n_window, self.dxi, self.x_lo, self.max_shift, "unrolled",
                        "force", self.stepper.iterations, self.stepper.chord,
                        self.samples_per_step)

    def _tiers(self):
        """Steppers tried in turn: fast (:data:`NEWTON_ITERATIONS` Newton iterations, and
        extra ones on the steps that need them), robust (CasADi rootfinder)."""
        if self.stepper.newton == "rootfinder":
            return [self.stepper]
        return [self.stepper, self._get_stepper("rootfinder")]

    def _set_substeps(self, substeps: np.ndarray):
        """Integrate base interval i in ``substeps[i]`` equal steps (outputs unchanged)."""
        self.substeps = np.asarray(substeps, dtype=int)
        self.grid = substep_grid(self.base_grid, self.substeps)
        starts = np.concatenate([[0], np.cumsum(self.substeps)])
        self.sample_index = starts[self.base_index]
        self.U = self.trial.interval_inputs(self.grid, self.pulse_width)
        Ustep = self.U.copy()
        Ustep[2] = np.diff(self.grid)   # (stim, xb, dt, a0..a3)
        self.Ustep = Ustep

    def _refinement(self, z_end: np.ndarray, Y: np.ndarray, z0: float, stepper,
                    params) -> np.ndarray | None:
        """New substeps where a step moved the material points farther than
        :data:`MAX_DRIFT` (the rates are not resolved), Newton did not converge or the
        window lagged; None when every step is fine. ``z_end``: l̃_CE at the end of every
        step, ``Y`` the step outputs."""
        names = stepper.output_names
        z = np.concatenate([[z0], z_end])
        drift = np.abs(np.diff(z)) * params.s_opt / (2 * params.h)      # units of h
        nres = Y[names.index("newton_res")]
        lag = Y[names.index("lag")]
        # a diverged Newton (not one converging slowly at a kink) or a lagging window: the
        # step was too long for the motion
        failed = ~(nres <= DIVERGED) | ~(lag <= stepper.band)
        bad = failed | (drift > MAX_DRIFT)
        if not bad.any():
            return None
        if failed.any():   # after a failure the states are garbage: refine up to it only
            first = int(np.argmax(failed))
            bad[first + 40:] = False
        factor = np.where(failed, 4, np.ceil(np.nan_to_num(drift / MAX_DRIFT, nan=4.0, posinf=4.0)))
        factor = np.where(bad, np.maximum(factor, 2), 1)
        base_of = np.repeat(np.arange(self.substeps.size), self.substeps)
        need = np.ones(self.substeps.size)
        np.maximum.at(need, base_of, factor)
        new = np.minimum(self.substeps * need.astype(int), MAX_SUBSTEPS)
        return None if np.array_equal(new, self.substeps) else new

    def _run_collocation(self, params, z0, g0, p):
        """Fast stepper with adaptive substeps; the robust stepper if that fails."""
        stats: dict = {"newton": self.stepper.newton}
        X0 = self.stepper.initial_state(z0, g0, params)
        tiers = self._tiers()
        # always from the fast tier: that a trial needed the robust one at some parameter
        # values (a fit's far start) says nothing of the next ones, and the robust tier
        # runs in CasADi's virtual machine, which a fit would then pay at every evaluation
        # (and for finite-difference gradients: it has no compiled sensitivities)
        for stepper in tiers:
            if not stepper.accepts(params):
                stats["fallback"] = "sigma or x_split differ from the pruned stepper's"
                continue
            for attempt in range(MAX_PASSES + 1):
                jit = self.jit and stepper.newton == "unrolled"
                Y, z_end = _run_chunked(lambda n: _trajectory(stepper, n, jit), X0, self.Ustep,
                                        p, self.model.N + 1)
                new = (self._refinement(z_end, Y, z0, stepper, params)
                       if attempt < MAX_PASSES
                       else None)
                if new is None:
                    break
                self._set_substeps(new)
            names = stepper.output_names
            nres = Y[names.index("newton_res")]
            if np.all(nres <= RESIDUAL_TOL) and np.all(Y[names.index("lag")] <= stepper.band):
                stats["newton"] = stepper.newton
                stats["iterations"] = (stepper.iterations, stepper.chord)
                stats["newton_extra"] = int(np.sum(Y[names.index("newton_extra")]))
                self._settled = stepper is tiers[0]
                break
            stats["fallback"] = (f"Newton residual {np.nanmax(nres):.3g} after "
                                 f"{int(self.substeps.sum())} steps")
        stats["steps"] = int(self.grid.size - 1)
        y0 = np.asarray(self.model.output_function(
            np.concatenate([X0[: self.model.N], [g0]]), z0, self.U[3, 0], X0[self.model.N + 2], p)).ravel()
        Y = np.column_stack([y0, Y[: len(HuxleyModel.OUTPUTS)]])
        return Y, stats

    # -- symbolic use (sensitivities, identification) -------------------------------------
    def symbolic_outputs(self, p: ca.MX, params: Parameters) -> ca.MX:
        """Outputs on the sample times as an MX expression of the parameter vector ``p``.

        The initial state depends on ``p`` through a rootfinder on the passive balance, so
        derivatives with respect to static parameters are right too. ``params`` gives the
        numeric values used for the structural choices (IDAS grid extent).
        """
        z0 = self._rest_z(p, params)
        g0 = p[Parameters.NAMES.index("gamma_rest")]
        if self.method == "collocation":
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
        else:
            if self._idas is None:
                self._build_idas(params)
            bg, l_ref = self._idas_grid
            c = bg.anchor(l_ref, params.x_per_m)
            mdl = self.model
            x0 = ca.vertcat(ca.MX.zeros(mdl.N), g0)
            res = self._idas(x0=x0, z0=z0, p=ca.vertcat(p, c), u=self.U)
            xf = ca.horzcat(x0, res["xf"])
            lm = np.concatenate([self.U[3], [float(self.trial.length_spline(self.grid[-1]))]])
            # CasADi #2806/#4063 report wrong IDAS sensitivities of algebraic outputs. As a
            # precaution only x is taken from IDAS and l̃_CE is re-solved from the force
            # balance at every output time (derivatives by the implicit function theorem);
            # tests/test_simulation.py checks the result against central differences.
            zg = ca.horzcat(z0, res["zf"])
            zf = self._z_solver(mdl).map(self.grid.size)(zg, ca.vertcat(xf, lm.reshape(1, -1),
                                                                     ca.repmat(ca.vertcat(c, p), 1, self.grid.size)))
            Y = mdl.output_function.map(self.grid.size)(xf, zf, lm.reshape(1, -1), c, p)
        return Y[:, self.sample_index.tolist()]

    def _z_polish(self, n: int) -> ca.Function:
        """:meth:`_z_solver` mapped over ``n`` outputs (built once per IDAS grid)."""
        key = (id(self.model), n)
        if getattr(self, "_z_polish_key", None) != key:
            self._z_polish_fun = self._z_solver(self.model).map(n)
            self._z_polish_key = key
        return self._z_polish_fun

    @staticmethod
    def _z_solver(mdl: HuxleyModel) -> ca.Function:
        """l̃_CE from the force balance given x, l_MTC, anchor and p (Newton, IFT derivatives)."""
        x = ca.vertcat(mdl.n, mdl.gamma)
        G = ca.Function("alg_z", [mdl.z, ca.vertcat(x, mdl.l_mtc, mdl.c, mdl.p)], [mdl.alg_expr])
        return ca.rootfinder("z_newton", "newton", G, {"abstol": 1e-13, "abstolStep": 1e-16,
                                                         "max_iter": 30})

    def _rest_z(self, p: ca.MX, params: Parameters):
        """l̃_CE at rest as a differentiable function of ``p`` (Newton from the brentq root)."""
        z0, _ = self.initial_state(params)
        zsym = ca.MX.sym("zr")
        psym = ca.MX.sym("pr", p.numel())
        G = ca.Function("rest_G", [zsym, psym],
                        [self.model.rest_residual(zsym, float(self.U[3, 0]), psym)])
        rf = ca.rootfinder("rest_newton", "newton", G, {"abstol": 1e-14, "max_iter": 50})
        return rf(z0, p)

    def sensitivities(self, params: Parameters, names=DYNAMIC):
        """Force on the samples [N] and its forward sensitivities d force / d θ
        (n_samples × len(names)) for the parameters named in ``names``.

        Collocation: the compiled implicit-function sensitivity step
        (RadauStepper.sensitivity_step). IDAS: CasADi's forward sensitivities of the
        integrator (the Jacobian of the symbolic outputs).
        """
        names = tuple(names)
        unknown = set(names) - set(Parameters.NAMES)
        if unknown:
            raise ValueError(f"unknown parameter(s): {', '.join(sorted(unknown))}")
        self._check_params(params)
        if self.method == "collocation":
            return self._collocation_sensitivities(params, names)
        idx = [Parameters.NAMES.index(n) for n in names]
        theta = ca.MX.sym("theta", len(idx))
        pnum = params.to_vector()
        p = ca.vertcat(*[theta[idx.index(i)] if i in idx else pnum[i]
                         for i in range(len(pnum))])
        if getattr(self, "_sens_key", None) != names:
            Y = self.symbolic_outputs(p, params)
            force = Y[HuxleyModel.OUTPUTS.index("force"), :].T
            self._sens_fun = ca.Function("sens", [theta], [force, ca.jacobian(force, theta)])
            self._sens_key = names
        try:
            f, J = self._sens_fun(pnum[idx])
        except RuntimeError as e:
            raise SimulationError(f"trial {self.trial.name!r}: IDAS sensitivities failed: "
                                  f"{_first_line(e)}") from None
        return np.asarray(f).ravel(), np.asarray(J)

    def _collocation_sensitivities(self, params: Parameters, names: tuple):
        """The compiled sensitivity trajectory on the current integration grid. A nominal
        run first fixes the substeps and the stepper tier the trial needs — but only when
        this simulator has not run yet, or when the sensitivity run shows that the grid
        does not suit these parameters (a step drifted too far or did not converge): in
        an optimisation the parameters change little between evaluations, so the
        sensitivity pass alone usually suffices."""
        z0, g0 = self.initial_state(params)
        p = params.to_vector()
        merged = self.samples_per_step > 1
        # (multi-sample steps are grouped from, and checked against, such a run)
        if not self._settled or (merged and self._merge is None):
            self._nominal_for_sensitivities(params, z0, g0, p)
        renominal = done = False
        drift = np.zeros(1)
        for attempt in range(MAX_PASSES + 2 if merged else 2):
            stepper = self.sens_stepper
            X0 = stepper.initial_state(z0, g0, params)
            S0 = self._initial_sensitivity(params, z0, names)
            if merged and self._merge is None:
                self._set_merge()
            U = self._merge["U"] if merged else self.Ustep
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
                    if not self._split_steps(self._off_reference(Y, params, p)):
                        self._reference = None
                        done = True
                        break
                    self._set_merge()
                    continue
                if self._split_steps(bad):     # multi-sample steps failed: one per sample there
                    self._set_merge()
                    continue
                if renominal:
                    break
                # single-sample steps failed: the grid itself needs refining for these values
                self._nominal_for_sensitivities(params, z0, g0, p)
                self._set_merge()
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
        if merged:
            return self._merged_outputs(Y, len(onames), params, z0, g0, X0, S0)
        force = np.concatenate([[self._force0(params, z0, g0, X0)], Y[0]])
        dforce = np.vstack([self._dforce0(params, z0, S0), Y[len(onames):].T])
        return force[self.sample_index], dforce[self.sample_index]

    # -- steps over several samples (sensitivity passes) ----------------------------------
    def _set_merge(self):
        """Group the base intervals into steps of up to ``samples_per_step`` intervals.

        A step may span several intervals only where each of them is integrated in one
        step (no substeps), no stimulus edge lies between them, and the material points
        moved at most :data:`MAX_DRIFT` over all of them in the last one-step-per-sample
        run (``self._drift``). A point where a step once had to end stays an end (the
        discretisation only refines, as the substeps do)."""
        k = self.samples_per_step
        g, B = self.base_grid, self.base_grid.size - 1
        drift = self._drift
        Ub = self.trial.interval_inputs(g, self.pulse_width)
        is_sample = np.zeros(B + 1, dtype=bool)
        is_sample[self.base_index] = True
        joinable = np.zeros(B + 1, dtype=bool)      # may base point b lie inside a step?
        joinable[1:B] = (is_sample[1:B] & (Ub[0, 1:] == Ub[0, :-1]) & (Ub[1, 1:] == Ub[1, :-1])
                         & (self.substeps[1:] == 1) & (self.substeps[:-1] == 1))
        # the first step alone: the rate of l̃_CE it ends with is exact (the state's initial
        # rate is 0), and the steps' interpolants use it
        joinable[1] = False
        if self._cuts is not None:
            joinable &= ~self._cuts
        starts, count, acc = [0], 1, drift[0]
        for b in range(1, B):
            if joinable[b] and count < k and acc + drift[b] <= MAX_DRIFT:
                count, acc = count + 1, acc + drift[b]
            else:
                starts.append(b)
                count, acc = 1, drift[b]
        cuts = np.zeros(B + 1, dtype=bool)
        cuts[starts] = True
        self._cuts = cuts if self._cuts is None else (self._cuts | cuts)
        starts = np.flatnonzero(self._cuts[:B])
        ends = np.append(starts[1:], B)
        # the steps: a group of base intervals, or the substeps of one refined interval
        points, inner = [g[0]], []        # inner: base points inside each step
        end_base = []                     # base point at each step's end (−1: a substep's)
        for a, b in zip(starts, ends):
            m = int(self.substeps[a]) if b == a + 1 else 1
            points.extend(np.linspace(g[a], g[b], m + 1)[1:])
            inner.extend([[]] * (m - 1) + [list(range(a + 1, b))])
            end_base.extend([-1] * (m - 1) + [b])
        grid = np.array(points)
        t0s, t1s = grid[:-1], grid[1:]
        spl = self.trial.length_spline
        U = self.trial.interval_inputs(grid, self.pulse_width)      # (stim, xb, t_k, a0…a3)
        dt = U[2] = np.diff(grid)
        # l_MTC on the step as the cubic through the spline at τ = 0, 1/3, 2/3, 1 in place of
        # the spline piece at the step's start: exact at the collocation points (1/3, 1),
        # which is all the stage equations use; within one spline piece it is that piece
        tau = np.array([0.0, 1 / 3, 2 / 3, 1.0])
        L = spl(t0s[:, None] + tau[None, :] * dt[:, None])
        V = np.vander(tau, 4, increasing=True)                   # in τ
        coef = np.linalg.solve(V, L.T)                           # 4 × n_steps, powers of τ
        U[3:7] = coef / dt[None, :] ** np.arange(4)[:, None]     # powers of t − t_k
        s = k - 1
        taus = np.ones((s, dt.size))
        lms = np.tile(spl(t1s), (s, 1))
        l_base = spl(g)
        for j, pts in enumerate(inner):
            for i, b in enumerate(pts):
                taus[i, j] = (g[b] - t0s[j]) / dt[j]
                lms[i, j] = l_base[b]
        U = np.vstack([U, taus, lms, spl(t1s, 1)])
        slot = np.full(B + 1, -1)        # for each base point: (step, row of its force)
        step_of = np.full(B + 1, -1)
        for j, b in enumerate(end_base):
            if b >= 0:
                step_of[b], slot[b] = j, 0
            for i, bi in enumerate(inner[j]):
                step_of[bi], slot[bi] = j, i + 1
        self._merge = dict(U=U, step_of=step_of, slot=slot, n_steps=dt.size, inner=inner)

    def _split_steps(self, bad: np.ndarray) -> bool:
        """Make the samples inside the multi-sample steps flagged ``bad`` step ends for
        good; False when no flagged step spans several samples."""
        pts = [b for j in np.flatnonzero(bad) for b in self._merge["inner"][j]]
        if not pts:
            return False
        self._cuts[pts] = True
        return True

    def _force_rows(self) -> np.ndarray:
        """Rows of a multi-sample step's output with the force at its end, then inside."""
        mg = self.sens_stepper.output_names
        return np.array([mg.index("force")]
                        + [mg.index(f"force{j}") for j in range(1, self.samples_per_step)])

    def _off_reference(self, Y, params, p) -> np.ndarray:
        """The steps whose force is farther than :data:`MERGE_FORCE_TOL` from the
        one-step-per-sample run just made with the same parameters, and the few steps
        before each (none flagged when there is no such run)."""
        ref = getattr(self, "_reference", None)
        bad = np.zeros(self._merge["n_steps"], dtype=bool)
        if ref is None or not np.array_equal(ref[0], p):
            return bad
        step_of, slot = self._merge["step_of"], self._merge["slot"]
        b = np.flatnonzero(step_of >= 0)
        F = Y[self._force_rows()[slot[b]], step_of[b]]
        off = np.abs(F - ref[1][b]) > MERGE_FORCE_TOL * params.F_max
        # a step off may be so through the steps before it (the state it starts from)
        for j in np.unique(step_of[b[off]]):
            bad[max(0, j - 2 * self.samples_per_step): j + 1] = True
        return bad

    def _merged_outputs(self, Y, n_onames, params, z0, g0, X0, S0):
        """Force and d force/dθ on the samples from the outputs of the multi-sample steps
        (force rows: ``force``, then ``force1`` …; sensitivity rows: one block of nθ per
        force, the step's end first)."""
        rows = self._force_rows()
        nth = len(self._theta_names)
        step_of, slot = self._merge["step_of"], self._merge["slot"]
        idx = self.base_index
        force = np.empty(idx.size)
        dforce = np.empty((idx.size, nth))
        at0 = idx == 0
        force[at0] = self._force0(params, z0, g0, X0)
        dforce[at0] = self._dforce0(params, z0, S0)
        j, sl = step_of[idx[~at0]], slot[idx[~at0]]
        force[~at0] = Y[rows[sl], j]
        blocks = n_onames + sl[:, None] * nth + np.arange(nth)[None, :]
        dforce[~at0] = Y[blocks, j[:, None]]
        return force, dforce

    def _nominal_for_sensitivities(self, params, z0, g0, p):
        Y, stats = self._run_collocation(params, z0, g0, p)
        if self.samples_per_step > 1:
            # what the multi-sample steps are grouped by (the drift over every base
            # interval) and checked against (the force at every base point)
            starts = np.concatenate([[0], np.cumsum(self.substeps)])
            z = Y[HuxleyModel.OUTPUTS.index("l_ce")] / params.l_ce_opt
            self._drift = np.add.reduceat(np.abs(np.diff(z)), starts[:-1]) * params.s_opt / (2 * params.h)
            self._reference = (p.copy(), Y[HuxleyModel.OUTPUTS.index("force"), starts])
        if stats["newton"] != "unrolled":
            raise SimulationError(f"trial {self.trial.name!r}: collocation sensitivities need "
                                  f"the unrolled stepper; this run needed {stats['newton']} "
                                  f"({stats.get('fallback', '')})")

    def _force0(self, params, z0, g0, X0):
        y0 = self.model.output_function(np.concatenate([X0[: self.model.N], [g0]]), z0,
                                        self.U[3, 0], X0[self.model.N + 2], params.to_vector())
        return float(y0[HuxleyModel.OUTPUTS.index("force")])

    def _dforce0(self, params, z0, S0):
        """d F_SEE(t0)/dθ at rest: F_SEE depends on p and on z0 only (n = 0)."""
        names = self.model.param_names
        zs, ps = ca.SX.sym("z"), ca.SX.sym("p", len(names))
        P = dict(zip(names, ca.vertsplit(ps)))
        f = elements.see_force(float(self.U[3, 0]) - zs * P["l_ce_opt"], P["F_max"],
                               P["l_see_slack"], P["eps_see"])
        J = ca.Function("df0", [zs, ps], [ca.jacobian(f, ca.vertcat(zs, ps))])(z0, params.to_vector())
        J = np.asarray(J).ravel()
        dz = S0[self.model.N + 1]
        idx = [names.index(n) for n in self._theta_names]
        return J[0] * dz + J[1:][idx]

    def _initial_sensitivity(self, params: Parameters, z0: float, names: tuple) -> np.ndarray:
        """dX0/dθ: n = 0, γ = γ_rest, l̃_CE from the passive balance, c from l̃_CE."""
        self._theta_names = names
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


def _first_line(e: Exception) -> str:
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    return lines[-1] if lines else repr(e)


def simulate(params: Parameters, trial: Trial, method: str = "collocation", **options) -> SimulationResult:
    """Simulate ``trial`` with ``params`` (MODEL.md §6) and return its outputs.

    ``method`` is "collocation" (Radau IIA, moving window) or "idas"; ``options`` go to
    :class:`Simulator` (``dxi``, ``x_lo``, ``x_hi``, ``max_shift``, ``idas_options``).
    """
    if not isinstance(params, Parameters):
        raise TypeError(f"params must be Parameters, got {type(params).__name__}")
    sim = Simulator(trial, method, pulse_width=params.pulse_width, params_for_grid=params
                    if method == "idas" else None, **options)
    return sim.run(params)
