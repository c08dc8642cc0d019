"""Residual and Jacobian of a problem at one ``z``, memoised (:class:`Evaluator`).

Every trial is simulated by its compiled collocation :class:`~huxley_casadi.Simulator`;
``Simulator.sensitivities`` gives ``∂F/∂θ`` by forward sensitivities through the implicit
function theorem, hence the exact gradient ``Jᵀr`` and the Gauss–Newton Hessian ``JᵀJ``.
One simulation-plus-sensitivity evaluation per ``z`` is memoised, so the solver's ``f``,
``∇f`` and Hessian requests at one iterate cost one pass over the trials.
"""
from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass

import numpy as np

from ..parameters import Parameters
from ..simulation import SimulationError, Simulator
from .problem import LeastSquaresProblem, simulator


def sensitivities(sim: Simulator, params: Parameters, passes) -> tuple[np.ndarray, np.ndarray]:
    """Force and ``∂F/∂θ`` for the names of every pass, side by side (one
    :meth:`Simulator.sensitivities` call per pass)."""
    F, cols = None, []
    for names in passes:
        F, dF = sim.sensitivities(params, names)
        cols.append(dF)
    return F, (cols[0] if len(cols) == 1 else np.hstack(cols))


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
        then stops IPOPT and :func:`~huxley_casadi.estimation.solvers.solve_start` raises ``KeyboardInterrupt``."""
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


