"""One least-squares fit as a picklable description (:class:`LeastSquaresProblem`), and
this process's simulators of its trials (:func:`simulator`, :func:`fresh_simulator`).

The NLP is single shooting over all trials at once::

    minimise_z   ½ ‖r(θ(z))‖²      subject to   z_lo ≤ z ≤ z_hi

with ``z`` the scaled parameters (:class:`~huxley_casadi.estimation.space.ParameterSpace`).
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..grid import DEFAULT_DXI
from .._version import MODEL_REVISION
from ..parameters import Parameters
from ..simulation import Simulator
from ..trial import Trial
from . import options
from .space import ParameterSpace


@dataclass
class LeastSquaresProblem:
    """One least-squares fit over a set of trials (picklable: it travels to worker processes).

    Parameters
    ----------
    label : what it is ("animal 3 static, round 1"), for progress and messages.
    trials : the trials simulated (each needs its measured force where the residual uses it).
    residual : an object with ``trial_residual(i, F)``, ``trial_jacobian(i, dF)``, ``size``,
        ``n_trials`` and ``rmse(models)`` (``cost.Eqn14Residual``, ``cost.WindowResidual``).
    base : the values of every parameter not fitted.
    space : the free parameters, scaling and bounds.
    sens_names : the parameter names whose sensitivities are computed; one fixed tuple
        per kind of problem (each distinct tuple compiles once, ~30 s, then is cached).
        It must contain the free names and every tied name.
    ties : parameter → (free parameter, ratio): the parameter follows ``ratio × free``
        (``l_pee_slack`` follows ``l_ce_opt``: docs/model.md §9 fixes l_PEE,0 = 1.0 · l_CE,opt).
    ipopt : IPOPT options on top of :data:`~huxley_casadi.estimation.options.IPOPT_OPTIONS`.
    rmse_scale : multiplies ``‖r‖`` to report the cost in the unit wanted (1: RMSE_rel in %
        of the residual's normalising force).
    fd_fallback : when a trial's sensitivities fail, compute its Jacobian by forward
        differences of the (robust) simulation instead of failing the evaluation.
    sens_groups : ``sens_names`` split into tuples that are each computed by one
        sensitivity pass (default: one pass over ``sens_names``). A problem whose names are
        the union of other problems' (the joint fit) re-uses their compiled steps this way
        instead of compiling a wider one (minutes per tuple); each pass costs about one
        plain simulation more than a single wide pass would.
    dxi : spacing of the bond-length grid [h] the trials are simulated on (default
        :data:`~huxley_casadi.grid.DEFAULT_DXI`; the joint fit's last pass uses half of it,
        see problems/joint.py).
    samples_per_step : the collocation sensitivity passes step over up to this many
        samples where the motion is slow (``Simulator``'s option of that name; 1: one
        step per sample).
    solver : "ipopt" (default) or "trf" (:data:`~huxley_casadi.estimation.options.SOLVERS`:
        a polish from an optimum).
    """

    label: str
    trials: list[Trial]
    residual: Any
    base: Parameters
    space: ParameterSpace
    sens_names: tuple[str, ...]
    ties: dict[str, tuple[str, float]] = field(default_factory=dict)
    ipopt: dict[str, Any] = field(default_factory=dict)
    method: str = "collocation"
    fd_fallback: bool = True
    sens_groups: tuple[tuple[str, ...], ...] = ()
    dxi: float = DEFAULT_DXI
    samples_per_step: int = 1
    solver: str = "ipopt"

    def __post_init__(self):
        if self.solver not in options.SOLVERS:
            raise ValueError(f"{self.label}: solver {self.solver!r}: expected one of "
                             f"{', '.join(options.SOLVERS)}")
        if not (np.isfinite(self.dxi) and self.dxi > 0):
            raise ValueError(f"{self.label}: dxi = {self.dxi!r}: expected a positive grid "
                             "spacing in units of h")
        if int(self.samples_per_step) != self.samples_per_step or self.samples_per_step < 1:
            raise ValueError(f"{self.label}: samples_per_step = {self.samples_per_step!r}: "
                             "expected a whole number ≥ 1")
        if self.sens_groups and tuple(n for g in self.sens_groups for n in g) != tuple(self.sens_names):
            raise ValueError(f"{self.label}: sens_groups {self.sens_groups} do not make up "
                             f"sens_names {self.sens_names}")
        if len(self.trials) != self.residual.n_trials:
            raise ValueError(f"{self.label}: {len(self.trials)} trials but the residual has "
                             f"{self.residual.n_trials}")
        missing = [n for n in (*self.space.names, *self.ties) if n not in self.sens_names]
        if missing:
            raise ValueError(f"{self.label}: sens_names lacks {', '.join(missing)}")
        for name, (src, _) in self.ties.items():
            if src not in self.space.names:
                raise ValueError(f"{self.label}: {name} is tied to {src}, which is not free")

    def params(self, z) -> Parameters:
        values = self.space.from_z(z)
        for name, (src, ratio) in self.ties.items():
            values[name] = ratio * values[src]
        return self.base.replace(**values)

    def ipopt_options(self) -> dict:
        return {**options.IPOPT_OPTIONS, **self.ipopt}

    @property
    def key(self) -> str:
        """A digest of everything that determines the fit (for checkpoints)."""
        h = hashlib.sha1()
        h.update(self.label.encode())
        for tr in self.trials:
            h.update(tr.name.encode())
            for a in (tr.t, tr.l_mtc, tr.pulse_times, tr.force):
                if a is not None:
                    h.update(np.ascontiguousarray(a).tobytes())
            if tr.smooth_length and tr.length_interpolation != "gcv":
                # (only then, so that the keys of GCV-smoothed trials match existing checkpoints)
                h.update(tr.length_interpolation.encode())
        h.update(self.base.to_vector().tobytes())
        h.update(json.dumps([self.space.names, self.space.lower, self.space.upper,
                             self.space.transforms, self.space.refs, self.sens_names,
                             sorted(self.ties.items()), sorted(self.ipopt_options().items(),
                                                                key=lambda kv: kv[0]),
                             self.method, type(self.residual).__name__,
                             [options.STALL_WINDOW, options.STALL_RTOL, options.STALL_ATOL,
                              "last <= before + tol"],
                             ["Gauss-Newton step in standard errors", options.GN_STEP_SE]]).encode())
        h.update(self.residual.digest().encode())
        h.update(f"model revision {MODEL_REVISION}".encode())
        if self.sens_groups:        # (only when set, so that existing checkpoints keep their keys)
            h.update(json.dumps(self.sens_groups).encode())
        if self.dxi != DEFAULT_DXI:   # (likewise)
            h.update(f"dxi {self.dxi!r}".encode())
        if self.samples_per_step != 1:   # (likewise)
            h.update(f"samples per step {int(self.samples_per_step)}".encode())
        if self.solver != "ipopt":       # (likewise)
            h.update(f"solver {self.solver} ftol {options.TRF_FTOL!r} "
                     f"max_nfev {options.TRF_MAX_NFEV}".encode())
        return h.hexdigest()[:20]

    @property
    def sens_passes(self) -> tuple[tuple[str, ...], ...]:
        """The tuples of names computed by one sensitivity pass each."""
        return tuple(self.sens_groups) or (tuple(self.sens_names),)


#: simulators of this process, keyed by trial digest (they do not depend on parameters)
_SIMULATORS: dict[tuple, Simulator] = {}


def _trial_key(tr: Trial, method: str) -> tuple:
    h = hashlib.sha1()
    for a in (tr.t, tr.l_mtc, tr.pulse_times):
        h.update(np.ascontiguousarray(a).tobytes())
    return (tr.name, method, tr.blebbistatin, tr.smooth_length, h.hexdigest())


def _cached(tr: Trial, method: str, pulse_width: float | None, dxi: float,
            samples_per_step: int) -> Simulator:
    """The process's :class:`Simulator` of ``tr`` as it is (built on first use)."""
    key = _trial_key(tr, method) + (pulse_width, float(dxi))
    if samples_per_step != 1:
        key += (int(samples_per_step),)
    sim = _SIMULATORS.get(key)
    if sim is None:
        sim = _SIMULATORS[key] = Simulator(tr, method, pulse_width=pulse_width, dxi=dxi,
                                           samples_per_step=samples_per_step)
    return sim


def simulator(tr: Trial, method: str = "collocation", pulse_width: float | None = None,
              dxi: float = DEFAULT_DXI, samples_per_step: int = 1) -> Simulator:
    """The process's :class:`Simulator` of ``tr`` on the grid of spacing ``dxi`` (built on
    first use, then re-used), reset (:meth:`Simulator.reset`).

    A simulator adapts to what it runs (substeps, the settled stepper tier), and one that
    kept this across fits made a start's numbers depend on the starts and fits the process
    ran before: a fit resumed from a checkpoint in a new process differed from an
    uninterrupted one (by 1.8e-4 of g2 in the test's). Every
    :class:`~huxley_casadi.estimation.Evaluator` (one per start, one for a fit's summary)
    takes its simulators from here, so a start is a function of the problem and its
    starting point alone and a resumed fit repeats the uninterrupted one bit for bit
    (tests/test_scale_and_resume.py; docs/numerics.md). Within a start
    the adaptation is kept: the first evaluation redoes the refinement passes its
    parameters need, which the later ones re-use. Reset, the simulator keeps its compiled
    steps and the trial's smoothing spline; resetting costs nothing measurable."""
    sim = _cached(tr, method, pulse_width, dxi, samples_per_step)
    reset = getattr(sim, "reset", None)     # (a stand-in, as tests use, has nothing to reset)
    return sim if reset is None else reset()


def fresh_simulator(tr: Trial, method: str = "collocation", pulse_width: float | None = None,
                    dxi: float = DEFAULT_DXI) -> Simulator:
    """A new :class:`Simulator` of ``tr``, with no history, for reported numbers (a model
    check, the truth's noise floor, a row of the cross-validation matrix), independent of
    the process's re-used simulators (:func:`simulator`), which an evaluator may be
    using at the time.

    It is built on the re-used one's Trial, whose smoothing spline of the recorded length
    is computed once (up to 1 s per trial), and loads the same compiled steps: building it
    costs ≈ 2 ms per trial, and running it the refinement passes it needs."""
    trial = _cached(tr, method, pulse_width, dxi, 1).trial
    return Simulator(trial, method, pulse_width=pulse_width, dxi=dxi)


def clear_simulators() -> None:
    """Forget this process's simulators (and the memory they hold). Numbers do not depend
    on it: :func:`simulator` resets the one it returns, and reported numbers use
    :func:`fresh_simulator`."""
    _SIMULATORS.clear()
