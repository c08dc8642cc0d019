"""Work in local worker processes that stops when the caller stops.

Starts (:func:`huxley_casadi.estimation.fit`) and animals (:mod:`huxley_casadi.workflows.study`)
run in separate processes, not threads around IPOPT (MUMPS is not thread-safe, Ipopt issue
#733), with the ``spawn`` context (a forked CasADi/IPOPT process is not safe either).

Why not ``with ProcessPoolExecutor(...)`` alone: on Ctrl-C its exit waits for every task
already handed to a worker — the pool queues one task beyond its workers, and a worker
whose task returned on the interrupt takes the next one, so an interrupted study starts
the next animal's identification after the Ctrl-C and does not return.
Here an exception in the caller (Ctrl-C included) cancels the tasks not started and stops
the workers at once (SIGTERM, then SIGKILL); what a task finished is kept by its own
checkpoint (written after every finished start).
"""
from __future__ import annotations

import multiprocessing
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Callable, Iterable, Sequence


def run_in_processes(fn: Callable, tasks: Iterable[Sequence[Any]], workers: int,
                     on_result: Callable[[Any], None]) -> None:
    """Call ``fn(*args)`` for every ``args`` of ``tasks`` in up to ``workers`` spawned
    processes, and ``on_result(value)`` in this process as each one finishes (in the order
    they finish). An exception of a task is raised here, from its result; an exception here
    (from ``on_result``, or KeyboardInterrupt) cancels the rest and terminates the workers
    before it propagates. With one worker or one task, all runs in this process, in order."""
    tasks = [tuple(a) for a in tasks]
    if workers <= 1 or len(tasks) <= 1:
        for a in tasks:
            on_result(fn(*a))
        return
    pool = ProcessPoolExecutor(max_workers=min(workers, len(tasks)),
                               mp_context=multiprocessing.get_context("spawn"))
    try:
        pending = {pool.submit(fn, *a) for a in tasks}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                on_result(f.result())
    except BaseException:
        # (the executor has no public handle on its processes; _processes is where CPython
        # has kept them since 3.2)
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        _stop(procs)
        raise
    pool.shutdown(wait=True)


def _stop(procs, grace: float = 5.0) -> None:
    """SIGTERM, then SIGKILL what still runs after ``grace`` seconds: a process can
    ignore SIGTERM — one started where SIGTERM is ignored inherits that (and then
    outlives terminate() and a join)."""
    for p in procs:
        p.terminate()
    deadline = time.monotonic() + grace
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
    for p in procs:
        if p.is_alive():
            p.kill()
            p.join(grace)
