"""The progress display (huxley_casadi.progress): the budget arithmetic on a fake clock,
the plan of the procedure's stages, the snapshot files that carry a worker process's
progress to the parent, the command line's choice (``--quiet``, a terminal), and real
fits that draw their stages, starts and iterations."""
from __future__ import annotations

import io
import json
import os
import re
import threading
import time

import pytest

from huxley_casadi import cli, progress
from huxley_casadi.io import load_animals
from huxley_casadi.problems import dynamic
from huxley_casadi.problems.procedure import planned_stages
from huxley_casadi.problems.settings import JOINT_REFINED_DXI, IdentifySettings
from huxley_casadi.processes import run_in_processes
from huxley_casadi.workflows.energetics import truth_parameters
from huxley_casadi.workflows.identify import find_animal

from test_cli import SHIPPED, tiny_dataset


class FakeClock:
    def __init__(self, t=1000.0):
        self.t = t

    def __call__(self):
        return self.t


class Terminal(io.StringIO):
    """A captured stderr that says it is a terminal."""

    def isatty(self):
        return True


# -- the arithmetic ---------------------------------------------------------------------------
def test_budget_counts_and_remaining_time_on_a_fake_clock():
    clock = FakeClock(1000.0)
    b = progress.Budget("animal 1", [("static", 1, 10), ("dynamic", 2, 10)], clock=clock)
    assert (b.total, b.used, b.remaining()) == (30, 0, None)
    clock.t += 50.0             # loading the steps: elapsed, but not the iterations' rate
    b.stage("animal 1 static, round 1", 1, 10)
    b.start(0)
    clock.t += 5.0
    b.iteration(5)
    # 25 units left at 5 s per 5 units
    assert b.used == 5 and b.remaining() == pytest.approx(25.0)
    assert "static, round 1 (stage 1/2)" in b.describe() and "start 1/1 it 5/10" in b.describe()
    clock.t += 3.0
    b.start_done(0)             # stopped after 5 iterations: its other 5 are not spent
    assert b.used == 10 and b.remaining() == pytest.approx(20 * 8.0 / 10)
    # one of the two dynamic starts comes from a checkpoint: credited, not counted as work
    b.stage("animal 1 dynamic, round 1", 2, 10, finished=1)
    assert (b.used, b.preloaded) == (20, 10)
    assert b.remaining() == pytest.approx(10 * 8.0 / 10)
    b.start(1)
    clock.t += 4.0
    b.iteration(4)
    assert b.used == 24 and b.remaining() == pytest.approx(6 * 12.0 / 14)
    assert b.describe().endswith("1:02 elapsed, ≈0:05 left")
    b.iteration(40)             # beyond max_iter: capped at the stage's budget
    assert b.used == 30
    # the iterations are spent, the job is not over: no estimate, and not 100 %
    b.complete()
    b.note = "model checks"
    assert b.remaining() is None and b.fraction == pytest.approx(0.99)
    assert b.describe().startswith("model checks")
    b.finish()
    assert (b.remaining(), b.fraction, b.finished) == (0.0, 1.0, True)


def test_a_plan_corrects_itself_and_snapshots_round_trip():
    clock = FakeClock()
    b = progress.Budget("a", [("static", 1, 10), ("dynamic", 4, 10), ("static r2", 1, 10)],
                        clock=clock)
    assert b.total == 60
    b.stage("static", 2, 10)                # more starts than planned
    b.stage("dynamic", 4, 5)                # a lower iteration limit
    b.stage("static r2", 1, 10)
    b.stage("joint", 1, 40)                 # not planned: appended
    assert b.total == 20 + 20 + 10 + 40 and b.used == 50
    b.start(0)
    b.iteration(7)
    clock.t += 30.0
    c = progress.Budget.from_dict(json.loads(json.dumps(b.to_dict())), clock=clock)
    assert (c.total, c.used, c.index, c.running, c.remaining()) == \
        (b.total, b.used, b.index, b.running, b.remaining())
    # a skipped identification: everything credited without work
    d = progress.Budget("b", [("static", 1, 10)], clock=clock)
    d.complete(preloaded=True)
    assert (d.used, d.preloaded, d.remaining()) == (10, 10, None)


