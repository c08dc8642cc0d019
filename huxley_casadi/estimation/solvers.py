"""One start of a fit: IPOPT (:func:`solve_start`) or scipy's TRF from a starting point,
and what it did (:class:`StartResult`).

Every start's status is kept; only IPOPT's ``Solve_Succeeded``, our Gauss–Newton step
test (``Converged_GN_Step``, :data:`~huxley_casadi.estimation.options.GN_STEP_SE`) or one
of TRF's own tests (:data:`~huxley_casadi.estimation.options.TRF_STATUS`) counts as converged;
``Solved_To_Acceptable_Level`` and our ``Stalled_Cost`` are accepted but flagged. A failed
simulation fails the start, never raises.
"""
from __future__ import annotations

import math
import sys
import time
import warnings
from dataclasses import dataclass, field, fields
from typing import Mapping

import numpy as np

from .. import progress as progress_display
from ..records import jsonable
from ..simulation import SimulationError
from .callbacks import _Iteration, build_nlp
from .evaluation import Evaluation, Evaluator
from .options import (ACCEPTABLE, CONVERGED_GN, GN_STEP_SE, SUCCESS, TRF_FTOL, TRF_MAX_NFEV,
                      TRF_STATUS)
from .problem import LeastSquaresProblem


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


def gn_step_se(e: Evaluation | None, z, space) -> float:
    """The length of the Gauss–Newton step from ``z`` in standard errors of the estimate,
    ‖Jδ‖/σ with δ = −(JᵀJ)⁻¹Jᵀr and σ² = ‖r‖²/(m − p), from the evaluation ``e`` at ``z``
    (:data:`~huxley_casadi.estimation.options.GN_STEP_SE`). A parameter within 1e-3 of its
    range (in z) of a bound that the step would cross is held there. NaN when ``e`` is not
    a successful evaluation at ``z`` or there are no more residuals than parameters."""
    if e is None or not e.ok or e.J is None or z is None or not np.array_equal(e.z, z):
        return math.nan
    J, r = e.J, e.r
    m, p = J.shape
    if m <= p:
        return math.nan
    g = J.T @ r
    lo, hi = space.z_lower, space.z_upper
    near_lo, near_hi = z - lo <= 1e-3 * (hi - lo), hi - z <= 1e-3 * (hi - lo)
    free = np.ones(p, dtype=bool)
    step = np.zeros(p)
    while True:             # (each pass holds at least one more parameter, or ends)
        step[:] = 0.0
        if free.any():
            Jf = J[:, free]
            step[free] = -np.linalg.lstsq(Jf.T @ Jf, g[free], rcond=None)[0]
        out = (near_lo & (step < 0)) | (near_hi & (step > 0))
        if not out.any():
            break
        free &= ~out
    sigma2 = float(r @ r) / (m - p)
    return math.sqrt(float(np.sum((J @ step) ** 2)) / sigma2) if sigma2 > 0 else 0.0


class _Iterations(_Iteration):
    """IPOPT's iteration callback (progress, cost history, stall test) with our
    convergence test: the start stops when the Gauss–Newton step from the iterate is
    shorter than :data:`~huxley_casadi.estimation.options.GN_STEP_SE` standard errors."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.converged, self.gn_step, self._z = False, math.nan, None

    def eval(self, arg):
        self._z = np.asarray(arg[0]).ravel()      # (the iterate x: nlpsol's first output)
        return super().eval(arg)

    def _stalled(self) -> bool:
        try:
            self.gn_step = gn_step_se(self.ev.last_full, self._z, self.ev.problem.space)
        except (np.linalg.LinAlgError, ValueError):     # (no test: the stall test decides)
            self.gn_step = math.nan
        if self.gn_step <= GN_STEP_SE:
            self.converged = True
            return True
        return super()._stalled()


def _begin(problem: LeastSquaresProblem, z0, index: int, n_starts: int, progress: bool,
           stream) -> tuple[float, np.ndarray, Evaluator, _Printer]:
    """A start's beginning: its clock, ``z0`` clipped to the bounds, a new evaluator and
    the progress printer."""
    t0 = time.perf_counter()
    space = problem.space
    z0 = np.clip(np.asarray(z0, dtype=float).ravel(), space.z_lower, space.z_upper)
    return t0, z0, Evaluator(problem), _Printer(problem.label, index, n_starts, progress, stream)


def solve_start(problem: LeastSquaresProblem, z0, index: int = 0, n_starts: int = 1, *,
                progress: bool = False, stream=None) -> StartResult:
    """Run IPOPT (or TRF, ``problem.solver``) from ``z0``; never raises for a failed
    simulation or solve."""
    if problem.solver == "trf":
        return _solve_trf(problem, z0, index, n_starts, progress=progress, stream=stream)
    t0, z0, ev, printer = _begin(problem, z0, index, n_starts, progress, stream)
    space = problem.space
    it = _Iterations("ls_iteration", space.size, printer, ev)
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
        if it.converged and status == "User_Requested_Stop":
            status = CONVERGED_GN
            message = (f"the Gauss–Newton step is {it.gn_step:.2g} standard errors of the "
                       f"estimate (≤ {GN_STEP_SE:g})")
        elif it.stalled and status == "User_Requested_Stop":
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
    from scipy.optimize import least_squares   # (lazily: SciPy is slow to import)

    t0, z0, ev, printer = _begin(problem, z0, index, n_starts, progress, stream)
    space = problem.space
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
        progress_display.current().iteration(len(history))   # (a Jacobian per TRF iteration)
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


