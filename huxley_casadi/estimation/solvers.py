"""One start of a fit: IPOPT (:func:`solve_start`) or scipy's TRF from a starting point,
and what it did (:class:`StartResult`).

Every start's status is kept; only IPOPT's ``Solve_Succeeded`` (or one of TRF's own
tests, :data:`~huxley_casadi.estimation.options.TRF_STATUS`) counts as converged;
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

from ..records import jsonable
from ..simulation import SimulationError
from .callbacks import _Iteration, build_nlp
from .evaluation import Evaluation, Evaluator
from .options import ACCEPTABLE, SUCCESS, TRF_FTOL, TRF_MAX_NFEV, TRF_STATUS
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