def test_jobs_side_by_side_take_the_larger_estimate():
    clock = FakeClock(0.0)
    a = progress.Budget("1", [("s", 1, 100)], clock=clock)
    b = progress.Budget("2", [("s", 1, 100)], clock=clock)
    assert progress.combine([a, b], 0.0, 0.0) == (0.0, None)
    a.stage("s", 1, 100)
    a.start(0)
    a.iteration(50)
    # 150 units left at 10 s per 50 units
    assert progress.combine([a, b], 0.0, 10.0) == (pytest.approx(0.25), pytest.approx(30.0))
    a.finish()
    b.stage("s", 1, 100)
    b.start(0)
    b.iteration(90)
    # budget: 10 units left at 40 s per 190 → 2.1 s; throughput: 1 animal in 40 s → 40 s
    frac, left = progress.combine([a, b], 0.0, 40.0)
    assert frac == pytest.approx(0.95) and left == pytest.approx(40.0)
    b.finish("failed")
    assert progress.combine([a, b], 0.0, 50.0) == (1.0, 0.0)


def test_counter_and_times():
    clock = FakeClock(0.0)
    c = progress.Counter("pairs", 4, clock=clock)
    assert c.remaining() is None
    clock.t = 6.0
    c.advance(3)
    assert c.remaining() == pytest.approx(2.0) and c.describe().startswith("3/4")
    assert [progress.hms(s) for s in (None, 0, 59.6, 61, 3600 + 62)] == \
        ["?", "0:00", "1:00", "1:01", "1:01:02"]


def test_planned_stages_follow_the_procedure():
    dxi = f"{JOINT_REFINED_DXI:g}"
    # the default: round 1, round 2's static fit, the joint fit in one TRF pass
    assert planned_stages(IdentifySettings()) == [
        ("static, round 1", 1, 100), ("dynamic, round 1", 4, 100), ("static, round 2", 1, 100),
        (f"joint, grid {dxi} h", 1, 40)]
    assert planned_stages(IdentifySettings(max_rounds=1, starts=2, max_iter=7)) == [
        ("static, round 1", 1, 7), ("dynamic, round 1", 2, 7)]
    alt = planned_stages(IdentifySettings(max_rounds=3, joint=False, static_starts=3))
    assert [s[:2] for s in alt] == [("static, round 1", 3), ("dynamic, round 1", 4),
                                    ("static, round 2", 1), ("dynamic, round 2", 1),
                                    ("static, round 3", 1), ("dynamic, round 3", 1)]
    two = planned_stages(IdentifySettings(joint_single_pass=False, refine_solver="ipopt"))
    assert two[-2:] == [("joint", 1, 100), (f"joint, grid {dxi} h", 1, 100)]


# -- across processes ---------------------------------------------------------------------------
def _fake_animal(path: str, flag: str, die: bool) -> str:
    """A worker's animal: a stage with iterations through a FileTracker, then it waits for
    ``flag`` (the parent saw it) and finishes, or dies without a word."""
    t = progress.FileTracker(path, "animal 7", [("static", 1, 10), ("dynamic", 2, 10)])
    with progress.using(t):
        r = progress.current()
        r.stage("animal 7 dynamic, round 1", 2, 10, finished=1)
        r.start(1)
        r.iteration(6)
        deadline = time.time() + 60
        while not os.path.exists(flag) and time.time() < deadline:
            time.sleep(0.05)
        if die:
            os._exit(1)
        r.start_done(1)
        r.finish()
    return "ok"


@pytest.mark.parametrize("die", [False, True])
def test_a_workers_progress_reaches_the_parent(tmp_path, die):
    files = {"7": tmp_path / "animal_7.progress.json", "8": tmp_path / "animal_8.progress.json"}
    files["7"].write_text("{not this run's}")              # an earlier run's file goes
    out = Terminal()
    with progress.Console(out, refresh=0.05) as con:
        board = con.board("study", files, [("static", 1, 10), ("dynamic", 2, 10)])
        assert not files["7"].exists()
        seen = []

        def parent_watches():
            deadline = time.time() + 60
            while time.time() < deadline:
                b = board.budgets()["7"]
                if b.running.get(1) == 6:
                    seen.append(b.describe())
                    (tmp_path / "flag").write_text("")
                    return
                time.sleep(0.05)

        w = threading.Thread(target=parent_watches)
        w.start()
        results = []
        try:
            run_in_processes(_fake_animal, [(str(files["7"]), str(tmp_path / "flag"), die),
                                            (str(files["8"]), str(tmp_path / "flag"), False)],
                             2, results.append)
        except Exception:          # (a dead worker breaks the pool: the task's error)
            assert die
        w.join()
        assert seen and "dynamic, round 1 (stage 1/2)" in seen[0]
        assert "start 2/2 it 6/10" in seen[0]
        # the file outlives its writer: a dead worker's last state, until the parent's word
        b7 = board.budgets()["7"]
        assert (b7.state, b7.running) == (("running", {1: 6}) if die else ("done", {}))
        board.ended("7", "failed" if die else "done")
        b7 = board.budgets()["7"]
        assert b7.finished and b7.state == ("failed" if die else "done")
        board.ended("8")
        con.render()
        assert "animals 2/2 done" in out.getvalue()
    assert "animal 7" in out.getvalue()


