"""The study: the article's whole analysis of a recording, resumable, in separate processes.

:func:`run_study` does, for every animal of an HDF5 recording (``docs/data_format.md``),
in order:

1. **identification** (docs/model.md §8 steps 1–2; :func:`~huxley_casadi.workflows.identify`):
   ``DIR/identification/animal_K.json`` with its checkpoint, so that an interrupted study
   resumes where it stopped;
2. **model checks** (:func:`~huxley_casadi.workflows.checks.model_checks`): the
   force–length data against the fitted model (Fig. 2) and, on virtual data, the RMSE_rel
   of the truth parameters on the same trials (the noise floor the fit is held against):
   ``DIR/checks/checks_K.json``;
3. **energetics** (docs/model.md §7; :func:`~huxley_casadi.workflows.fit_energetics`) with
   the identified parameters, and on virtual data also with the truth ones:
   ``DIR/energetics/energetics_K.json`` (with Fig. 3), ``DIR/energetics_truth/``.

These three run per animal in one task: tasks run in separate processes (``spawn``;
never threads around IPOPT, whose MUMPS is not thread-safe) or on a ``dask.distributed``
scheduler. Then, over all animals, **cross-validation** (:mod:`huxley_casadi.problems.crossval`,
the article's Table 4: ``DIR/crossval/``) and the **report** (:mod:`huxley_casadi.reporting`:
``DIR/report.md``, ``DIR/report.html``, ``DIR/figures/``, ``DIR/tables/``).

A stage whose result file exists and was made with the same options from the same data
is not redone, so rerunning the same command resumes: finished animals are skipped, an
interrupted identification continues from its checkpoint (finished starts are kept).
"The same data" is each animal's content (:func:`~.study_task.data_keys`), not the
file's path: changing one animal's trials redoes that animal (and the cross-validation),
and a moved recording redoes nothing. ``fresh=True`` redoes everything.

One study at a time works in a directory: :func:`study_lock` holds ``DIR/.study.lock``
(an OS file lock, released when its process ends however it ends) for the whole run,
``--report-only`` too, and ``DIR/.study.lock.json`` says who holds it; a second study
into the directory stops at once with a :class:`UserError` naming the first.

``quick=True`` runs a reduced study (:data:`~huxley_casadi.workflows.quick.QUICK`): the
first two animals (unless ``animals`` are given), a subset of the trials of each
(written to ``DIR/quick_data.h5``) and the default procedure with one start per fit (two
static/dynamic rounds, F_max free in the first stage 2, the joint fit). It shows the whole
pipeline and report in minutes and recovers the virtual truth; with fewer trials the
dynamic parameters are less constrained than on the full recording (g2 the most). ``data`` may not be that file itself:
the study would overwrite its own input.

Progress: the study's lines (``[study] …``: one per finished animal, the
cross-validation, the report) go to ``stream``; every animal's task keeps its state in
``DIR/logs/animal_K.progress.json`` (:mod:`.study_task`), and a
:class:`~huxley_casadi.progress.Console`, when one is open (``huxley-casadi study`` on a
terminal), shows from them the animals done, each running animal's stage, start and
iteration, and the elapsed and estimated remaining time (from the iteration budget of
:func:`~huxley_casadi.problems.procedure.planned_stages`). On Dask the dashboard's
address is the first line.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import socket
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from filelock import FileLock, Timeout

from .. import progress
from ..errors import EXIT_OK, EXIT_SOLVER_FAILURE, EXIT_USER_ERROR, SolverFailure, UserError
from ..io import load_animals, read_provenance
from ..parameters import Parameters
from ..problems import crossval
from ..problems.procedure import compile_steps, planned_stages
from ..problems.settings import JOINT_REFINED_DXI, IdentifySettings
from ..processes import run_in_processes
from ..records import Settings, file_sha256, provenance, write_json
from ..reporting import write_report
from ..reporting.figures import figure_crossval
from .quick import QUICK, QUICK_DATA, quick_trials, write_quick_data
from .study_task import (CROSSVAL_DIR, IDENT_DIR, LOG_DIR, STATE_FILE, data_keys, guarded_task,
                         progress_path, read_json, run_on_dask, stage_error)

#: the options whose default is the mode's (QUICK or FULL)
_MODE_OPTIONS = ("starts", "static_starts", "max_rounds", "samples_per_step", "joint",
                 "joint_single_pass", "refine_solver")
#: defaults of the full study: those of an identification (``IdentifySettings()``)
FULL = {name: getattr(IdentifySettings(), name) for name in _MODE_OPTIONS}
#: the lock of a study directory, and who holds it
LOCK_FILE, LOCK_INFO = ".study.lock", ".study.lock.json"


@dataclass(frozen=True)
class StudySettings(Settings):
    """What the study does (every field has the command line's default).

    Attributes
    ----------
    data : the HDF5 recording.
    out : the study directory (created).
    quick : run the reduced study of :data:`QUICK`.
    animals : ids of the animals to include (None: every animal of the file).
    starts, static_starts, max_rounds : of the identification. These and the four
        options of the procedure below are None by default: :data:`QUICK`'s or
        :data:`FULL`'s values (FULL: ``IdentifySettings()``'s, the procedure that passes
        the acceptance on every virtual animal).
    max_iter : IPOPT iteration limit per start (None: the identification's default).
    seed : seed of the identification's starts.
    workers : local worker processes (animals run in parallel, one process each).
    scheduler : address of a ``dask.distributed`` scheduler; the per-animal tasks run on
        its workers instead of local processes (workers must see ``data`` and ``out`` at
        the same paths).
    fresh : redo every stage (checkpoints and results are overwritten).
    report_only : only (re)write the report from the results in ``out``.
    sim_method : integrator of the energetics simulations.
    samples_per_step : the identification's stage-2 collocation steps span up to this
        many samples (``identify --samples-per-step``; docs/numerics.md).
    joint : end each animal's identification with the joint fit of all parameters
        (``identify --joint``, problems/joint.py; needs ``max_rounds`` > 1: by default on
        when there are two rounds or more, False turns it off).
    joint_dxi : grid spacing [h] of the joint fit's second pass (``identify --joint-dxi``;
        None or 0 skips it).
    refine_solver : with ``joint``, the solver of its second pass (``identify
        --refine-solver``).
    joint_single_pass : with ``joint`` and a ``joint_dxi``, the joint fit in one pass on
        that grid (``identify --joint-single-pass``).
    """

    data: str | None = None
    out: str = "results"
    quick: bool = False
    animals: tuple | None = None
    starts: int | None = None
    static_starts: int | None = None
    max_rounds: int | None = None
    max_iter: int | None = None
    seed: int = 0
    workers: int = 2
    scheduler: str | None = None
    fresh: bool = False
    report_only: bool = False
    sim_method: str = "collocation"
    samples_per_step: int | None = None
    joint: bool | None = None
    joint_dxi: float | None = JOINT_REFINED_DXI
    refine_solver: str | None = None
    joint_single_pass: bool | None = None

    WHAT = "study settings"

    def resolved(self) -> "StudySettings":
        """The options with the mode's defaults filled in, checked (:class:`UserError`)."""
        base = QUICK if self.quick else FULL
        pick = {name: base[name] if getattr(self, name) is None else getattr(self, name)
                for name in _MODE_OPTIONS}
        if self.joint is None and pick["max_rounds"] < 2:
            pick["joint"] = False          # (the default joint fit needs a second round)
        o = dataclasses.replace(self, **pick,
                                animals=None if self.animals is None else tuple(self.animals))
        if o.workers < 1:
            raise UserError(f"--workers {o.workers}: need at least 1")
        if o.joint and o.max_rounds < 2:
            raise UserError(f"--joint with --max-rounds {o.max_rounds}: the joint fit follows "
                            "round 2's stage 1, so it needs at least 2 rounds")
        o.identify_settings().validate()
        return o

    def identify_settings(self, workers: int = 1) -> IdentifySettings:
        """The identification settings of every animal (of resolved settings), with
        ``workers`` processes for its starts."""
        return IdentifySettings(
            starts=self.starts, static_starts=self.static_starts, seed=self.seed,
            max_rounds=self.max_rounds, max_iter=self.max_iter,
            samples_per_step=self.samples_per_step, joint=self.joint,
            joint_dxi=self.joint_dxi, refine_solver=self.refine_solver,
            joint_single_pass=self.joint_single_pass, workers=workers)


