"""A study directory that cannot be corrupted (huxley_casadi.workflows.study).

Resuming follows the content of each animal's data, not the file's path: a changed animal
is redone, the others are not, and a moved recording redoes nothing. One study at a time
holds a directory (a lock; a second study fails at once, naming the first; a dead one's
lock is taken over). ``--quick`` refuses its own subset as input. The report does not
drop unreadable results silently, and writes every file atomically.

The identification stands in as the truth (``tests/test_cli.py``'s helpers), so that
only the cheap stages run for real.
"""
from __future__ import annotations

import builtins
import io
import json
import os
import shutil
import socket
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import h5py
import pytest

from huxley_casadi import cli
from huxley_casadi import reporting as report
from huxley_casadi.errors import UserError
from huxley_casadi.records import write_json
from huxley_casadi.workflows import quick, study, study_task

from test_cli import SHIPPED, fake_identification, tiny_dataset

pytestmark = pytest.mark.skipif(not SHIPPED.exists(), reason="data/virtual_lab.h5 not generated")

#: a recording small enough for the model checks and the cross-validation to run for real
NAMES = ("fl_-0.50mm", "fl_+0.50mm", "ff_100Hz")
OPTS = dict(starts=1, static_starts=1, max_rounds=1, workers=1, samples_per_step=1)
CLI_OPTS = ["--starts", "1", "--static-starts", "1", "--max-rounds", "1", "--workers", "1",
            "--samples-per-step", "1"]
TIMEOUT = 300          # [s] of any subprocess here
#: who holds a study directory
LOCK_INFO = ".study.lock.json"


@pytest.fixture(scope="module")
def tiny_once(tmp_path_factory):
    return tiny_dataset(tmp_path_factory.mktemp("data") / "tiny.h5", names=NAMES)


@pytest.fixture()
def tiny(tiny_once, tmp_path):
    """The recording, a copy of its own for each test (some change it)."""
    return Path(shutil.copy2(tiny_once, tmp_path / "tiny.h5"))


@pytest.fixture()
def fake_identify(monkeypatch):
    """``identify`` as the truth written with the study's options (the animals it was
    called for in ``calls``); no compilation."""
    calls = []

    def identify(data, animal, settings, *, out, **_):
        calls.append(str(animal))
        fake_identification(out, data, (int(animal),), starts=settings.starts,
                            static_starts=settings.static_starts,
                            max_rounds=settings.max_rounds, seed=settings.seed)

    monkeypatch.setattr(study_task, "identify", identify)
    monkeypatch.setattr(study, "compile_steps", lambda *a, **k: None)
    return calls


def _stages(summary, stage):
    return {k: t["stages"][stage]["status"] for k, t in summary.tasks.items()}


# -- resume follows the data's content -------------------------------------------------------
def test_a_changed_animal_is_redone_and_only_it(tiny, tmp_path, fake_identify):
    out = tmp_path / "study"
    fake_identification(out / study_task.IDENT_DIR, tiny, (1, 2))
    s = study.run_study(study.StudySettings(data=str(tiny), out=str(out), **OPTS),
                        stream=io.StringIO())
    assert s.exit_code == 0 and fake_identify == []
    assert _stages(s, "identification") == {"1": "skipped", "2": "skipped"}
    assert _stages(s, "checks") == {"1": "done", "2": "done"}
    assert s.crossval["status"] == "done"

    # animal 1's forces change in place (same path, same size)
    with h5py.File(tiny, "r+") as f:
        ds = f["animals/1/trials/ff_100Hz/force"]
        ds[...] = ds[...] * 1.01
    s = study.run_study(study.StudySettings(data=str(tiny), out=str(out), **OPTS),
                        stream=io.StringIO())
    assert s.exit_code == 0
    assert fake_identify == ["1"]
    assert _stages(s, "identification") == {"1": "done", "2": "skipped"}
    assert _stages(s, "checks") == {"1": "done", "2": "skipped"}
    assert s.crossval["status"] == "done"

    # the same content under another path: nothing is redone
    moved = tmp_path / "moved.h5"
    os.replace(tiny, moved)
    s = study.run_study(study.StudySettings(data=str(moved), out=str(out), **OPTS),
                        stream=io.StringIO())
    assert s.exit_code == 0 and fake_identify == ["1"]
    assert _stages(s, "identification") == {"1": "skipped", "2": "skipped"}
    assert _stages(s, "checks") == {"1": "skipped", "2": "skipped"}
    assert s.crossval["status"] == "skipped"


def test_data_keys_follow_the_animal(tiny, tmp_path):
    k1, k2 = study_task.data_keys(tiny, 1), study_task.data_keys(tiny, 2)
    assert k1["animal_sha256"] != k2["animal_sha256"] and k1["truth_sha256"]
    with h5py.File(tiny, "r+") as f:
        f["animals/2"].attrs["notes"] = "changed"
    assert study_task.data_keys(tiny, 1) == k1
    assert study_task.data_keys(tiny, 2)["animal_sha256"] != k2["animal_sha256"]
    assert study_task.data_keys(tiny, 2)["truth_sha256"] == k2["truth_sha256"]
    with pytest.raises(UserError, match="no animal '7'"):
        study_task.data_keys(tiny, "7")


