"""Many starts of one problem (:func:`run_starts`): in this process, in separate
processes (``concurrent.futures`` with the ``spawn`` context) or through a Dask
scheduler — never threads around IPOPT: MUMPS is not thread-safe. A :class:`Checkpoint`
is written after every finished start and a rerun resumes from it. The progress display
(:func:`huxley_casadi.progress.current`) hears of the fit, its starts and, from worker
processes through their lanes, their iterations.
"""
from __future__ import annotations

import contextlib
import math
import sys
import time

import numpy as np

from .. import progress as progress_display
from ..errors import UserError
from ..processes import run_in_processes
from ..simulation import SimulationError
from .checkpoint import Checkpoint
from .evaluation import sensitivities
from .options import TRF_MAX_NFEV
from .problem import LeastSquaresProblem, simulator
from .solvers import StartResult, solve_start


def _solve_task(problem: LeastSquaresProblem, z0, index: int, n_starts: int, progress: bool,
                lane=None):
    """Worker entry point (module level: picklable under 'spawn' and by Dask); ``lane``:
    where it reports its iterations (:meth:`huxley_casadi.progress.Reporter.lane`)."""
    try:
        with progress_display.using(lane):
            return solve_start(problem, z0, index, n_starts, progress=progress)
    except KeyboardInterrupt:
        return StartResult(index=index, start=problem.space.from_z(z0), values=problem.space.from_z(z0),
                           cost=math.nan, rmse=math.nan, status="Interrupted", success=False,
                           accepted=False, flagged=False, iterations=0, n_eval=0,
                           n_failed_eval=0, n_fd=0, wall_time=0.0, eval_time=0.0, sim_time=0.0,
                           interrupted=True)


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


def max_iterations(problem: LeastSquaresProblem) -> int:
    """The iteration budget of one start (for the progress display): IPOPT's ``max_iter``,
    or TRF's evaluation limit."""
    if problem.solver == "trf":
        return TRF_MAX_NFEV
    return int(problem.ipopt_options().get("max_iter", 0))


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
    display = progress_display.current()
    display.stage(problem.label, n, max_iterations(problem), finished=len(done))

    def finish(res: StartResult):
        if res.interrupted:
            raise KeyboardInterrupt
        done[res.index] = res
        ckpt.record(problem, res)
        display.start_done(res.index)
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
        run_in_processes(_solve_task, [(problem, starts[i], i, n, progress, display.lane(i))
                                       for i in todo], workers, finish)
    else:
        for i in todo:
            display.start(i)
            finish(solve_start(problem, starts[i], i, n, progress=progress, stream=stream))
    return [done[i] for i in range(n)]


def _run_dask(problem, starts, todo, address, progress, finish):
    try:        # (lazily: an optional dependency, slow to import)
        from dask.distributed import Client, as_completed   # (optional: the [distributed] extra)
    except ImportError:
        raise UserError("--scheduler needs dask.distributed: pip install 'huxley_casadi[distributed]'") from None
    try:
        client = Client(address, timeout="30s")
    except (OSError, TimeoutError) as e:
        raise UserError(f"cannot connect to the Dask scheduler at {address!r}: {e}") from None
    display = progress_display.current()
    if progress or display.shows:
        display.write_once(f"Dask dashboard: {client.dashboard_link}")
    try:
        futs = [client.submit(_solve_task, problem, starts[i], i, len(starts), progress,
                              pure=False, key=f"{problem.key}-start-{i}") for i in todo]
        for fut in as_completed(futs):
            finish(fut.result())
    finally:
        client.close()


