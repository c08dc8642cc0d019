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

A caller that dies without a word (SIGKILL, the OOM killer) runs none of that, and a
spawned worker does not end with its parent: it would live on as an orphan and keep
computing and writing results. So every worker watches its parent from the start (the
pool's initializer, :func:`_watch_parent`), two ways:

* a pipe: the caller keeps the write end, each worker blocks on reading the other end in
  a daemon thread, which reaches end-of-file when the caller is gone — however it ended,
  on any platform — and then ends the worker (``os._exit``). The thread needs the GIL for
  that, so a worker deep in a C call that holds the GIL ends when the call returns;
* on Linux, first, ``prctl(PR_SET_PDEATHSIG, SIGKILL)``: the kernel kills the worker when
  the thread that started it ends (the one calling :func:`run_in_processes`, which
  outlives its workers), GIL or not.

Nested pools (a study's animal that runs its starts in processes) chain: each level
watches the one above it.
"""
from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Callable, Iterable, Sequence

#: Whether workers also ask the Linux kernel to kill them with their parent. (Read in the
#: caller and handed to the workers, so a test can check the pipe alone.)
_PDEATHSIG = sys.platform.startswith("linux")

#: The exit status of a worker that ends because its parent is gone.
_ORPHAN_EXIT = 70


def run_in_processes(fn: Callable, tasks: Iterable[Sequence[Any]], workers: int,
                     on_result: Callable[[Any], None]) -> None:
    """Call ``fn(*args)`` for every ``args`` of ``tasks`` in up to ``workers`` spawned
    processes, and ``on_result(value)`` in this process as each one finishes (in the order
    they finish). An exception of a task is raised here, from its result; an exception here
    (from ``on_result``, or KeyboardInterrupt) cancels the rest and terminates the workers
    before it propagates; if this process dies, the workers end within moments (see the
    module docstring). With one worker or one task, all runs in this process, in order."""
    tasks = [tuple(a) for a in tasks]
    if workers <= 1 or len(tasks) <= 1:
        for a in tasks:
            on_result(fn(*a))
        return
    ctx = multiprocessing.get_context("spawn")
    # this process holds `alive` (the write end) until the workers are gone; nothing is
    # ever sent: its end-of-file in a worker says that this process is gone
    watch, alive = ctx.Pipe(duplex=False)
    try:
        pool = ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=ctx,
                                   initializer=_watch_parent,
                                   initargs=(watch, os.getpid(), _PDEATHSIG))
        try:
            pending = {pool.submit(fn, *a) for a in tasks}
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    on_result(f.result())
        except BaseException:
            # (the executor has no public handle on its processes; _processes is where
            # CPython has kept them since 3.2)
            procs = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            _stop(procs)
            raise
        pool.shutdown(wait=True)
    finally:
        alive.close()
        watch.close()


def _watch_parent(watch, parent_pid: int, pdeathsig: bool) -> None:
    """Pool initializer, in each worker: end this worker when its parent ends (see the
    module docstring). ``watch`` is the read end of the parent's pipe; ``parent_pid``
    catches a parent that died before the kernel was asked to watch it."""
    if pdeathsig:
        _kill_me_with_parent()
    if os.getppid() != parent_pid:
        os._exit(_ORPHAN_EXIT)
    threading.Thread(target=_exit_at_eof, args=(watch,), name="huxley-parent-watch",
                     daemon=True).start()


def _exit_at_eof(watch) -> None:
    """Block reading ``watch`` until its end-of-file (the parent is gone), then end the
    process at once: no clean-up, no results written for a parent that cannot take them."""
    try:
        while True:
            watch.recv_bytes()
    except (EOFError, OSError):
        pass
    os._exit(_ORPHAN_EXIT)


def _kill_me_with_parent() -> None:
    """Linux: ask the kernel for SIGKILL when the parent's starting thread ends
    (``prctl(PR_SET_PDEATHSIG)``); elsewhere, or if that fails, nothing (the pipe still
    watches)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(ctypes.c_int(pr_set_pdeathsig), ctypes.c_ulong(int(signal.SIGKILL)),
                   ctypes.c_ulong(0), ctypes.c_ulong(0), ctypes.c_ulong(0))
    except (OSError, AttributeError, ImportError):
        pass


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
