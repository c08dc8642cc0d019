"""huxley_casadi.processes: worker processes that stop when the caller stops."""
import multiprocessing
import operator
import time

import pytest

from huxley_casadi.processes import run_in_processes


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

    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        run_in_processes(time.sleep, [(0.0,), (60.0,), (60.0,)], 2, on_result)
    assert time.perf_counter() - t0 < 30.0
    assert not [p for p in multiprocessing.active_children() if p.is_alive()]
