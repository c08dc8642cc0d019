"""The :class:`Simulator` (built once per trial, re-run with new parameters), the
convenience function :func:`simulate`, and the compile recipes of the collocation steps
(:func:`step_recipes`, :func:`precompile`)."""
from __future__ import annotations

import time

import casadi as ca
import numpy as np

from ..grid import DEFAULT_DXI, DEFAULT_X_HI, DEFAULT_X_LO, BondGrid
from ..jit import compile_many, source_hash
from ..parameters import DYNAMIC, Parameters
from ..trial import Trial
from .base import Backend
from .collocation_backend import CollocationBackend
from .control import ATOL_FORCE, GROWN_SAMPLES, RTOL_FLUX
from .idas_backend import IdasBackend
from .result import SimulationResult, assemble, check_edge, verify
from .steps import (CHORD_ITERATIONS, DEFAULT_STEP_LAYOUT, NEWTON_ITERATIONS, STEP_LAYOUTS,
                    _sens_step, _stepper)

METHODS = ("collocation", "idas")
#: the F_max [N] a simulation accepts: from a myofibril's (≈ 1 µN; a single sarcomere
#: ≈ 1 nN) to far beyond the largest muscles' (a few kN). The model is scale-free in F_max
#: (the force balance is divided by it), so a value outside runs without complaint and
#: reports forces of 1e12 N or 1e-300 N: the number is wrong (a unit mix-up, a failed
#: estimate), not the simulation, and it is refused at the input.
F_MAX_RANGE = (1e-9, 1e6)
#: adaptive states a simulator keeps from before its resets (:meth:`Simulator.restore`)
KEPT_STATES = 16


def _delegated(name: str, doc: str) -> property:
    return property(lambda self: getattr(self.backend, name), doc=doc)