# -- the command line and real fits ----------------------------------------------------------------
def test_only_a_terminal_without_quiet_shows_progress():
    assert progress.wanted(False, Terminal())
    assert not progress.wanted(True, Terminal())
    assert not progress.wanted(False, io.StringIO())
    # from Python the library is silent: the default reporter draws nothing
    assert not progress.current().shows and progress.current().lane(0) is None


needs_data = pytest.mark.skipif(not SHIPPED.exists(), reason="data/virtual_lab.h5 not generated")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_dataset(tmp_path_factory.mktemp("progress") / "tiny.h5")


def test_quiet_or_a_redirected_stderr_draws_no_bars(tmp_path, monkeypatch):
    """The command's choice, with the workflow faked (it reports a stage, then fails)."""
    from huxley_casadi.commands import identify as command
    from huxley_casadi.errors import SolverFailure

    calls = []

    def fake(data, animal, settings, *, out, fresh, progress):
        r = globals()["progress"].current()
        calls.append((progress, r.shows))
        r.plan("animal 1", [("static, round 1", 1, 3)])
        r.stage("animal 1 static, round 1", 1, 3)
        r.start(0)
        r.iteration(1)
        raise SolverFailure("no start converged (fake)")

    monkeypatch.setattr(command, "identify", fake)
    for extra, err, want in ((["--quiet"], Terminal(), (False, False)),
                             ([], io.StringIO(), (True, False)),
                             ([], Terminal(), (True, True))):
        monkeypatch.setattr("sys.stderr", err)
        rc = cli.main(["identify", "--data", "d.h5", "--animal", "1", "--out", str(tmp_path),
                       *extra])
        text = err.getvalue()
        assert rc == 3 and calls[-1] == want, extra
        if want[1]:                 # a terminal, not quiet: the bar, then the failure
            assert "static, round 1 (stage 1/1) · start 1/1 it 0/3" in text
        else:
            assert text == "huxley-casadi identify: solver failure: no start converged (fake)\n"


@needs_data
def test_identify_draws_its_stages(tiny, tmp_path, monkeypatch):
    """A real identification, cut short (3 IPOPT iterations: the static fit fails, exit
    3), with stderr a terminal: bars with the stage, start and iteration."""
    err = Terminal()
    monkeypatch.setattr("sys.stderr", err)
    rc = cli.main(["identify", "--data", str(tiny), "--animal", "1", "--out", str(tmp_path),
                   "--starts", "1", "--static-starts", "1", "--max-rounds", "1", "--workers",
                   "1", "--samples-per-step", "1", "--max-iter", "3"])
    text = err.getvalue()
    assert rc == 3 and "no start converged (start 1: Maximum_Iterations_Exceeded)" in text
    assert "animal 1" in text and "static, round 1 (stage 1/2)" in text
    assert re.search(r"start 1/1 it [0-3]/3", text) and "elapsed, ≈" in text
    assert "%|" in text
    # the progress lines of the fits are not printed beside the bars
    assert "iteration   1" not in text


@needs_data
def test_starts_in_worker_processes_draw_their_iterations(tiny):
    """Two starts of a dynamic fit in two worker processes (3 iterations each): their
    iterations reach the parent's bar through their lanes."""
    a = find_animal(load_animals(tiny), 1, tiny)
    P = truth_parameters(tiny, a.id)
    dp = dynamic.prepare([a.trial("ff_100Hz")], P, animal=a.id, ipopt={"max_iter": 3})
    out = io.StringIO()
    from huxley_casadi.estimation.multistart import run_starts
    with progress.Console(out, refresh=0.05) as con:
        con.plan(f"animal {a.id}", [("dynamic, round 1", 2, 3)])
        res = run_starts(dp, dynamic.starts(dp, 2, 1), workers=2)
        b = con.snapshot()
    text = out.getvalue()
    assert [r.iterations for r in res] == [3, 3]
    assert b.starts_done == 2 and b.stages == [[dp.label, 2, 3]]
    assert "dynamic, round 1 (stage 1/1)" in text
    # a count that only the workers knew: an iteration of each start, while it ran
    assert "start 1/2 it " in text and "start 2/2 it " in text
