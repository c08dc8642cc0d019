"""Parameter identification as IPOPT least-squares NLPs: the library pieces.

A :class:`LeastSquaresProblem` is a picklable description of one fit: the trials, a
residual (``huxley_casadi.cost``: Eqn 14 or force–length window means), the fixed
parameter values, the free parameters with their scaling and bounds
(:class:`ParameterSpace`) and the IPOPT options. The NLP is single shooting over all
trials at once::

    minimise_z   ½ ‖r(θ(z))‖²      subject to   z_lo ≤ z ≤ z_hi

with ``z`` the scaled parameters (``log θ`` for rates, time constants, κ and the static
parameters). Every trial is simulated by its compiled collocation
:class:`~huxley_casadi.Simulator`; ``Simulator.sensitivities`` gives ``∂F/∂θ`` by forward
sensitivities through the implicit function theorem, hence the exact gradient ``Jᵀr`` and
the Gauss–Newton Hessian ``JᵀJ`` (the pattern of CasADi's ``sysid.py`` example). The
simulations are compiled external functions evaluated numerically, so the evaluation is
wrapped for ``nlpsol('ipopt')`` as ``casadi.Callback`` objects: the objective (whose
Jacobian is a gradient callback) and a Gauss–Newton Hessian callback passed through the
``hess_lag`` option. One simulation-plus-sensitivity evaluation per ``z`` is memoised
(:class:`Evaluator`), so IPOPT's ``f``, ``∇f`` and Hessian requests at one iterate cost one
pass over the trials. See ``docs/identification.md`` for why and for measured numbers.

Multi-start (:func:`sample_starts`: scrambled Sobol or Latin hypercube, seeded) runs the
starts in separate processes (``concurrent.futures`` with the ``spawn`` context) or
through a Dask scheduler (:func:`run_starts`) — never threads around IPOPT: MUMPS is not
thread-safe. Every start's IPOPT status is kept; only ``Solve_Succeeded`` counts as
converged (``Solved_To_Acceptable_Level`` and our ``Stalled_Cost`` are accepted but
flagged; a problem polished by scipy's TRF instead, ``solver="trf"``, converges with one of
its own tests, :data:`TRF_STATUS`); a failed simulation fails the start, not the run. A
:class:`Checkpoint` is written after every finished start and a rerun resumes from it.

Identifiability at the optimum (:func:`identifiability`): Fisher information from the
residual Jacobian, standard errors, correlations and the eigen-decomposition that names
the poorly determined parameter combinations.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from .cost import Eqn14Residual as _Eqn14
from .errors import SolverFailure, UserError
from .model import MODEL_REVISION
from .parameters import Parameters
from .processes import run_in_processes
from .grid import DEFAULT_DXI
from .simulation import SimulationError, Simulator
from .trial import Trial

#: IPOPT statuses that count as converged, and those accepted but flagged
SUCCESS = ("Solve_Succeeded", "Converged_Gradient", "Converged_Cost", "Converged_Step",
           "Converged_Cost_Step")
ACCEPTABLE = ("Solved_To_Acceptable_Level", "Stalled_Cost")

#: the problem's ``solver``: IPOPT (every fit) or scipy's trust-region-reflective least
#: squares (``scipy.optimize.least_squares``, method "trf": Gauss–Newton steps in a trust
#: region, bounds by reflection), for a polish from an optimum, where IPOPT gains little
#: per iteration (the joint fit's second pass of animal 9: one Gauss–Newton step reached a
#: lower cost than IPOPT's five iterations; docs/identification.md §5).
SOLVERS = ("ipopt", "trf")
#: TRF's stop: the last step lowered the cost by less than TRF_FTOL of it (with the model's
#: prediction in agreement). With ~75 000 residuals, 1e-7 of the cost is a step of ~0.1
#: standard errors in the worst-determined direction.
TRF_FTOL = 1e-7
#: TRF statuses (scipy's codes) by our names; 0 (evaluations exhausted) is a failure
TRF_STATUS = {1: "Converged_Gradient", 2: "Converged_Cost", 3: "Converged_Step",
              4: "Converged_Cost_Step", 0: "Maximum_Evaluations_Exceeded"}
#: TRF's budget of cost evaluations per start. 20 sufficed for a polish from an optimum;
#: the joint fit in one pass (``joint_single_pass``) starts from the alternation, and
#: animal 6 ran out of 20 after 17 iterations with its cost still falling (2026-12-17,
#: docs/identification.md §5) — hence 40.
TRF_MAX_NFEV = 40

#: Our own stop for a least-squares cost that no longer decreases (IPOPT's acceptable-level
#: test uses an absolute change in f for f < 1: far too strict for the dynamic cost, where
#: f = ½ RMSE² ≈ 0.1–1): after STALL_WINDOW iterations whose best cost is within
#: tol = max(STALL_RTOL·f, STALL_ATOL) of the cost f before them, and whose last cost is not
#: above f + tol (IPOPT returns the last iterate, not the best), the start stops with
#: status "Stalled_Cost" — accepted and flagged, like an acceptable-level stop. RTOL 1e-4
#: in f is 5e-5 relative in RMSE; ATOL 1e-6 in f (RMSE in %) is what matters for the tiny
#: static costs (RMSE ~0.01 %: 1e-4 percentage points, i.e. 1e-6 F_max, over 5 iterations).
STALL_WINDOW = 5
STALL_RTOL = 1e-4
STALL_ATOL = 1e-6

#: Default IPOPT options (the Hessian is the Gauss–Newton one, given through hess_lag).
#: The simulated forces carry a small discretisation ripple in some parameters (a CE that
#: shortens quickly through a slack SEE crosses bond-length cells; the tetanic plateau then
#: varies periodically in l_CE,opt with a period of one cell: ~3e-4 F_max with model
#: revision 1, ≤ 4.5e-5 with revision 2, docs/identification.md §5), so near the optimum
#: the line search can stall before ``tol`` is met. The acceptable-level test stops a start
#: that has made no progress (|Δf| ≤ 1e-7 in f = ½ RMSE², RMSE in %) for 5 iterations
#: with a scaled NLP error ≤ 1e-2; such a start is accepted but flagged.
IPOPT_OPTIONS: dict[str, Any] = {
    "tol": 1e-8,
    "acceptable_tol": 1e-2,
    "acceptable_obj_change_tol": 1e-7,
    "acceptable_iter": 5,
    "max_iter": 100,
    "mu_strategy": "adaptive",
    "print_level": 0,
    "sb": "yes",
}

# ---------------------------------------------------------------------------------------
# bounds (SI) and the box the dynamic starts are drawn from
# ---------------------------------------------------------------------------------------
#: Bounds of the dynamic parameters (MODEL.md §8 step 2), about a decade beyond the
#: article's Table 3 envelope on either side for the rates, wide for the time constants
#: (which the 4-ms block stimulus makes meaningful from a few ms up) and κ.
DYNAMIC_BOUNDS: dict[str, tuple[float, float]] = {
    "f1": (30.0, 2e4),          # s⁻¹ (Table 3: 3.4e2 … 1.4e3)
    "g2": (1e2, 2e6),           # s⁻¹ (1.6e3 … 1.4e5)
    "g3": (5.0, 5e4),           # s⁻¹ (1.3e2 … 3.9e3)
    "tau_act": (3e-3, 0.3),     # s (0.022 … 0.090)
    "tau_deact": (5e-3, 0.3),   # s (0.053 … 0.083)
    "kappa": (0.02, 2.0),       # - (0.15 … 0.79)
}
#: Starts are drawn (log-uniformly) from the article's Table 3 envelope widened by a
#: factor 1.5 either side: a start in a far corner of the bounds (f1 = 2e4 s⁻¹ with
#: τ_act = 0.3 s) costs many iterations and often a failed simulation, and tells nothing
#: a start inside the published range does not.
DYNAMIC_START_BOX: dict[str, tuple[float, float]] = {
    "f1": (3.4e2 / 1.5, 1.4e3 * 1.5),
    "g2": (1.6e3 / 1.5, 1.4e5 * 1.5),
    "g3": (1.3e2 / 1.5, 3.9e3 * 1.5),
    "tau_act": (0.022 / 1.5, 0.090 * 1.5),
    "tau_deact": (0.053 / 1.5, 0.083 * 1.5),
    "kappa": (0.15 / 1.5, 0.79 * 1.5),
}


# ---------------------------------------------------------------------------------------
# scaling
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ParameterSpace:
    """Free parameters, their scaling and bounds.

    ``z = log θ`` for a "log" parameter (rates, time constants, κ, and the positive static
    parameters: what matters for all of them is the relative change, and IPOPT then sees
    steps of comparable size), ``z = θ / ref`` for a "lin" one. Bounds are in SI.
    """

    names: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    transforms: tuple[str, ...]
    refs: tuple[float, ...] = ()

    def __post_init__(self):
        n = len(self.names)
        refs = self.refs or tuple(math.sqrt(abs(lo * hi)) or 1.0 for lo, hi in zip(self.lower, self.upper))
        object.__setattr__(self, "refs", tuple(float(r) for r in refs))
        if not (len(self.lower) == len(self.upper) == len(self.transforms) == len(self.refs) == n):
            raise ValueError("ParameterSpace: names, bounds, transforms and refs differ in length")
        for name, lo, hi, tr in zip(self.names, self.lower, self.upper, self.transforms):
            if name not in Parameters.NAMES:
                raise ValueError(f"ParameterSpace: unknown parameter {name!r}")
            if tr not in ("log", "lin"):
                raise ValueError(f"ParameterSpace: parameter {name}: transform {tr!r} must be 'log' or 'lin'")
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"ParameterSpace: parameter {name}: bounds [{lo!r}, {hi!r}] are not ordered")
            if tr == "log" and lo <= 0:
                raise ValueError(f"ParameterSpace: parameter {name}: log scaling needs a lower bound > 0")

    @classmethod
    def from_bounds(cls, bounds: Mapping[str, tuple[float, float]], transforms: Mapping[str, str] | None = None):
        names = tuple(bounds)
        tr = tuple((transforms or {}).get(n, "log") for n in names)
        return cls(names, tuple(float(bounds[n][0]) for n in names),
                   tuple(float(bounds[n][1]) for n in names), tr)

    @property
    def size(self) -> int:
        return len(self.names)

    def to_z(self, values: Mapping[str, float]) -> np.ndarray:
        out = []
        for n, tr, ref in zip(self.names, self.transforms, self.refs):
            v = float(values[n])
            out.append(math.log(v) if tr == "log" else v / ref)
        return np.array(out)

    def from_z(self, z) -> dict[str, float]:
        z = np.asarray(z, dtype=float).ravel()
        return {n: (math.exp(zi) if tr == "log" else zi * ref)
                for n, zi, tr, ref in zip(self.names, z, self.transforms, self.refs)}

    def dtheta_dz(self, z) -> np.ndarray:
        """dθ_j/dz_j (the scaling is diagonal)."""
        z = np.asarray(z, dtype=float).ravel()
        return np.array([math.exp(zi) if tr == "log" else ref
                         for zi, tr, ref in zip(z, self.transforms, self.refs)])

    @property
    def z_lower(self) -> np.ndarray:
        return self.to_z(dict(zip(self.names, self.lower)))

    @property
    def z_upper(self) -> np.ndarray:
        return self.to_z(dict(zip(self.names, self.upper)))

    def clip(self, values: Mapping[str, float]) -> dict[str, float]:
        return {n: min(max(float(values[n]), lo), hi) for n, lo, hi in zip(self.names, self.lower, self.upper)}

    def at_bound(self, values: Mapping[str, float], rtol: float = 1e-3) -> list[str]:
        """Names whose value lies within ``rtol`` (in z) of a bound."""
        z = self.to_z(values)
        lo, hi = self.z_lower, self.z_upper
        span = hi - lo
        return [n for n, zi, l, h, s in zip(self.names, z, lo, hi, span)
                if zi - l < rtol * s or h - zi < rtol * s]


def sample_starts(space: ParameterSpace, n: int, seed: int, *, method: str = "sobol",
                  box: Mapping[str, tuple[float, float]] | None = None) -> np.ndarray:
    """``n`` starting points in z (rows), quasi-random in ``box`` (default: the bounds).

    ``method`` "sobol": the first ``n`` points of a scrambled Sobol sequence of 2^m ≥ n
    points (``scipy.stats.qmc.Sobol``, seeded); "lhs": a Latin hypercube (seeded). The
    box is clipped to the bounds and sampled uniformly in z (log-uniformly for "log").
    """
    from scipy.stats import qmc

    if n < 1:
        raise ValueError(f"number of starts {n!r} must be >= 1")
    d = space.size
    if method == "sobol":
        m = max(0, int(math.ceil(math.log2(n))))
        u = qmc.Sobol(d, scramble=True, seed=seed).random_base2(m)[:n]
    elif method == "lhs":
        u = qmc.LatinHypercube(d, seed=seed).random(n)
    else:
        raise ValueError(f"start method {method!r}: expected 'sobol' or 'lhs'")
    lo, hi = space.z_lower, space.z_upper
    if box is not None:
        blo = space.to_z(space.clip({k: box[k][0] for k in space.names}))
        bhi = space.to_z(space.clip({k: box[k][1] for k in space.names}))
        lo, hi = np.maximum(lo, blo), np.minimum(hi, bhi)
    return lo + u * (hi - lo)


# ---------------------------------------------------------------------------------------
# the problem and its evaluation
# ---------------------------------------------------------------------------------------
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
        (``l_pee_slack`` follows ``l_ce_opt``: MODEL.md §9 fixes l_PEE,0 = 1.0 · l_CE,opt).
    ipopt : IPOPT options on top of :data:`IPOPT_OPTIONS`.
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
    solver : "ipopt" (default) or "trf" (:data:`SOLVERS`: a polish from an optimum).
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
        if self.solver not in SOLVERS:
            raise ValueError(f"{self.label}: solver {self.solver!r}: expected one of "
                             f"{', '.join(SOLVERS)}")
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
        return {**IPOPT_OPTIONS, **self.ipopt}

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
                # (only then: the keys of GCV-smoothed trials stay those of older checkpoints)
                h.update(tr.length_interpolation.encode())
        h.update(self.base.to_vector().tobytes())
        h.update(json.dumps([self.space.names, self.space.lower, self.space.upper,
                             self.space.transforms, self.space.refs, self.sens_names,
                             sorted(self.ties.items()), sorted(self.ipopt_options().items(),
                                                                key=lambda kv: kv[0]),
                             self.method, type(self.residual).__name__,
                             [STALL_WINDOW, STALL_RTOL, STALL_ATOL, "last <= before + tol"]]).encode())
        h.update(self.residual.digest().encode())
        h.update(f"model revision {MODEL_REVISION}".encode())
        if self.sens_groups:        # (only when set: the keys of older checkpoints stay valid)
            h.update(json.dumps(self.sens_groups).encode())
        if self.dxi != DEFAULT_DXI:   # (likewise)
            h.update(f"dxi {self.dxi!r}".encode())
        if self.samples_per_step != 1:   # (likewise)
            h.update(f"samples per step {int(self.samples_per_step)}".encode())
        if self.solver != "ipopt":       # (likewise)
            h.update(f"solver {self.solver} ftol {TRF_FTOL!r} max_nfev {TRF_MAX_NFEV}".encode())
        return h.hexdigest()[:20]

    @property
    def sens_passes(self) -> tuple[tuple[str, ...], ...]:
        """The tuples of names computed by one sensitivity pass each."""
        return tuple(self.sens_groups) or (tuple(self.sens_names),)


def sensitivities(sim: Simulator, params: Parameters, passes) -> tuple[np.ndarray, np.ndarray]:
    """Force and ``∂F/∂θ`` for the names of every pass, side by side (one
    :meth:`Simulator.sensitivities` call per pass)."""
    F, cols = None, []
    for names in passes:
        F, dF = sim.sensitivities(params, names)
        cols.append(dF)
    return F, (cols[0] if len(cols) == 1 else np.hstack(cols))


#: simulators of this process, keyed by trial digest (they do not depend on parameters)
_SIMULATORS: dict[tuple, Simulator] = {}


def _trial_key(tr: Trial, method: str) -> tuple:
    h = hashlib.sha1()
    for a in (tr.t, tr.l_mtc, tr.pulse_times):
        h.update(np.ascontiguousarray(a).tobytes())
    return (tr.name, method, tr.blebbistatin, tr.smooth_length, h.hexdigest())


def simulator(tr: Trial, method: str = "collocation", pulse_width: float | None = None,
              dxi: float = DEFAULT_DXI, samples_per_step: int = 1) -> Simulator:
    """The process's :class:`Simulator` of ``tr`` on the grid of spacing ``dxi`` (built on
    first use, then re-used)."""
    key = _trial_key(tr, method) + (pulse_width, float(dxi))
    if samples_per_step != 1:
        key += (int(samples_per_step),)
    sim = _SIMULATORS.get(key)
    if sim is None:
        sim = _SIMULATORS[key] = Simulator(tr, method, pulse_width=pulse_width, dxi=dxi,
                                           samples_per_step=samples_per_step)
    return sim


def fresh_simulator(tr: Trial, method: str = "collocation", pulse_width: float | None = None,
                    dxi: float = DEFAULT_DXI) -> Simulator:
    """A new :class:`Simulator` of ``tr``, with no history, for reported numbers (a model
    check, the truth's noise floor, a row of the cross-validation matrix).

    The process's re-used one (:func:`simulator`) keeps the substeps that earlier parameter
    values needed, so a number reported from it would depend on what the process ran
    before: by 6e-7 of the truth's RMSE_rel on the test data after a few far-off points
    (test). The new one refines only for what it runs. It is built on the re-used one's
    Trial, whose smoothing spline of the recorded length is computed once (up to 1 s per
    trial), and loads the same compiled steps: building it costs ≈ 2 ms per trial, and
    running it the refinement passes it redoes."""
    trial = simulator(tr, method, pulse_width, dxi).trial
    return Simulator(trial, method, pulse_width=pulse_width, dxi=dxi)


def clear_simulators() -> None:
    """Forget this process's simulators. A :class:`Simulator` keeps the substeps and the
    Newton tier it needed (its discretisation only refines), so results depend on what
    it simulated before; clearing makes a run repeat another process's exactly. Reported
    numbers use :func:`fresh_simulator` instead."""
    _SIMULATORS.clear()


@dataclass
class Evaluation:
    """Residual ``r``, Jacobian ``J = ∂r/∂z`` and the model forces at one ``z``."""

    z: np.ndarray
    ok: bool
    r: np.ndarray | None = None
    J: np.ndarray | None = None
    forces: list | None = None
    message: str = ""
    fd_trials: tuple = ()

    @property
    def cost(self) -> float:
        return 0.5 * float(self.r @ self.r) if self.ok else math.nan


class Evaluator:
    """Simulations and sensitivities of all trials of a problem, memoised per ``z``.

    ``ev(z)`` gives the residual and its Jacobian (forward sensitivities: about five plain
    simulations' worth); ``ev(z, jacobian=False)`` the residual alone (plain simulations),
    which is what IPOPT's line search needs at trial points it may reject. ``stats``
    counts both kinds of evaluation, their wall time and the time inside the simulators.

    With ``problem.samples_per_step`` > 1 every evaluation is the full one: the forces of
    plain simulations (one step per sample) would differ from those of the multi-sample
    sensitivity passes by up to ``simulation.MERGE_FORCE_TOL``, and IPOPT's line search
    would compare costs of two discretisations. (Nearly every trial point is accepted in
    these fits, so its full evaluation is then re-used for the gradient.)
    """

    def __init__(self, problem: LeastSquaresProblem):
        self.problem = problem
        pw = problem.base.pulse_width
        self.sims = [simulator(tr, problem.method, pw, problem.dxi, problem.samples_per_step)
                     for tr in problem.trials]
        sn = problem.sens_names
        n = problem.space.size
        # T[k, j] = ∂θ_{sens k}/∂θ_{free j} before the diagonal z-scaling
        T = np.zeros((len(sn), n))
        for j, name in enumerate(problem.space.names):
            T[sn.index(name), j] = 1.0
        for name, (src, ratio) in problem.ties.items():
            T[sn.index(name), problem.space.names.index(src)] += ratio
        self._T = T
        self._full: Evaluation | None = None
        self._value: Evaluation | None = None
        self.interrupted = False
        self.stats = dict(n_eval=0, n_value=0, n_failed=0, n_fd=0, eval_time=0.0, sim_time=0.0)

    @contextlib.contextmanager
    def interruptible(self):
        """Inside a CasADi callback: turn Ctrl-C into a flag (CasADi would report the
        exception as an evaluation error and IPOPT would carry on); the iteration callback
        then stops IPOPT and :func:`solve_start` raises ``KeyboardInterrupt``."""
        try:
            yield
        except KeyboardInterrupt:
            self.interrupted = True

    @property
    def last_full(self) -> Evaluation | None:
        """The last evaluation with the Jacobian (None before the first)."""
        return self._full

    def __call__(self, z, jacobian: bool = True) -> Evaluation:
        if self.interrupted:
            return Evaluation(z=np.asarray(z, dtype=float).ravel(), ok=False, message="interrupted")
        z = np.asarray(z, dtype=float).ravel()
        jacobian = jacobian or self.problem.samples_per_step > 1     # (see the docstring)
        for memo in (self._full, None if jacobian else self._value):
            if memo is not None and np.array_equal(z, memo.z):
                return memo
        t0 = time.perf_counter()
        ev = self._evaluate(z, jacobian)
        self.stats["n_eval" if jacobian else "n_value"] += 1
        self.stats["n_failed"] += not ev.ok
        self.stats["eval_time"] += time.perf_counter() - t0
        if jacobian:
            self._full = ev
        else:
            self._value = ev
        return ev

    def _evaluate(self, z, jacobian: bool = True) -> Evaluation:
        """Residual of every trial at ``z`` and, with ``jacobian``, its Jacobian in z
        (sensitivities; forward differences for a trial whose sensitivities fail, when the
        problem allows it)."""
        pb = self.problem
        try:
            P = pb.params(z)
        except ValueError as e:
            return Evaluation(z=z.copy(), ok=False, message=str(e))
        Tz = self._T * pb.space.dtheta_dz(z)[None, :] if jacobian else None
        rs, Js, Fs, fd = [], [], [], []
        for i, sim in enumerate(self.sims):
            ts = time.perf_counter()
            try:
                if not jacobian:
                    F = sim.run(P).force
                else:
                    try:
                        F, dF = sensitivities(sim, P, pb.sens_passes)
                        dFz = dF @ Tz
                    except SimulationError:
                        if not pb.fd_fallback:
                            raise
                        F, dFz = self._fd_jacobian(sim, z)
                        fd.append(sim.trial.name)
                    Js.append(pb.residual.trial_jacobian(i, dFz))
            except SimulationError as e:
                return Evaluation(z=z.copy(), ok=False, message=str(e))
            finally:
                self.stats["sim_time"] += time.perf_counter() - ts
            rs.append(pb.residual.trial_residual(i, F))
            Fs.append(F)
        r = np.concatenate(rs)
        if not jacobian:
            if not np.all(np.isfinite(r)):
                return Evaluation(z=z.copy(), ok=False, message="non-finite residual")
            return Evaluation(z=z.copy(), ok=True, r=r, forces=Fs)
        J = np.vstack(Js)
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
            return Evaluation(z=z.copy(), ok=False, message="non-finite residual or Jacobian")
        self.stats["n_fd"] += len(fd)
        return Evaluation(z=z.copy(), ok=True, r=r, J=J, forces=Fs, fd_trials=tuple(fd))

    def _fd_jacobian(self, sim: Simulator, z, h: float = 1e-5):
        """Forward differences in z of the robust simulation (fallback only). The step is
        a compromise between truncation (O(h)) and the force's Newton-tolerance noise
        (~1e-8 F_max, i.e. ~1e-3 relative in the derivative at h = 1e-5)."""
        F0 = sim.run(self.problem.params(z)).force
        cols = []
        for j in range(z.size):
            zj = z.copy()
            zj[j] += h
            cols.append((sim.run(self.problem.params(zj)).force - F0) / h)
        return F0, np.column_stack(cols)

    def cost(self, z) -> float:
        """½‖r‖² from plain simulations (no sensitivities; for finite-difference checks) —
        or, with ``samples_per_step`` > 1, of the discretisation the gradient is of."""
        if self.problem.samples_per_step > 1:
            return self(z).cost
        P = self.problem.params(z)
        r = np.concatenate([self.problem.residual.trial_residual(i, sim.run(P).force)
                            for i, sim in enumerate(self.sims)])
        return 0.5 * float(r @ r)


# ---------------------------------------------------------------------------------------
# the NLP: CasADi callbacks around the evaluator
# ---------------------------------------------------------------------------------------
class _Gradient(ca.Callback):
    """∂f/∂z = (Jᵀ r)ᵀ, the Jacobian of the objective callback (a 1 × n row)."""

    def __init__(self, name, ev: Evaluator, n: int, opts=None):
        ca.Callback.__init__(self)
        self.ev, self.n = ev, n
        self.construct(name, opts or {})

    def get_n_in(self):
        return 2                       # z and the (unused) nominal output f

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.n, 1) if i == 0 else ca.Sparsity.dense(1, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, self.n)

    def eval(self, arg):
        with self.ev.interruptible():
            e = self.ev(np.asarray(arg[0]).ravel())
            return [ca.DM(e.J.T @ e.r).T if e.ok else ca.DM.nan(1, self.n)]
        return [ca.DM.nan(1, self.n)]


class _Objective(ca.Callback):
    """f(z) = ½‖r(θ(z))‖², with its exact gradient as Jacobian."""

    def __init__(self, name, ev: Evaluator, n: int, opts=None):
        ca.Callback.__init__(self)
        self.ev, self.n = ev, n
        self.construct(name, opts or {})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.n, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, 1)

    def eval(self, arg):
        with self.ev.interruptible():
            return [self.ev(np.asarray(arg[0]).ravel(), jacobian=False).cost]
        return [math.nan]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._grad = _Gradient(name, self.ev, self.n)   # keep it alive
        return self._grad


class _GaussNewton(ca.Callback):
    """triu(JᵀJ), the Gauss–Newton Hessian of ½‖r‖²."""

    def __init__(self, name, ev: Evaluator, n: int, opts=None):
        ca.Callback.__init__(self)
        self.ev, self.n = ev, n
        self.construct(name, opts or {})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.n, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.upper(self.n)

    def eval(self, arg):
        with self.ev.interruptible():
            e = self.ev(np.asarray(arg[0]).ravel())
            H = e.J.T @ e.J if e.ok else np.full((self.n, self.n), np.nan)
            return [ca.triu(ca.DM(H))]
        return [ca.triu(ca.DM.nan(self.n, self.n))]


class _Iteration(ca.Callback):
    """IPOPT's iteration callback: progress lines and the cost history."""

    def __init__(self, name, n: int, report: Callable[[int, float], None], ev: "Evaluator | None" = None,
                 stall: tuple[int, float, float] | None | str = "default"):
        ca.Callback.__init__(self)
        if stall == "default":          # read at construction (the module's current values)
            stall = (STALL_WINDOW, STALL_RTOL, STALL_ATOL)
        self.n, self.report, self.k, self.ev = n, report, 0, ev
        self.stall, self.stalled = stall, False
        self.history: list[float] = []
        self.construct(name, {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.dense(1, 1)
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.n, 1)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        if self.ev is not None and self.ev.interrupted:
            return [1]                  # non-zero: IPOPT stops (User_Requested_Stop)
        with (self.ev.interruptible() if self.ev is not None else contextlib.nullcontext()):
            f = float(arg[1])
            self.history.append(f)
            self.report(self.k, f)
            self.k += 1
            self.stalled = self._stalled()
        return [1 if self.stalled or (self.ev is not None and self.ev.interrupted) else 0]

    def _stalled(self) -> bool:
        if self.stall is None or len(self.history) <= self.stall[0]:
            return False
        w, rtol, atol = self.stall
        before, best = self.history[-w - 1], min(self.history[-w:])
        tol = max(rtol * abs(before), atol)
        return math.isfinite(before) and before - best <= tol and self.history[-1] <= before + tol


def build_nlp(ev: Evaluator, options: dict | None = None, iteration: _Iteration | None = None):
    """``nlpsol('ipopt')`` for ``ev``'s problem; returns (solver, keep-alive objects)."""
    n = ev.problem.space.size
    obj = _Objective("ls_objective", ev, n)
    gn = _GaussNewton("ls_gauss_newton", ev, n)
    z = ca.MX.sym("z", n)
    lam_f = ca.MX.sym("lam_f")
    hess = ca.Function("nlp_hess_l", [z, ca.MX.sym("p", 0), lam_f, ca.MX.sym("lam_g", 0)],
                       [lam_f * gn(z)], ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
    # failed evaluations are counted and reported per start; CasADi need not print each one
    opts = {"hess_lag": hess, "print_time": False, "show_eval_warnings": False,
            "ipopt": dict(options or ev.problem.ipopt_options())}
    if iteration is not None:
        opts["iteration_callback"] = iteration
    solver = ca.nlpsol("ls_fit", "ipopt", {"x": z, "f": obj(z)}, opts)
    return solver, (obj, gn, hess, iteration)


# ---------------------------------------------------------------------------------------
# one start
# ---------------------------------------------------------------------------------------
@dataclass
class StartResult:
    """What one start of a fit did (values in SI)."""

    index: int
    start: dict[str, float]
    values: dict[str, float]
    cost: float                  # ½‖r‖² at the end (nan if the last evaluation failed)
    rmse: float                  # ‖r‖ × rmse_scale (RMSE_rel in % for Eqn 14)
    status: str                  # IPOPT return status, or "SimulationError: …"
    success: bool                # status in SUCCESS
    accepted: bool               # success, or acceptable-level (then flagged)
    flagged: bool
    iterations: int
    n_eval: int                  # evaluations with sensitivities (gradient, Hessian)
    n_failed_eval: int
    n_fd: int
    wall_time: float
    eval_time: float
    sim_time: float
    message: str = ""
    history: list[float] = field(default_factory=list)
    interrupted: bool = False
    n_value: int = 0             # evaluations of the cost alone (line-search trial points)
    #: the start's last evaluation with the Jacobian, when it was at the end point: the
    #: fit's summary re-uses it instead of evaluating there again (in memory only: not in
    #: :meth:`to_dict`, so a start resumed from a checkpoint has none)
    final: Evaluation | None = field(default=None, repr=False, compare=False)

    @property
    def failed(self) -> bool:
        return not self.accepted

    def to_dict(self) -> dict:
        return jsonable({f.name: getattr(self, f.name) for f in fields(self) if f.name != "final"})

    @classmethod
    def from_dict(cls, d: Mapping) -> "StartResult":
        d = dict(d)
        for k in ("cost", "rmse"):
            if d.get(k) is None:
                d[k] = math.nan
        return cls(**d)


class _Printer:
    def __init__(self, label: str, index: int, n_starts: int, enabled: bool, stream=None,
                 every: int = 1):
        self.label, self.index, self.n = label, index, n_starts
        self.enabled, self.stream, self.every = enabled, stream, every
        self.t0 = time.perf_counter()

    def __call__(self, k: int, f: float):
        if self.enabled and k % self.every == 0:
            rmse = math.sqrt(2 * f) if f >= 0 else math.nan
            print(f"[{self.label}] start {self.index + 1} of {self.n}: iteration {k:3d}, "
                  f"RMSE {rmse:.4f} %, {time.perf_counter() - self.t0:6.1f} s",
                  file=self.stream or sys.stderr, flush=True)


def solve_start(problem: LeastSquaresProblem, z0, index: int = 0, n_starts: int = 1, *,
                progress: bool = False, stream=None) -> StartResult:
    """Run IPOPT (or TRF, ``problem.solver``) from ``z0``; never raises for a failed
    simulation or solve."""
    if problem.solver == "trf":
        return _solve_trf(problem, z0, index, n_starts, progress=progress, stream=stream)
    t0 = time.perf_counter()
    space = problem.space
    z0 = np.clip(np.asarray(z0, dtype=float).ravel(), space.z_lower, space.z_upper)
    ev = Evaluator(problem)
    printer = _Printer(problem.label, index, n_starts, progress, stream)
    it = _Iteration("ls_iteration", space.size, printer, ev)
    solver, keep = build_nlp(ev, iteration=it)
    interrupted = False
    message = ""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            sol = solver(x0=z0, lbx=space.z_lower, ubx=space.z_upper)
        z = np.asarray(sol["x"]).ravel()
        st = solver.stats()
        status = str(st.get("return_status", "unknown"))
        iters = int(st.get("iter_count", it.k))
        if it.stalled and status == "User_Requested_Stop":
            status = "Stalled_Cost"
            message = (f"cost decreased by less than max({it.stall[1]:g} relative, "
                       f"{it.stall[2]:g}) over the last {it.stall[0]} iterations")
    except KeyboardInterrupt:
        raise
    except RuntimeError as e:          # an exception escaped the callbacks
        z, status, iters, message = z0, "Error_In_Evaluation", it.k, _last_line(e)
        if "KeyboardInterrupt" in str(e):
            interrupted = True
    if ev.interrupted:
        raise KeyboardInterrupt
    return _start_result(ev, index, z0, z, status, message, iters, it.history, t0,
                         interrupted=interrupted)


def _start_result(ev: Evaluator, index: int, z0, z, status: str, message: str,
                  iterations: int, history, t0: float, interrupted: bool = False) -> StartResult:
    """The :class:`StartResult` of a solve that ended at ``z`` with ``status``: the cost
    from a last evaluation there (a failed one turns a converged status into
    ``Failed_Final_Evaluation``), the evaluator's counts, the wall time since ``t0``."""
    space = ev.problem.space
    last = ev(z, jacobian=False)
    full = ev.last_full
    final = full if full is not None and full.ok and np.array_equal(full.z, z) else None
    if not last.ok:
        message = message or last.message
        if status in SUCCESS + ACCEPTABLE:
            status = "Failed_Final_Evaluation"
    success = status in SUCCESS
    accepted = success or status in ACCEPTABLE
    return StartResult(index=index, start=space.from_z(z0), values=space.from_z(z),
                       cost=last.cost, rmse=math.sqrt(2 * last.cost) if last.ok else math.nan,
                       status=status, success=success, accepted=accepted,
                       flagged=accepted and not success, iterations=iterations,
                       n_eval=ev.stats["n_eval"], n_failed_eval=ev.stats["n_failed"],
                       n_fd=ev.stats["n_fd"], wall_time=time.perf_counter() - t0,
                       eval_time=ev.stats["eval_time"], sim_time=ev.stats["sim_time"],
                       message=message, history=list(history), interrupted=interrupted,
                       n_value=ev.stats["n_value"], final=final)


def _solve_trf(problem: LeastSquaresProblem, z0, index: int, n_starts: int, *,
               progress: bool, stream) -> StartResult:
    """:func:`solve_start` with ``scipy.optimize.least_squares`` (method "trf"). A trial
    point whose simulation fails gets an infinite residual, which TRF answers by shrinking
    its trust region; a failed Jacobian ends the start as failed."""
    from scipy.optimize import least_squares

    t0 = time.perf_counter()
    space = problem.space
    z0 = np.clip(np.asarray(z0, dtype=float).ravel(), space.z_lower, space.z_upper)
    ev = Evaluator(problem)
    printer = _Printer(problem.label, index, n_starts, progress, stream)
    history: list[float] = []
    n_res = []

    def fun(z):
        e = ev(z, jacobian=False)
        if e.ok:
            n_res[:] = [e.r.size]
            return e.r
        if not n_res:                 # (the start itself: nothing to compare with)
            raise SimulationError(e.message)
        return np.full(n_res[0], np.inf)

    def jac(z):
        e = ev(z)
        if not e.ok:
            raise SimulationError(e.message)
        printer(len(history), e.cost)
        history.append(e.cost)
        return e.J

    message, status = "", "Error_In_Evaluation"
    z = z0
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            sol = least_squares(fun, z0, jac=jac, bounds=(space.z_lower, space.z_upper),
                                method="trf", ftol=TRF_FTOL, x_scale=1.0,
                                max_nfev=TRF_MAX_NFEV)
        z, message = np.asarray(sol.x), sol.message
        status = TRF_STATUS.get(sol.status, f"TRF_{sol.status}")
    except KeyboardInterrupt:
        raise
    except (SimulationError, ValueError) as e:
        message = _last_line(e)
    return _start_result(ev, index, z0, z, status, message, len(history), history, t0)


def _last_line(e: Exception) -> str:
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    return lines[-1] if lines else repr(e)


def _solve_task(problem: LeastSquaresProblem, z0, index: int, n_starts: int, progress: bool):
    """Worker entry point (module level: picklable under 'spawn' and by Dask)."""
    try:
        return solve_start(problem, z0, index, n_starts, progress=progress)
    except KeyboardInterrupt:
        return StartResult(index=index, start=problem.space.from_z(z0), values=problem.space.from_z(z0),
                           cost=math.nan, rmse=math.nan, status="Interrupted", success=False,
                           accepted=False, flagged=False, iterations=0, n_eval=0,
                           n_failed_eval=0, n_fd=0, wall_time=0.0, eval_time=0.0, sim_time=0.0,
                           interrupted=True)


# ---------------------------------------------------------------------------------------
# checkpoints and many starts
# ---------------------------------------------------------------------------------------
class Checkpoint:
    """Finished starts of every problem of a run, in one JSON file (atomic writes).

    A problem is identified by :attr:`LeastSquaresProblem.key`; a start by its index and
    its starting point, so a rerun of the same command finds its finished starts.
    """

    VERSION = 1

    def __init__(self, path):
        self.path = Path(path) if path is not None else None
        self.data: dict = {"version": self.VERSION, "problems": {}}
        if self.path is not None and self.path.exists():
            try:
                d = json.loads(self.path.read_text())
            except (OSError, json.JSONDecodeError) as e:
                raise UserError(f"{self.path}: unreadable checkpoint ({e}); delete it to start afresh") from None
            if d.get("version") == self.VERSION:
                self.data = d

    def finished(self, problem: LeastSquaresProblem, starts: np.ndarray) -> dict[int, StartResult]:
        entry = self.data["problems"].get(problem.key, {})
        out = {}
        for k, d in entry.get("starts", {}).items():
            i = int(k)
            if i < len(starts) and np.allclose(problem.space.to_z(d["start"]),
                                               np.clip(starts[i], problem.space.z_lower,
                                                       problem.space.z_upper), rtol=0, atol=1e-12):
                out[i] = StartResult.from_dict(d)
        return out

    def record(self, problem: LeastSquaresProblem, result: StartResult) -> None:
        entry = self.data["problems"].setdefault(problem.key, {"label": problem.label, "starts": {}})
        entry["starts"][str(result.index)] = result.to_dict()
        self.save()

    def put(self, key: str, value) -> None:
        """Store another JSON-serialisable result of the run (e.g. a finished stage)."""
        self.data.setdefault("extra", {})[key] = jsonable(value)
        self.save()

    def get(self, key: str):
        return self.data.get("extra", {}).get(key)

    def save(self) -> None:
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(self.data, indent=1))
        os.replace(tmp, self.path)


def warm_up(problem: LeastSquaresProblem) -> float:
    """Compile (or load from the disk cache) the sensitivity step once in this process,
    before worker processes start, so that they do not all compile it at once. Returns
    the time taken [s]."""
    t0 = time.perf_counter()
    tr = min(problem.trials, key=lambda t: t.t.size)
    sim = simulator(tr, problem.method, problem.base.pulse_width, problem.dxi,
                    problem.samples_per_step)
    P = problem.params(np.clip(problem.space.to_z(
        {n: getattr(problem.base, n) for n in problem.space.names}),
        problem.space.z_lower, problem.space.z_upper))
    with contextlib.suppress(SimulationError):
        sensitivities(sim, P, problem.sens_passes)
    return time.perf_counter() - t0


def run_starts(problem: LeastSquaresProblem, starts, *, workers: int = 1,
               scheduler: str | None = None, checkpoint: Checkpoint | None = None,
               progress: bool = False, stream=None) -> list[StartResult]:
    """Solve ``problem`` from every row of ``starts`` (z); returns the results by index.

    ``workers`` > 1: separate processes (``spawn``); 1: in this process. ``scheduler``: the
    address of a ``dask.distributed`` scheduler (needs the ``[distributed]`` extra); the
    starts are submitted to it instead. Finished starts are taken from and written to
    ``checkpoint``. On Ctrl-C the finished starts stay in the checkpoint and the
    ``KeyboardInterrupt`` propagates.
    """
    starts = np.atleast_2d(np.asarray(starts, dtype=float))
    n = len(starts)
    ckpt = checkpoint or Checkpoint(None)
    done = ckpt.finished(problem, starts)
    out = stream or sys.stderr

    def finish(res: StartResult):
        if res.interrupted:
            raise KeyboardInterrupt
        done[res.index] = res
        ckpt.record(problem, res)
        if progress:
            state = "ok" if res.success else ("accepted (flagged)" if res.accepted else "FAILED")
            print(f"[{problem.label}] start {res.index + 1} of {n} finished: {res.status} ({state}), "
                  f"{res.iterations} iterations, RMSE {res.rmse:.4f} %, {res.wall_time:.1f} s",
                  file=out, flush=True)

    todo = [i for i in range(n) if i not in done]
    if progress and len(done):
        print(f"[{problem.label}] resuming: {len(done)} of {n} starts finished in the checkpoint",
              file=out, flush=True)
    if todo and scheduler:
        _run_dask(problem, starts, todo, scheduler, progress, finish)
    elif todo and workers > 1 and len(todo) > 1:
        warm_up(problem)
        run_in_processes(_solve_task, [(problem, starts[i], i, n, progress) for i in todo],
                         workers, finish)
    else:
        for i in todo:
            finish(solve_start(problem, starts[i], i, n, progress=progress, stream=stream))
    return [done[i] for i in range(n)]


def _run_dask(problem, starts, todo, address, progress, finish):
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise UserError("--scheduler needs dask.distributed: pip install 'huxley_casadi[distributed]'") from None
    try:
        client = Client(address, timeout="30s")
    except (OSError, TimeoutError) as e:
        raise UserError(f"cannot connect to the Dask scheduler at {address!r}: {e}") from None
    try:
        futs = [client.submit(_solve_task, problem, starts[i], i, len(starts), progress,
                              pure=False, key=f"{problem.key}-start-{i}") for i in todo]
        for fut in as_completed(futs):
            finish(fut.result())
    finally:
        client.close()


def best_start(results: Sequence[StartResult]) -> StartResult:
    """The accepted start of lowest cost; :class:`SolverFailure` when none was accepted."""
    ok = [r for r in results if r.accepted and math.isfinite(r.cost)]
    if not ok:
        lines = "; ".join(f"start {r.index + 1}: {r.status}" for r in results)
        raise SolverFailure(f"no start converged ({lines})")
    return min(ok, key=lambda r: r.cost)


# ---------------------------------------------------------------------------------------
# a whole fit: starts, best, checks at the optimum
# ---------------------------------------------------------------------------------------
@dataclass
class FitResult:
    """A finished fit: every start, the best one, and the checks at its optimum."""

    label: str
    names: list[str]
    values: dict[str, float]            # best start's free values (SI)
    params: Parameters                  # the full parameter set at the optimum
    rmse: float                         # ‖r‖ at the optimum (problem units, see residual)
    best_index: int
    starts: list[StartResult]
    identifiability: Identifiability | None
    per_trial_rmse: dict[str, float]
    max_residual: float                 # largest force-balance residual at the optimum [N]
    at_bound: list[str]
    wall_time: float
    part_rmse: dict = field(default_factory=dict)   # a JointResidual's parts (see there)

    @property
    def n_failed(self) -> int:
        return sum(r.failed for r in self.starts)

    def to_dict(self) -> dict:
        return jsonable(dict(
            label=self.label, names=self.names, values=self.values, rmse=self.rmse,
            best_start=self.best_index, at_bound=self.at_bound, wall_time=self.wall_time,
            max_force_balance_residual=self.max_residual,
            max_force_balance_residual_rel=self.max_residual / self.params.F_max,
            per_trial_rmse=self.per_trial_rmse, part_rmse=self.part_rmse,
            starts=[r.to_dict() for r in self.starts],
            identifiability=self.identifiability.to_dict() if self.identifiability else None))


def fit(problem: LeastSquaresProblem, starts, *, workers: int = 1, scheduler: str | None = None,
        checkpoint: Checkpoint | None = None, progress: bool = False, stream=None) -> FitResult:
    """Solve from every start, take the best accepted one, and check it.

    At the optimum: the residual Jacobian (identifiability) — the best start's own last
    evaluation where it was at the end point (:attr:`StartResult.final`), else one more
    evaluation there (a start resumed from a checkpoint) — and a plain simulation of
    every trial, which raises if any force-balance residual exceeds 1e-8 F_max
    (``Simulator`` verifies every sample); the largest is reported.
    """
    t0 = time.perf_counter()
    results = run_starts(problem, starts, workers=workers, scheduler=scheduler,
                         checkpoint=checkpoint, progress=progress, stream=stream)
    best = best_start(results)
    e = best.final
    z = e.z if e is not None else problem.space.to_z(best.values)
    for r in results:        # (the Jacobians and forces are not kept with the result)
        r.final = None
    P = problem.params(z)
    ev = Evaluator(problem)
    if e is None:
        e = ev(z)
    ident = None
    if e.ok and e.J.shape[0] > e.J.shape[1]:
        rs = problem.residual.row_scale() if hasattr(problem.residual, "row_scale") else None
        ident = identifiability(e.J, e.r, problem.space.names, rs)
    per_trial, max_res = {}, 0.0
    models = []
    for sim in ev.sims:
        res = sim.run(P)
        models.append(res.force)
        max_res = max(max_res, res.max_residual)
    for i, (tr, F) in enumerate(zip(problem.trials, models)):
        ri = problem.residual.trial_residual(i, F)
        per_trial[tr.name] = float(math.sqrt(problem.residual.n_trials) * np.linalg.norm(ri)) \
            if isinstance(problem.residual, _Eqn14) else float(np.linalg.norm(ri))
    rmse = float(problem.residual.rmse(models))
    parts = problem.residual.part_rmse(models) if hasattr(problem.residual, "part_rmse") else {}
    return FitResult(label=problem.label, names=list(problem.space.names), values=dict(best.values),
                     params=P, rmse=rmse, best_index=best.index, starts=results,
                     identifiability=ident, per_trial_rmse=per_trial, max_residual=max_res,
                     at_bound=problem.space.at_bound(best.values),
                     wall_time=time.perf_counter() - t0, part_rmse=parts)


# ---------------------------------------------------------------------------------------
# identifiability
# ---------------------------------------------------------------------------------------
@dataclass
class Identifiability:
    """Local identifiability at an optimum, in z = log θ (relative changes).

    ``fim``: Gauss–Newton Fisher information ``J_Fᵀ J_F / σ²`` of the data about z, with
    ``J_F = ∂F/∂z`` on every sample and σ the force-noise SD estimated from the residuals
    (iid Gaussian force noise). ``cov``: the covariance of the least-squares estimate (the
    sandwich ``(JᵀJ)⁻¹ Jᵀ Σ_r J (JᵀJ)⁻¹``, equal to ``fim⁻¹`` when the residual weights are
    uniform). ``se``: standard errors of z, i.e. relative standard errors of θ for log
    parameters. ``eigenvalues``/``eigenvectors``: of ``fim`` (ascending); an eigenvector
    ``v`` with eigenvalue λ is the combination ``Σ v_j log θ_j`` determined to ±1/√λ.
    """

    names: list[str]
    sigma: float
    fim: np.ndarray
    cov: np.ndarray
    se: np.ndarray
    corr: np.ndarray
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    n_obs: int

    @property
    def condition(self) -> float:
        lo, hi = self.eigenvalues[0], self.eigenvalues[-1]
        return float(hi / lo) if lo > 0 else math.inf

    def weak_directions(self, se_threshold: float = 0.1, min_weight: float = 0.15) -> list[dict]:
        """Eigen-directions determined worse than ``se_threshold`` (in log units: 0.1 ≈ 10 %)."""
        out = []
        for lam, v in zip(self.eigenvalues, self.eigenvectors.T):
            se = 1.0 / math.sqrt(lam) if lam > 0 else math.inf
            if se < se_threshold:
                continue
            v = v * np.sign(v[np.argmax(np.abs(v))])
            terms = sorted(((float(c), n) for c, n in zip(v, self.names) if abs(c) >= min_weight),
                           key=lambda t: -abs(t[0]))
            out.append(dict(se=se, eigenvalue=float(lam), vector=dict(zip(self.names, map(float, v))),
                            combination=" ".join(f"{c:+.2f}·log {n}" for c, n in terms)))
        return out

    def to_dict(self) -> dict:
        return jsonable(dict(names=self.names, sigma=self.sigma, n_obs=self.n_obs,
                             fim=self.fim, cov=self.cov, se_log=self.se, corr=self.corr,
                             eigenvalues=self.eigenvalues, eigenvectors=self.eigenvectors,
                             condition=self.condition, weak_directions=self.weak_directions()))


def identifiability(J: np.ndarray, r: np.ndarray, names: Sequence[str], row_scale=None) -> Identifiability:
    """Identifiability from the residual Jacobian ``J = ∂r/∂z`` and residual ``r``.

    ``row_scale``: ``r = row_scale · (F_model − F_meas)`` per row (the residual's weights);
    with it the force-noise σ and the data's Fisher information are in force units, and the
    covariance is the sandwich of the weighted estimate. Without it, the rows are taken as
    iid (σ in residual units).
    """
    J = np.asarray(J, dtype=float)
    r = np.asarray(r, dtype=float).ravel()
    m, p = J.shape
    if m <= p:
        raise ValueError(f"identifiability: {m} residuals for {p} parameters")
    s = np.ones(m) if row_scale is None else np.asarray(row_scale, dtype=float).ravel()
    e = r / s
    sigma2 = float(e @ e) / (m - p)
    JF = J / s[:, None]
    fim = JF.T @ JF / sigma2
    A = J.T @ J
    Ainv = np.linalg.pinv(A)
    cov = Ainv @ (J.T @ (J * (sigma2 * s * s)[:, None])) @ Ainv
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    lam, V = np.linalg.eigh(fim)
    return Identifiability(names=list(names), sigma=math.sqrt(sigma2), fim=fim, cov=cov, se=se,
                           corr=corr, eigenvalues=lam, eigenvectors=V, n_obs=m)


# ---------------------------------------------------------------------------------------
# writing results
# ---------------------------------------------------------------------------------------
def jsonable(v):
    """Plain JSON types (numpy → Python, NaN/inf → None, tuples → lists)."""
    if isinstance(v, Mapping):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist())
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if v is None or isinstance(v, str):
        return v
    return str(v)


def write_json(path, data) -> Path:
    """Write ``data`` as indented JSON, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(jsonable(data), indent=2, ensure_ascii=False) + "\n")
    os.replace(tmp, path)
    return path


def write_csv(path, header: Sequence[str], rows: Sequence[Sequence]) -> Path:
    """A CSV table (numbers with 6 significant digits), atomically."""
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow([f"{x:.6g}" if isinstance(x, (float, np.floating)) else x for x in row])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text(buf.getvalue())
    os.replace(tmp, path)
    return path


def provenance(options: Mapping | None = None, **extra) -> dict:
    """Versions of the package, CasADi, NumPy, SciPy and Python, plus ``options``."""
    import platform

    import scipy

    from . import __version__

    return jsonable(dict(package="huxley_casadi", package_version=__version__,
                         model_revision=MODEL_REVISION,
                         casadi_version=ca.__version__, numpy_version=np.__version__,
                         scipy_version=scipy.__version__, python_version=platform.python_version(),
                         options=dict(options or {}), **extra))