class Simulator:
    """A trial's simulation, built once and re-run with any parameter values.

    Building sets up the integration grid (the sample times and every stimulus edge) and
    loads the compiled steps; :meth:`run` then simulates the trial with any
    :class:`~huxley_casadi.parameters.Parameters` (docs/model.md §6) in milliseconds, and
    :meth:`sensitivities` gives the force and its derivatives with respect to named
    parameters (what the fits use). The integration itself is the ``backend``'s
    (:class:`CollocationBackend` or :class:`IdasBackend`), chosen by ``method``.

    Parameters
    ----------
    trial : Trial
        The recording to simulate: sample times [s], MTC length [m], stimulus pulse
        times [s]. Its measured force, if any, is not used.
    method : str, default "collocation"
        "collocation" (2-stage Radau IIA on a moving bond-length window, fast: what the
        fits use) or "idas" (CasADi's IDAS on a fixed grid: the reference, a few hundred
        times slower).
    dxi : float, default :data:`~huxley_casadi.grid.DEFAULT_DXI` (0.05)
        Spacing of the bond-length grid of material points [h] (Eqn 9).
    x_lo, x_hi : float, default :data:`~huxley_casadi.grid.DEFAULT_X_LO` (−1.0),
        :data:`~huxley_casadi.grid.DEFAULT_X_HI` (5.5)
        Extent of the grid [h]: for "collocation" the moving window, for "idas" the region
        kept covered by the fixed grid over the trial's CE excursion (sized from
        ``params_for_grid``).
    max_shift : int, default 63
        Collocation: the largest re-anchoring of the window in one step [cells].
    atol_force, rtol_flux : float or None, default None
        Collocation: tolerances of the time step on its local error estimate, of the CE
        force [F_max] and of the attached mass (relative to the trial's detachment
        integrals, Eqn 11); a step above either is cut into shorter ones and the trial
        re-run, at the simulator's first run. None (the default of a Simulator, built for
        fits: their steps and numbers stay those of the robustness refinement alone): no
        control. :func:`simulate` uses :data:`ATOL_FORCE` = 2e-4 and :data:`RTOL_FLUX` =
        0.2 (and grows the steps: ``samples_per_step``), which meet 5e-5 F_max and 0.2 % of
        the J1, J2 integrals against 4×-finer steps (docs/numerics.md, "Time step").
    idas_options : dict, optional
        Extra options for CasADi's IDAS (``method="idas"``).
    pulse_width : float, optional
        Width of a stimulus block [s] (docs/model.md §1); default ``Parameters().pulse_width``
        (4 ms). Parameters run on this simulator must have the same.
    params_for_grid : Parameters, optional
        IDAS only: the parameters whose CE excursion the fixed grid covers (default: those
        of the first run).
    newton : str, default "unrolled"
        Collocation: "unrolled" (fast, pruned; falls back to "rootfinder" for a run whose
        Newton residual or window lag is out of bounds) or "rootfinder" (robust).
    jit : bool, default True
        Collocation: compile the steps with the C compiler (cached on disk, see
        ``jit.py``); without a compiler they run in CasADi's virtual machine.
    samples_per_step : int, default 1
        Collocation: a step may span up to this many sampling intervals, with no stimulus
        edge inside, grouped by one rule (``plan.group_intervals``) and checked two ways.
        The sensitivity passes (fitting) join intervals where the material points move
        little (``plan.MAX_DRIFT``) and split the steps whose force is off the run on one
        step per sample (``plan.MERGE_FORCE_TOL``); the force inside comes from the step's
        interpolant of l̃_CE (docs/numerics.md, "Steps over several samples"). With
        ``atol_force``/``rtol_flux``, :meth:`run` grows its steps where the error estimate
        of the run on one step per sample allows, and splits those whose own estimate
        then misses the tolerance; the outputs at the samples inside are interpolated
        from the step ends, γ exactly (docs/numerics.md, "Time step"). Without the
        tolerances :meth:`run` steps once per sample. :func:`simulate` uses
        :data:`GROWN_SAMPLES` = 4.
    layout : str, default :data:`~huxley_casadi.simulation.steps.DEFAULT_STEP_LAYOUT`
        Collocation: the layout of the fast steps, plain and with sensitivities: "loop"
        (``collocation_loop.LoopStepper``) or "unrolled" (``collocation.RadauStepper``);
        the same numbers within rounding.

    Attributes
    ----------
    build_time : float
        Wall-clock time [s] spent building and preparing (compiling or loading steps).

    Raises
    ------
    ValueError, TypeError
        An unknown ``method`` or ``layout``, a ``trial`` that is not a Trial, a grid or
        ``samples_per_step`` out of range (one line naming the option).

    Examples
    --------
    >>> sim = hc.Simulator(trial)                 # doctest: +SKIP
    >>> r = sim.run(hc.Parameters.virtual_animal(1))
    >>> F, dF = sim.sensitivities(p, hc.DYNAMIC)  # force [N], d force / d θ
    """

    def __init__(self, trial: Trial, method: str = "collocation", *, dxi: float = DEFAULT_DXI,
                 x_lo: float = DEFAULT_X_LO, x_hi: float = DEFAULT_X_HI, max_shift: int = 63,
                 idas_options: dict | None = None, pulse_width: float | None = None,
                 params_for_grid: Parameters | None = None, newton: str = "unrolled",
                 jit: bool = True, samples_per_step: int = 1,
                 layout: str = DEFAULT_STEP_LAYOUT, atol_force: float | None = None,
                 rtol_flux: float | None = None):
        if method not in METHODS:
            raise ValueError(f"method {method!r}: expected one of {', '.join(METHODS)}")
        if not isinstance(trial, Trial):
            raise TypeError(f"trial must be a Trial, got {type(trial).__name__}")
        if layout not in STEP_LAYOUTS:
            raise ValueError(f"layout {layout!r}: expected one of {', '.join(STEP_LAYOUTS)}")
        if int(samples_per_step) != samples_per_step or samples_per_step < 1:
            raise ValueError(f"samples_per_step {samples_per_step!r}: expected a whole "
                             "number ≥ 1")
        self.trial = trial
        self.method = method
        self.dxi, self.x_lo, self.x_hi = float(dxi), float(x_lo), float(x_hi)
        BondGrid(self.dxi, self.x_lo, self.x_hi)  # validates
        self.max_shift = int(max_shift)
        self.newton = newton
        self.jit = bool(jit)
        self.samples_per_step = int(samples_per_step)
        self.layout = layout
        self.idas_options = dict(idas_options or {})
        self.pulse_width = pulse_width if pulse_width is not None else Parameters().pulse_width
        grid = dict(dxi=self.dxi, x_lo=self.x_lo, x_hi=self.x_hi)
        t0 = time.perf_counter()
        self.backend: Backend
        if method == "collocation":
            self.backend = CollocationBackend(
                trial, self.pulse_width, **grid, max_shift=self.max_shift, newton=newton,
                jit=self.jit, samples_per_step=self.samples_per_step, layout=layout,
                atol_force=atol_force, rtol_flux=rtol_flux)
        else:
            self.backend = IdasBackend(trial, self.pulse_width, **grid,
                                       options=self.idas_options)
            if params_for_grid is not None:
                self._check_params(params_for_grid)
                self.backend.build(params_for_grid)
        self._params_for_grid = params_for_grid
        self._last_sens = None      # the parameter vector of the last sensitivities
        self._kept: list = []       # (parameter vector, adaptive state) from before resets
        self.build_time = time.perf_counter() - t0

    def reset(self) -> "Simulator":
        """Forget what earlier runs adapted, and return this simulator.

        Collocation: the substeps that earlier parameter values needed (refinement only
        adds them), the stepper tier that last settled and the multi-sample plan; IDAS: a
        fixed grid sized from an earlier run's parameters (not from ``params_for_grid``).
        Afterwards the simulator computes what a new one computes, bit for bit (test):
        the compiled steps stay loaded, and the next run redoes only the refinement passes
        its own parameters need. A fit resets its simulators at every start
        (``estimation.simulator``), so that a start's numbers do not depend on what the
        process ran before it and a resumed fit repeats an uninterrupted one exactly."""
        if self.method == "collocation":
            if self._last_sens is not None:
                p = self._last_sens
                self._kept = [k for k in self._kept if not _same(k[0], p)][-(KEPT_STATES - 1):]
                self._kept.append((p, self.backend.adaptive_state()))
            self._last_sens = None
            self.backend.reset()
        elif self._params_for_grid is None:
            self.backend = IdasBackend(self.trial, self.pulse_width, dxi=self.dxi,
                                       x_lo=self.x_lo, x_hi=self.x_hi,
                                       options=self.idas_options)
        return self

    model = _delegated("model", "The model of the bond-length grid integrated.")
    grid = _delegated("grid", "The integration grid (samples, stimulus edges, substeps).")
    sample_index = _delegated("sample_index", "The samples' places in :attr:`grid`.")
    base_grid = _delegated("base_grid", "The samples and stimulus edges.")
    base_index = _delegated("base_index", "The samples' places in :attr:`base_grid`.")
    U = _delegated("U", "The per-interval inputs of :attr:`grid` (Trial.interval_inputs).")
    n_states = _delegated("n_states", "Differential and algebraic states of the DAE.")
    # collocation only
    stepper = _delegated("stepper", "The fast (or the requested robust) plain stepper.")
    sens_stepper = _delegated("sens_stepper", "The stepper of the sensitivity passes.")
    substeps = _delegated("substeps", "The equal steps of every base interval.")
    Ustep = _delegated("Ustep", "The steps' inputs (:attr:`U` with dt for t_k).")

    def restore(self, params: Parameters) -> bool:
        """Take up again the adaptive state this simulator had after its last sensitivity
        pass at ``params`` (to 1e-12 relative) before a :meth:`reset`; False when it kept
        none (another process, or more than :data:`KEPT_STATES` resets ago).

        What a fit's summary uses for a best start that a checkpoint holds: where that
        start ran in this process, the summary's Jacobian at its end point is then the
        start's own last one, as in an uninterrupted fit (docs/numerics.md)."""
        if self.method != "collocation":
            return False
        p = params.to_vector()
        for q, state in reversed(self._kept):
            if _same(q, p):
                self.backend.set_adaptive_state(state)
                return True
        return False

    def _check_params(self, params: Parameters):
        """Refuse parameters this simulator cannot run, or that no muscle has
        (:data:`F_MAX_RANGE`), with a one-line ``ValueError``."""
        lo, hi = F_MAX_RANGE
        if not lo <= params.F_max <= hi:
            raise ValueError(f"trial {self.trial.name!r}: parameter F_max = {params.F_max:.3g} N "
                             f"is not a plausible maximal isometric force (expected "
                             f"{lo:g} to {hi:g} N)")
        if params.pulse_width != self.pulse_width:
            raise ValueError(f"trial {self.trial.name!r}: the simulator was built for pulse width "
                             f"{self.pulse_width} s, parameters have {params.pulse_width} s")

    def initial_state(self, params: Parameters):
        """(l̃_CE, γ) at rest at the trial's start."""
        return self.backend.initial_state(params)

    def run(self, params: Parameters) -> SimulationResult:
        """Simulate with ``params``; raises :class:`SimulationError` on a failed solve."""
        self._check_params(params)
        self.build_time += self.backend.prepare(params)
        t0 = time.perf_counter()
        Y, stats = self.backend.run(params)
        wall = time.perf_counter() - t0
        result = assemble(self.trial, self.method, Y[:, self.backend.sample_index],
                          self.n_states, wall, stats)
        verify(result, params)
        if self.method == "collocation" and self.backend.tolerances:
            check_edge(result)
        return result

    def symbolic_outputs(self, p: ca.MX, params: Parameters) -> ca.MX:
        """Outputs on the sample times as an MX expression of the parameter vector ``p``.

        The initial state depends on ``p`` through a rootfinder on the passive balance, so
        derivatives with respect to static parameters are right too. ``params`` gives the
        numeric values used for the structural choices (IDAS grid extent).
        """
        return self.backend.symbolic_outputs(p, params)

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
        out = self.backend.sensitivities(params, names)
        self._last_sens = params.to_vector()
        return out