# ---------------------------------------------------------------------------------------
# the study
# ---------------------------------------------------------------------------------------
@dataclass
class StudySummary:
    """What a study run did: per-animal task results, cross-validation, report paths."""

    options: dict
    animals: list
    tasks: dict = field(default_factory=dict)
    crossval: dict | None = None
    report: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    errors: list = field(default_factory=list)

    @property
    def exit_code(self) -> int:
        """:data:`~huxley_casadi.errors.EXIT_USER_ERROR` when a stage failed on bad input,
        :data:`~huxley_casadi.errors.EXIT_SOLVER_FAILURE` when one failed otherwise, else 0."""
        kinds = {e["kind"] for e in self.errors}
        if "user" in kinds:
            return EXIT_USER_ERROR
        return EXIT_SOLVER_FAILURE if kinds else EXIT_OK


def _alive(pid) -> bool:
    """Whether process ``pid`` runs on this host."""
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:             # (it runs, under another user)
        return True
    except (OSError, ValueError, TypeError, OverflowError):
        return False
    return True


def _holder(out: Path) -> str:
    """Who holds the lock of ``out``, from ``DIR/.study.lock.json``."""
    info = read_json(out / LOCK_INFO)
    if isinstance(info, dict) and "pid" in info and (
            info.get("host") != socket.gethostname() or _alive(info["pid"])):
        return (f"the study of pid {info['pid']} on host {info.get('host', '?')} since "
                f"{info.get('started', '?')}")
    return f"another study (it holds {out / LOCK_FILE})"


