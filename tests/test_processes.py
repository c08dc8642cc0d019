"""huxley_casadi.processes: worker processes that stop when the caller stops."""
import multiprocessing
import operator
import os
import signal
import subprocess
import sys
import time

import pytest

from huxley_casadi import processes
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


# --- a parent that dies without a word (SIGKILL, the OOM killer) -------------------------

#: The parent: runs ``run_in_processes`` with 2 workers over 2 tasks that write their
#: worker's pid to a file and then sleep long; with ``nested``, the first task first runs
#: 2 sleeping workers of its own (a study's animal running its starts in processes).
PARENT = '''
import os, sys, time
from pathlib import Path
from huxley_casadi import processes

def sleeper(pids):
    Path(pids, f"{os.getpid()}.pid").write_text("")
    time.sleep(300)

def task(pids, nested):
    if nested:
        Path(pids, f"{os.getpid()}.pid").write_text("")
        processes.run_in_processes(sleeper, [(pids,), (pids,)], 2, print)
    sleeper(pids)

if __name__ == "__main__":
    pids, nested, pdeathsig = sys.argv[1], sys.argv[2] == "1", sys.argv[3] == "1"
    processes._PDEATHSIG = pdeathsig
    processes.run_in_processes(task, [(pids, nested), (pids, False)], 2, print)
'''


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs: a zombie (dead, not yet reaped by whoever adopted it) does not."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except (FileNotFoundError, IndexError):
        return not sys.platform.startswith("linux")


def _kill_parent(tmp_path, n_workers: int, nested: bool, pdeathsig: bool) -> list:
    """Start the parent, wait until ``n_workers`` workers run their task, SIGKILL the
    parent; returns the workers still alive 5 s later (and kills them)."""
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    pids_dir = tmp_path / "pids"
    pids_dir.mkdir()
    parent = subprocess.Popen([sys.executable, str(script), str(pids_dir), str(int(nested)),
                               str(int(pdeathsig))], cwd=tmp_path,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    pids: list[int] = []
    try:
        t_end = time.monotonic() + 40.0
        while len(pids) < n_workers:
            assert parent.poll() is None, "the parent ended before its workers started"
            assert time.monotonic() < t_end, f"only {len(pids)} of {n_workers} workers started"
            time.sleep(0.2)
            pids = [int(p.stem) for p in pids_dir.glob("*.pid")]
        parent.kill()
        parent.wait(timeout=10)
        t_end = time.monotonic() + 5.0
        while any(_alive(p) for p in pids) and time.monotonic() < t_end:
            time.sleep(0.1)
        return [p for p in pids if _alive(p)]
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(timeout=10)
        for p in pids:
            if _alive(p):
                os.kill(p, signal.SIGKILL)


needs_sigkill = pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="POSIX signals")


@needs_sigkill
def test_workers_and_their_own_workers_end_when_the_parent_is_killed(tmp_path):
    """SIGKILL of the caller (as by the OOM killer): its workers, and the workers of a
    worker, do not live on as orphans."""
    assert not _kill_parent(tmp_path, 2 + 2, nested=True, pdeathsig=processes._PDEATHSIG)


@needs_sigkill
def test_the_pipe_alone_ends_the_workers(tmp_path):
    """Without the Linux-only PR_SET_PDEATHSIG (the other platforms' case): the parent's
    pipe reaches end-of-file in each worker, which then ends."""
    assert not _kill_parent(tmp_path, 2, nested=False, pdeathsig=False)