def _same(p: np.ndarray, q: np.ndarray) -> bool:
    return p.shape == q.shape and bool(np.all(np.abs(p - q) <= 1e-12 * np.abs(q)))


def simulate(params: Parameters, trial: Trial, method: str = "collocation", **options) -> SimulationResult:
    """Simulate ``trial`` with ``params`` (docs/model.md §6) and return its outputs.

    A one-off :class:`Simulator`; to run one trial with many parameter values, build the
    Simulator once and call its ``run``.

    Parameters
    ----------
    params : Parameters
        The model's parameters, SI units (docs/model.md §9 code names). F_max must lie in
        :data:`F_MAX_RANGE` [N]; c1, c2, c3 set the metabolic powers (an unknown one,
        None, enters as 0).
    trial : Trial
        Sample times [s], MTC length [m] and stimulus pulse times [s] of the recording.
    method : str, default "collocation"
        "collocation" (2-stage Radau IIA on a moving bond-length window) or "idas"
        (CasADi's IDAS, the reference; its fixed grid is sized for ``params``).
    **options
        Passed to :class:`Simulator`: ``dxi`` (0.05 h), ``x_lo`` (−1.0 h), ``x_hi``
        (5.5 h), ``max_shift`` (63 cells), ``newton`` ("unrolled"), ``jit`` (True),
        ``layout``, ``idas_options`` (defaults in parentheses), and the collocation's
        time-step tolerances ``atol_force`` (2e-4 F_max) and ``rtol_flux`` (0.2; None:
        no control) and ``samples_per_step`` (4: the steps may grow over up to 4 sample
        intervals where the error estimate allows), which a one-off simulation applies
        by default.

    Returns
    -------
    SimulationResult
        One value per sample of ``trial.t`` for each output: ``force`` [N] (F_SEE, what
        the transducer measures), ``f_ce``, ``f_pee`` [N], ``l_ce`` [m], ``gamma``, ``q``
        [1], ``j1``, ``j2`` [s⁻¹], ``p_cb``, ``p_act``, ``p_tot`` [W kg⁻¹], ``residual``
        [N], and more; every field with its unit in ``help(SimulationResult)`` and
        ``simulation.result.FIELDS``. ``.to_dataframe()``, ``.to_csv(path)``, ``.plot()``.

    Raises
    ------
    SimulationError
        The integrator or the force balance failed (the message names the trial, the time
        and the residual).
    ValueError, TypeError
        Parameters or options that the simulation refuses (one line naming them).

    Examples
    --------
    >>> r = hc.simulate(hc.Parameters.virtual_animal(1), trial)   # doctest: +SKIP
    >>> r               # one line: trial, method, samples, duration, peak force
    >>> df = r.to_dataframe()    # pandas, SI units; the units in df.attrs["units"]
    >>> fig = r.plot(trial)      # CE length, force, γ and q, metabolic power
    """
    if not isinstance(params, Parameters):
        raise TypeError(f"params must be Parameters, got {type(params).__name__}")
    if method == "collocation":
        options.setdefault("atol_force", ATOL_FORCE)
        options.setdefault("rtol_flux", RTOL_FLUX)
        options.setdefault("samples_per_step", GROWN_SAMPLES)
    sim = Simulator(trial, method, pulse_width=params.pulse_width, params_for_grid=params
                    if method == "idas" else None, **options)
    return sim.run(params)


