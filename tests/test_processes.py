"""huxley_casadi.processes: worker processes that stop when the caller stops."""
import multiprocessing
import operator
import signal
import time

import pytest

from huxley_casadi.processes import run_in_processes


def _workers_left(before, wait: float = 10.0) -> list:
    """This test's worker processes still alive after up to ``wait`` s. (A worker can
    still be listed alive right after the call returned, rarely, for a reason not known:
    the wait bounds the lag.)"""
    t_end = time.monotonic() + wait
    while True:
        left = [p for p in multiprocessing.active_children() if p not in before and p.is_alive()]
        if not left or time.monotonic() > t_end:
            return left
        time.sleep(0.1)


def test_results_arrive_as_tasks_finish_and_a_task_error_is_raised():
    got = []
    run_in_processes(operator.mul, [(2, 3), (4, 5), (6, 7)], 2, got.append)
    assert sorted(got) == [6, 20, 42]
    with pytest.raises(ZeroDivisionError):
        run_in_processes(operator.truediv, [(1, 0)], 2, got.append)


def test_an_interrupt_stops_the_workers_at_once():
    """Ctrl-C while tasks run (here: raised from on_result when the short task returns):
    the call raises without waiting for the running and queued 60-s tasks — a
    ProcessPoolExecutor's exit would wait for them — and leaves no worker alive."""
    def on_result(_):
        raise KeyboardInterrupt

    before = set(multiprocessing.active_children())     # (other tests' in this worker)
    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        run_in_processes(time.sleep, [(0.0,), (60.0,), (60.0,)], 2, on_result)
    assert time.perf_counter() - t0 < 30.0
    assert not _workers_left(before)


def test_workers_that_ignore_sigterm_are_killed():
    """Workers started where SIGTERM is ignored inherit that (it failed in CI that way:
    the worker outlived terminate()); they are killed after the grace period."""
    def on_result(_):
        raise KeyboardInterrupt

    before = set(multiprocessing.active_children())
    old = signal.signal(signal.SIGTERM, signal.SIG_IGN)     # inherited by the spawned workers
    try:
        t0 = time.perf_counter()
        with pytest.raises(KeyboardInterrupt):
            run_in_processes(time.sleep, [(0.0,), (60.0,), (60.0,)], 2, on_result)
        assert time.perf_counter() - t0 < 30.0
    finally:
        signal.signal(signal.SIGTERM, old)
    assert not _workers_left(before)
