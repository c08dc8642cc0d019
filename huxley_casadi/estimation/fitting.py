"""A whole fit (:func:`fit`): every start, the best accepted one, and the checks at its
optimum — identifiability, per-trial RMSE, the force-balance residual (:class:`FitResult`)."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..cost import Eqn14Residual
from ..errors import SolverFailure
from ..parameters import Parameters
from ..records import jsonable
from .checkpoint import Checkpoint
from .evaluation import Evaluator
from .fisher import Identifiability, identifiability
from .multistart import run_starts
from .problem import LeastSquaresProblem
from .solvers import StartResult


def best_start(results: Sequence[StartResult]) -> StartResult:
    """The accepted start of lowest cost; :class:`SolverFailure` when none was accepted."""
    ok = [r for r in results if r.accepted and math.isfinite(r.cost)]
    if not ok:
        lines = "; ".join(f"start {r.index + 1}: {r.status}" for r in results)
        raise SolverFailure(f"no start converged ({lines})")
    return min(ok, key=lambda r: r.cost)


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

    Every start and the summary's simulations begin from reset simulators
    (``estimation.simulator``, :meth:`Simulator.reset`), so a fit resumed from
    ``checkpoint`` gives the values, costs, RMSEs and residuals of an uninterrupted one bit
    for bit, whatever the process ran before. The one difference: the best start's last
    Jacobian is not in the checkpoint. When that start ran in this process, the summary
    evaluates at its end point in its simulators' state then (:meth:`Simulator.restore`),
    as the start's own last evaluation did; when it ran in another, on the substeps that
    point needs, not on those its iterations had accumulated, and the identifiability
    agrees to 1e-6 relative on noisy data (docs/numerics.md, "Re-used simulators and
    resumed fits").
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
        # (a start that ran in this process: its simulators' state at its last Jacobian)
        for sim in ev.sims:
            sim.restore(P)
        e = ev(z)
    ident = None
    if e.ok and e.J.shape[0] > e.J.shape[1]:
        rs = problem.residual.row_scale() if hasattr(problem.residual, "row_scale") else None
        ident = identifiability(e.J, e.r, problem.space.names, rs)
    per_trial, max_res = {}, 0.0
    models = []
    for sim in ev.sims:
        # (reset: a Jacobian evaluated just above may have refined for its sensitivity pass)
        res = sim.reset().run(P)
        models.append(res.force)
        max_res = max(max_res, res.max_residual)
    for i, (tr, F) in enumerate(zip(problem.trials, models)):
        ri = problem.residual.trial_residual(i, F)
        per_trial[tr.name] = float(math.sqrt(problem.residual.n_trials) * np.linalg.norm(ri)) \
            if isinstance(problem.residual, Eqn14Residual) else float(np.linalg.norm(ri))
    rmse = float(problem.residual.rmse(models))
    parts = problem.residual.part_rmse(models) if hasattr(problem.residual, "part_rmse") else {}
    return FitResult(label=problem.label, names=list(problem.space.names), values=dict(best.values),
                     params=P, rmse=rmse, best_index=best.index, starts=results,
                     identifiability=ident, per_trial_rmse=per_trial, max_residual=max_res,
                     at_bound=problem.space.at_bound(best.values),
                     wall_time=time.perf_counter() - t0, part_rmse=parts)


