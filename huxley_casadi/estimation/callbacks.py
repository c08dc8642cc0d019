"""The NLP: ``nlpsol('ipopt')`` around an :class:`~huxley_casadi.estimation.evaluation.Evaluator`.

The simulations are compiled external functions evaluated numerically, so the evaluation
is wrapped as ``casadi.Callback`` objects: the objective (whose Jacobian is a gradient
callback) and a Gauss–Newton Hessian callback passed through the ``hess_lag`` option (the
pattern of CasADi's ``sysid.py`` example); an iteration callback reports progress and
stops a start whose cost has stalled; it also tells the progress display
(:func:`huxley_casadi.progress.current`) how many iterations the start has done.
"""
from __future__ import annotations

import contextlib
import math
from typing import Callable

import casadi as ca
import numpy as np

from .. import progress as progress_display
from . import options as solver_options
from .evaluation import Evaluator


class _EvaluatorCallback(ca.Callback):
    """A function of z (a dense n-vector) with one output, evaluated by an
    :class:`Evaluator`. Subclasses give :meth:`value` and the output of an interrupted
    evaluation, :meth:`nan` (Ctrl-C inside the callback only sets the evaluator's flag,
    see :meth:`Evaluator.interruptible`)."""

    def __init__(self, name, ev: Evaluator, n: int, opts=None):
        ca.Callback.__init__(self)
        self.ev, self.n = ev, n
        self.construct(name, opts or {})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.n, 1) if i == 0 else ca.Sparsity.dense(1, 1)

    def value(self, z: np.ndarray):
        raise NotImplementedError

    def nan(self):
        raise NotImplementedError

    def eval(self, arg):
        with self.ev.interruptible():
            return [self.value(np.asarray(arg[0]).ravel())]
        return [self.nan()]


class _Gradient(_EvaluatorCallback):
    """∂f/∂z = (Jᵀ r)ᵀ, the Jacobian of the objective callback (a 1 × n row)."""

    def get_n_in(self):
        return 2                       # z and the (unused) nominal output f

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, self.n)

    def value(self, z):
        e = self.ev(z)
        return ca.DM(e.J.T @ e.r).T if e.ok else self.nan()

    def nan(self):
        return ca.DM.nan(1, self.n)


class _Objective(_EvaluatorCallback):
    """f(z) = ½‖r(θ(z))‖², with its exact gradient as Jacobian."""

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, 1)

    def value(self, z):
        return self.ev(z, jacobian=False).cost

    def nan(self):
        return math.nan

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._grad = _Gradient(name, self.ev, self.n)   # keep it alive
        return self._grad


class _GaussNewton(_EvaluatorCallback):
    """triu(JᵀJ), the Gauss–Newton Hessian of ½‖r‖²."""

    def get_sparsity_out(self, i):
        return ca.Sparsity.upper(self.n)

    def value(self, z):
        e = self.ev(z)
        H = e.J.T @ e.J if e.ok else np.full((self.n, self.n), np.nan)
        return ca.triu(ca.DM(H))

    def nan(self):
        return ca.triu(ca.DM.nan(self.n, self.n))


class _Iteration(ca.Callback):
    """IPOPT's iteration callback: progress lines, the progress display's iteration
    count and the cost history."""

    def __init__(self, name, n: int, report: Callable[[int, float], None], ev: Evaluator | None = None,
                 stall: tuple[int, float, float] | None | str = "default"):
        ca.Callback.__init__(self)
        if stall == "default":          # read at construction (the options' current values)
            stall = (solver_options.STALL_WINDOW, solver_options.STALL_RTOL,
                     solver_options.STALL_ATOL)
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
            progress_display.current().iteration(self.k)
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