def step_recipes(sens_groups=(), dxi: float = DEFAULT_DXI, *, x_lo: float = DEFAULT_X_LO,
                 x_hi: float = DEFAULT_X_HI, max_shift: int = 63,
                 samples_per_step: int = 1, layout: str = DEFAULT_STEP_LAYOUT) -> list:
    """The compile recipes (:func:`jit.compile_many`) of the collocation steps that a
    :class:`Simulator` with default options (and ``samples_per_step``, ``layout``) loads
    on this grid: the step, and for each tuple of parameter names in ``sens_groups`` the
    sensitivity step with respect to them. Sensitivity steps come first (they take the
    compiler longest)."""
    dxi, x_lo = float(dxi), float(x_lo)
    n = BondGrid(dxi, x_lo, float(x_hi)).n_points

    def stepper(outputs, samples=1):
        # the arguments of CollocationBackend._get_stepper / sens_stepper: the same objects
        return _stepper(n, dxi, x_lo, int(max_shift), "unrolled", outputs, NEWTON_ITERATIONS,
                        CHORD_ITERATIONS, samples, layout)

    # "label | what else the code depends on" (the label is what progress messages show)
    grid = f"{n}-point window, Δξ {dxi!r} h"
    multi = f", {int(samples_per_step)} samples per step" if samples_per_step > 1 else ""
    lay = f", {layout} layout" if layout != DEFAULT_STEP_LAYOUT else ""
    more = f" | x_lo {x_lo!r}, max_shift {int(max_shift)}{lay}, sources {source_hash()}"
    recipes = [(f"radau_sens_step d/d({', '.join(g)}), {grid}{multi}{more}",
                lambda g=tuple(g): _sens_step(stepper("force", int(samples_per_step)), g))
               for g in sens_groups]
    # (the plain step always steps once per sample: run and simulate)
    return recipes + [(f"radau_step, {grid}{more}", lambda: stepper("all").step)]


def precompile(sens_groups=(), dxi: float = DEFAULT_DXI, *, jobs: int | None = None,
               progress=None, **window) -> list[str]:
    """Compile, side by side, the steps of :func:`step_recipes` (``window``: its x_lo,
    x_hi, max_shift, samples_per_step, layout). What is in the cache is skipped without
    building it, and a later Simulator only loads it. Call it before handing fits to
    worker processes, which would otherwise each compile one step after another (or wait
    for another's). ``jobs``: compilers at once (default: the CPUs). Returns the names of
    the functions compiled."""
    return compile_many(step_recipes(sens_groups, dxi, **window), jobs=jobs,
                        progress=progress)