def test_a_stamp_belongs_to_one_version_of_its_result(tmp_path):
    """The sidecar holds the result's SHA-256: a result rewritten without the study (e.g.
    by ``huxley-casadi identify``) has no stamp any more."""
    res = tmp_path / "animal_1.json"
    res.write_text("{}")
    keys = dict(animal_sha256="a")
    assert study_task.stamp_matches(res, keys) is None
    study_task.write_stamp(res, keys)
    assert study_task.stamp_path(res).name == "input_animal_1.json"
    assert study_task.stamp_matches(res, keys) is True
    assert study_task.stamp_matches(res, dict(animal_sha256="b")) is False
    res.write_text('{"x": 1}')
    assert study_task.stamp_matches(res, keys) is None


# -- the lock ----------------------------------------------------------------------------------
HOLDER = textwrap.dedent("""
    import sys, time
    from huxley_casadi.workflows.study import study_lock
    with study_lock(sys.argv[1]):
        print("locked", flush=True)
        time.sleep(float(sys.argv[2]))
""")
CLI = "import sys; from huxley_casadi import cli; sys.exit(cli.main(sys.argv[1:]))"


def _start_holder(out, seconds=120):
    p = subprocess.Popen([sys.executable, "-c", HOLDER, str(out), str(seconds)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = []
    t = threading.Thread(target=lambda: line.append(p.stdout.readline()), daemon=True)
    t.start()
    t.join(TIMEOUT)
    if line != ["locked\n"]:
        p.kill()
        pytest.fail(f"the holder did not take the lock: {p.communicate(timeout=TIMEOUT)}")
    return p


def test_a_second_study_into_the_directory_fails_at_once(tiny, tmp_path, capsys):
    out = tmp_path / "study"
    out.mkdir()
    holder = _start_holder(out)
    try:
        info = json.loads((out / LOCK_INFO).read_text())
        assert info["pid"] == holder.pid and info["host"] == socket.gethostname()
        msg = (f"{out} is in use by the study of pid {holder.pid} on host "
               f"{socket.gethostname()} since {info['started']}")
        r = subprocess.run([sys.executable, "-c", CLI, "study", "--data", str(tiny), "--out",
                            str(out), *CLI_OPTS, "--quiet"], capture_output=True, text=True,
                           timeout=TIMEOUT)
        assert r.returncode == 1, r.stderr
        assert msg in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert not (out / "study.json").exists()
        # --report-only takes the lock too
        capsys.readouterr()
        assert cli.main(["study", "--out", str(out), "--report-only", "--quiet"]) == 1
        assert msg in capsys.readouterr().err
        assert not (out / "report.md").exists()
    finally:
        holder.kill()
        holder.communicate(timeout=TIMEOUT)
    # the holder died without cleaning up: its lock is gone with it, its note is stale
    assert json.loads((out / LOCK_INFO).read_text())["pid"] == holder.pid
    with study.study_lock(out) as mine:
        assert mine["pid"] == os.getpid()
        assert json.loads((out / LOCK_INFO).read_text())["pid"] == os.getpid()
    assert not (out / LOCK_INFO).exists()


def test_a_dead_studys_lock_is_taken_over(tiny, tmp_path, monkeypatch):
    """A ``.study.lock.json`` of a process that no longer runs does not block: the study
    runs (here: --report-only) and the note names it while it runs."""
    out = tmp_path / "study"
    (out / study_task.IDENT_DIR).mkdir(parents=True)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, timeout=TIMEOUT)
    stale = dict(pid=int(dead.stdout), host=socket.gethostname(), started="long ago",
                 argv=["huxley-casadi", "study"])
    (out / LOCK_INFO).write_text(json.dumps(stale))
    seen = []

    def write_report(d):
        seen.append(json.loads((out / LOCK_INFO).read_text()))
        return dict(markdown=d / "report.md", html=d / "report.html")

    monkeypatch.setattr(study, "write_report", write_report)
    study.run_study(study.StudySettings(out=str(out), report_only=True), stream=io.StringIO())
    assert [d["pid"] for d in seen] == [os.getpid()]
    assert not (out / LOCK_INFO).exists()


# -- --quick does not overwrite its input ------------------------------------------------------
@pytest.mark.parametrize("how", ["same path", "symlink", "hard link"])
def test_quick_refuses_its_own_subset_as_input(tiny, tmp_path, monkeypatch, capsys, how):
    out = tmp_path / "study"
    out.mkdir()
    q = quick.write_quick_data(tiny, out / quick.QUICK_DATA, [1])
    data = {"same path": q, "symlink": tmp_path / "link.h5",
            "hard link": tmp_path / "hard.h5"}[how]
    if how == "symlink":
        data.symlink_to(q)
    elif how == "hard link":
        os.link(q, data)
    before = q.read_bytes()

    def must_not_write(*a, **k):
        raise AssertionError("the quick study wrote its recording")

    monkeypatch.setattr(study, "write_quick_data", must_not_write)
    rc = cli.main(["study", "--quick", "--data", str(data), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1 and "quick study's own subset" in err and str(q) in err
    assert len(err.strip().splitlines()) == 1
    assert q.read_bytes() == before
    assert sorted(p.name for p in out.iterdir()) == [quick.QUICK_DATA]


# -- the report does not drop unreadable results ----------------------------------------------
def _points(offsets=(-0.5e-3, 0.5e-3)):
    return [dict(trial=f"fl_{o * 1e3:+.2f}mm", l_mtc=0.03 + o, offset=o, passive_measured=0.01,
                 active_measured=0.3, passive_model=0.011, active_model=0.29)
            for o in offsets]


@pytest.fixture(scope="module")
def results_once(tiny_once, tmp_path_factory):
    """A study directory with identifications (the truth), model checks and its state."""
    out = tmp_path_factory.mktemp("results") / "study"
    tiny = tiny_once
    fake_identification(out / study_task.IDENT_DIR, tiny, (1, 2))
    for k in (1, 2):
        write_json(out / study_task.CHECKS_DIR / f"checks_{k}.json",
                         dict(animal=str(k), force_length=_points()))
    tasks = {str(k): dict(stages=dict(identification=dict(status="skipped", wall_time=0.0)))
             for k in (1, 2)}
    write_json(out / study_task.STATE_FILE,
                     dict(options=dict(quick=False, workers=1), animals=["1", "2"],
                          data=str(tiny), work_data=str(tiny), tasks=tasks))
    return out


@pytest.fixture()
def results(results_once, tmp_path):
    """:func:`results_once`, a copy of its own for each test."""
    out = tmp_path / "study"
    shutil.copytree(results_once, out)
    return dict(out=out)


def test_an_unreadable_identification_is_an_error(results, capsys):
    out = results["out"]
    p = out / study_task.IDENT_DIR / "animal_2.json"
    p.write_text(p.read_text()[:100])                  # truncated
    assert cli.main(["study", "--out", str(out), "--report-only", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert f"{p}: unreadable" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(UserError, match="animal_2.json"):
        report.write_report(out)
    # an animal whose identification failed in this study is not reported: no error
    state = json.loads((out / study_task.STATE_FILE).read_text())
    state["tasks"]["2"]["stages"]["identification"]["status"] = "failed"
    write_json(out / study_task.STATE_FILE, state)
    assert report.write_report(out)["unreadable"] == []


def test_other_unreadable_results_are_listed_in_the_report_and_on_the_console(results):
    out = results["out"]
    bad = out / study_task.CHECKS_DIR / "checks_2.json"
    bad.write_text('{"animal": "2", "force_len')
    (out / "crossval").mkdir()
    (out / "crossval" / "crossval.json").write_text("[1, 2]")
    stream = io.StringIO()
    s = study.run_study(study.StudySettings(out=str(out), report_only=True), stream=stream)
    md = (out / "report.md").read_text()
    assert "## Unreadable result files" in md and f"{bad}: unreadable" in md
    assert "crossval.json: not a JSON object" in md
    assert f"warning: {bad}: unreadable" in stream.getvalue()
    assert [u.split(": ")[0] for u in s.report["unreadable"]] == [
        str(bad), str(out / "crossval" / "crossval.json")]
    # the readable ones are reported
    rows = (out / "tables" / "table2_static.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["1", "2"]


def test_the_report_writes_every_file_atomically(results, monkeypatch):
    """No file of the report is opened for writing under its own name (only temporary
    files, renamed over it), so an interrupted report leaves the previous one whole."""
    out = results["out"]
    opened = []
    real_open = builtins.open

    def spy(file, mode="r", *a, **k):
        if any(c in mode for c in "wax+"):
            opened.append(os.path.abspath(os.fspath(file)))
        return real_open(file, mode, *a, **k)

    monkeypatch.setattr(builtins, "open", spy)
    monkeypatch.setattr(io, "open", spy)
    r = report.write_report(out)
    monkeypatch.undo()
    final = [r["markdown"], r["html"], *r["figures"], *r["tables"]]
    assert len(r["figures"]) >= 1 and len(r["tables"]) >= 2
    assert opened and not {os.path.abspath(p) for p in final} & set(opened)
    for p in final:
        assert p.exists()
    assert not [p for p in out.rglob("*.tmp*")]


def test_a_file_as_the_study_directory_is_one_line(tmp_path, capsys):
    from huxley_casadi import cli

    f = tmp_path / "not_a_dir"
    f.write_text("x")
    assert cli.main(["study", "--data", str(f), "--out", str(f), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a file, not a study directory" in err[0]