@contextmanager
def study_lock(out):
    """Hold the study directory ``out`` (it exists) for one study: the exclusive lock
    ``out/.study.lock`` (:mod:`filelock`, not waiting for it), and ``out/.study.lock.json``
    with this process's pid, host, start time and command line. Held by another process:
    :class:`UserError` naming it. A dead holder leaves no lock (the OS releases it with
    the process); its stale ``.study.lock.json`` is overwritten."""
    out = Path(out)
    lock = FileLock(str(out / LOCK_FILE), timeout=0)
    try:
        lock.acquire()
    except Timeout:
        raise UserError(f"{out} is in use by {_holder(out)}") from None
    info = dict(pid=os.getpid(), host=socket.gethostname(),
                started=time.strftime("%Y-%m-%d %H:%M:%S"), argv=list(sys.argv))
    try:
        write_json(out / LOCK_INFO, info)
        yield info
    finally:
        try:
            if (read_json(out / LOCK_INFO) or {}).get("pid") == info["pid"]:
                (out / LOCK_INFO).unlink()
        except OSError:
            pass
        lock.release()


def _refuse_own_input(data: Path, out: Path) -> None:
    """:class:`UserError` when ``data`` is the quick study's recording ``out/quick_data.h5``
    (the study would write its input over)."""
    q = out / QUICK_DATA
    same = data.resolve() == q.resolve()
    if not same and q.exists():
        try:
            same = os.path.samefile(data, q)
        except OSError:
            pass
    if same:
        raise UserError(f"--quick --data {data}: that is the quick study's own subset "
                        f"{q}, which it rewrites; pass the full recording")


def _select_animals(all_ids, wanted, data) -> list:
    if not wanted:
        return list(all_ids)
    out = []
    for w in wanted:
        k = next((a for a in all_ids if str(a) == str(w)), None)
        if k is None:
            raise UserError(f"{data}: no animal {w!r} (animals: {', '.join(map(str, all_ids))})")
        if k not in out:
            out.append(k)
    return out


def _describe(res: dict) -> str:
    parts = []
    for name, st in res.get("stages", {}).items():
        parts.append(f"{name} {st['status']}" + (f" ({st['wall_time']:.0f} s)"
                                                 if st["status"] == "done" else ""))
    return ", ".join(parts) or "nothing done"


def run_study(settings: StudySettings, stream=None) -> StudySummary:
    """Run the study (see the module docstring); returns its :class:`StudySummary`.

    Bad input raises :class:`UserError` before anything runs. A stage that fails for an
    animal does not stop the others: its error is in ``summary.errors`` (and in the
    report), and ``summary.exit_code`` is 1 (bad input) or 3 (a solver failure).
    """
    out_stream = stream or sys.stderr
    display = progress.current()

    def say(msg):
        display.write(f"[study] {msg}", out_stream)

    t_start = time.perf_counter()
    o = settings.resolved()
    out = Path(o.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: a file, not a study directory")
    if o.report_only:
        if not out.is_dir():
            raise UserError(f"{out}: no such study directory")
        summary = StudySummary(options=dataclasses.asdict(o), animals=[])
        with study_lock(out):
            summary.report = write_report(out)
        _say_unreadable(summary.report, say)
        say(f"report written: {summary.report['markdown']}, {summary.report['html']}")
        return summary
    if not o.data:
        raise UserError("--data FILE is required (unless --report-only)")
    data = Path(o.data)
    if not data.exists():
        raise UserError(f"{data}: no such file")
    if o.quick:
        _refuse_own_input(data, out)
    out.mkdir(parents=True, exist_ok=True)
    with study_lock(out):
        return _run(o, data, out, say, t_start)


def _say_unreadable(report: dict, say) -> None:
    for problem in report.get("unreadable", []):
        say(f"warning: {problem}: left out of the report")


def _run(o: StudySettings, data: Path, out: Path, say, t_start: float) -> StudySummary:
    """The study in the directory ``out`` it holds (:func:`run_study`)."""
    animals = load_animals(data)            # the checks: DataError (a UserError) on errors
    ids = _select_animals(list(animals), o.animals, data)
    if o.quick and o.animals is None:
        ids = ids[:QUICK["animals"]]
    summary = StudySummary(options=dataclasses.asdict(o), animals=[str(k) for k in ids])
    truth_tree = (read_provenance(data).get("truth") or {})
    has_truth = all(str(k) in truth_tree for k in ids)

    # the data the study works on
    work_data = data
    if o.quick:
        work_data = write_quick_data(data, out / QUICK_DATA, ids)
        n = {str(k): len(quick_trials(animals[k].trials)) for k in ids}
        say(f"quick study: {len(ids)} animal(s), trials per animal {sorted(set(n.values()))} "
            f"(of {sorted({len(animals[k].trials) for k in ids})}) in {work_data}")
    # one animal alone: its starts may use the workers instead
    ident = o.identify_settings(workers=o.workers if len(ids) == 1 and not o.scheduler else 1)
    specs = [dict(data=str(work_data), animal=str(k), out=str(out), identify=ident.to_dict(),
                  fresh=o.fresh, truth=has_truth, sim_method=o.sim_method) for k in ids]
    state = dict(options=summary.options, animals=summary.animals, data=str(data),
                 work_data=str(work_data), started=time.strftime("%Y-%m-%d %H:%M:%S"),
                 provenance=provenance(dict(summary.options)), tasks={})
    write_json(out / STATE_FILE, state)

    where = f"Dask scheduler {o.scheduler}" if o.scheduler else \
        f"{min(o.workers, len(specs))} process(es)"
    say(f"{len(specs)} animal(s): identification, model checks, energetics on {where}; "
        f"progress of each in {out / LOG_DIR}/animal_K.log")
    if not o.scheduler:
        # a cold cache: the steps every animal loads, compiled side by side once, before
        # the animals' processes would compile them one after another (or wait for it)
        compile_steps(ident, progress=say)
    t_tasks = time.perf_counter()
    n_done = [0]

    board = progress.current().board(
        "study", {str(k): progress_path(out, k) for k in ids}, planned_stages(ident))

    def on_done(res):
        board.ended(res["animal"], "failed" if res.get("errors") else "done")
        n_done[0] += 1
        summary.tasks[res["animal"]] = res
        for e in res.get("errors", []):
            summary.errors.append(dict(animal=res["animal"], **e))
        el = time.perf_counter() - t_tasks
        say(f"animal {res['animal']} ({n_done[0]} of {len(specs)}): {_describe(res)}; "
            f"elapsed {progress.hms(el)}")
        for e in res.get("errors", []):
            say(f"  animal {res['animal']}: {e['stage']} failed: {e['message']}")
        state["tasks"][res["animal"]] = {k: v for k, v in res.items()}
        write_json(out / STATE_FILE, state)

    try:
        with board:
            if o.scheduler:
                run_on_dask(specs, o.scheduler, on_done, say)
            else:
                run_in_processes(guarded_task, [(s,) for s in specs], o.workers, on_done)
    except KeyboardInterrupt:
        say("interrupted: finished starts and animals are kept; rerun the same command to "
            "resume")
        raise
    summary.timings["animals"] = time.perf_counter() - t_tasks

    # cross-validation over the animals identified with these options
    t_cv = time.perf_counter()
    ok = [k for k in ids if summary.tasks.get(str(k), {}).get("stages", {})
          .get("identification", {}).get("status") in ("done", "skipped")]
    summary.crossval = crossvalidate(work_data, out, ok, o, say)
    summary.timings["crossval"] = time.perf_counter() - t_cv
    if summary.crossval and summary.crossval.get("error"):
        summary.errors.append(dict(animal=None, **summary.crossval["error"]))

    # the report (it reads study.json: the state is saved first)
    state.update(timings=summary.timings, errors=summary.errors,
                 crossval={k: v for k, v in (summary.crossval or {}).items() if k != "error"})
    write_json(out / STATE_FILE, state)
    t_rep = time.perf_counter()
    try:
        summary.report = write_report(out)
        _say_unreadable(summary.report, say)
    except UserError as e:
        say(f"report failed: {e}")
        summary.errors.append(dict(animal=None, **stage_error("report", e)))
    summary.timings["report"] = time.perf_counter() - t_rep
    summary.timings["total"] = time.perf_counter() - t_start
    state.update(timings=summary.timings, errors=summary.errors,
                 finished=time.strftime("%Y-%m-%d %H:%M:%S"))
    write_json(out / STATE_FILE, state)
    if summary.report:
        say(f"report: {summary.report['markdown']}, {summary.report['html']} "
            f"({len(summary.report.get('figures', []))} figures)")
    t = {k: progress.hms(v) for k, v in summary.timings.items()}
    say(f"done in {t['total']} (animals {t['animals']}, cross-validation {t['crossval']}, "
        f"report {t['report']}); {len(summary.errors)} error(s)")
    return summary


def crossvalidate(data, out: Path, ids, o: StudySettings, say) -> dict | None:
    """Table 4 over the identified animals of ``ids`` (:mod:`huxley_casadi.problems.crossval`), written to
    ``out/crossval``; skipped when the stored matrix was made from the same fits of the
    animals with the same trials (their :func:`~.study_task.data_keys`).

    Returns ``dict(status, animals, mean, sd, wall_time)``, with ``error`` when it failed;
    None with fewer than two identified animals.
    """
    ident = out / IDENT_DIR
    fits, made_from = {}, {}
    for k in ids:
        p = ident / f"animal_{k}.json"
        d = read_json(p)
        if d is None or "parameters" not in d:
            continue
        fits[str(k)] = Parameters.from_dict(d["parameters"])
        made_from[str(k)] = [file_sha256(p), data_keys(data, k)["animal_sha256"]]
    if len(fits) < 2:
        say(f"cross-validation skipped: {len(fits)} identified animal(s), it needs 2")
        return None
    # the fits and the animals' trials, not the file's path nor its other animals
    key = hashlib.sha256(json.dumps(sorted(made_from.items())).encode()).hexdigest()
    cv_dir = out / CROSSVAL_DIR
    old = None if o.fresh else read_json(cv_dir / "crossval.json")
    if old is not None and old.get("study_key") == key:
        say(f"cross-validation: up to date ({len(fits)} animals)")
        return dict(status="skipped", animals=old["animals"], mean=old.get("off_diagonal_mean"),
                    sd=old.get("off_diagonal_sd"), wall_time=0.0)
    animals = load_animals(data)
    trials = {str(k): a.trials for k, a in animals.items() if str(k) in fits}
    say(f"cross-validation: {len(fits)} × {len(fits)} animals on "
        f"{min(o.workers, len(fits))} process(es)")
    try:
        with progress.current().counter("cross-validation pairs", len(fits) ** 2) as pairs:
            cv = crossval.crossval_matrix(trials, fits, workers=o.workers)
            pairs.advance(len(fits) ** 2)
    except (UserError, SolverFailure) as e:
        say(f"cross-validation failed: {e}")
        return dict(status="failed", error=stage_error("crossval", e))
    crossval.write(cv, cv_dir, dict(data=str(data), study=str(out)), figure=figure_crossval)
    d = read_json(cv_dir / "crossval.json")
    d["study_key"] = key
    write_json(cv_dir / "crossval.json", d)
    for f in cv.failures:
        say(f"cross-validation: {f}")
    for w in cv.warnings:
        say(f"cross-validation: warning: {w}")
    say(f"cross-validation: off-diagonal RMSE_rel {cv.mean:.2f} ± {cv.sd:.2f} % "
        f"({cv.wall_time:.0f} s)")
    return dict(status="done", animals=cv.animals, mean=cv.mean, sd=cv.sd,
                wall_time=cv.wall_time)
