"""The study: the article's whole analysis of a recording, resumable, in separate processes.

For every animal of an HDF5 recording (``docs/data_format.md``), in order:

1. **identification** (MODEL.md §8 steps 1–2; :func:`huxley_casadi.commands.identify.identify`):
   ``DIR/identification/animal_K.json`` with its checkpoint, so that an interrupted study
   resumes where it stopped;
2. **model checks** (:func:`model_checks`): the force–length data against the fitted model
   (Fig. 2) and, on virtual data, the RMSE_rel of the truth parameters on the same trials
   (the noise floor the fit is held against): ``DIR/checks/checks_K.json``;
3. **energetics** (MODEL.md §7; :func:`huxley_casadi.commands.energetics.fit_animal`) with
   the identified parameters, and on virtual data also with the truth ones:
   ``DIR/energetics/energetics_K.json`` (with Fig. 3), ``DIR/energetics_truth/``.

These three run per animal in one task: tasks run in separate processes (``spawn``;
never threads around IPOPT, whose MUMPS is not thread-safe) or on a ``dask.distributed``
scheduler. Then, over all animals, **cross-validation** (:mod:`problems.crossval`, the
article's Table 4: ``DIR/crossval/``) and the **report** (:mod:`huxley_casadi.report`:
``DIR/report.md``, ``DIR/report.html``, ``DIR/figures/``, ``DIR/tables/``).

A stage whose result file exists and was made with the same options is not redone, so
rerunning the same command resumes: finished animals are skipped, an interrupted
identification continues from its checkpoint (finished starts are kept). ``fresh=True``
redoes everything.

``quick=True`` runs a reduced study (:data:`QUICK`): the first two animals (unless
``animals`` are given), a subset of the trials of each (:func:`quick_trials`, written to
``DIR/quick_data.h5``), one start per fit, one static/dynamic round. It shows the whole pipeline and report in minutes; its
numbers are not the article's procedure (fewer trials constrain the dynamic parameters
less).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from .commands.identify import JOINT_REFINED_DXI, PROCEDURE, REFINE_SOLVERS, check_joint_dxi
from .errors import SolverFailure, UserError
from .io import file_sha256
from .processes import run_in_processes

#: the reduced study of ``--quick``. One round: the static fit uses the literature prior
#: of the dynamic parameters (problems.dynamic.PRIOR) and is not redone with the fitted
#: ones, which biases F_max by the few per cent the 100-Hz plateau depends on τ_act,
#: τ_deact and κ — acceptable for a demonstration, not for results.
QUICK = dict(
    starts=1,               # dynamic starts
    static_starts=1,        # static starts
    max_rounds=1,           # static/dynamic alternations
    animals=2,              # the first animals of the file, unless --animals says otherwise
    # per animal: the force–length trials nearest these offsets from l_MTC,opt [m] (the
    # whole range, two of them long enough for passive force), the force–frequency trials
    # nearest these stimulation rates [Hz], the con/ecc sinusoid pairs nearest these
    # (amplitude [m], frequency [Hz]) conditions, and every metabolic trial
    force_length_offsets=(-1.0e-3, -0.25e-3, 0.25e-3, 0.75e-3),
    force_frequency_rates=(30.0, 100.0),
    sinusoids=((0.25e-3, 2.0), (0.50e-3, 3.0)),
    # one round leaves no place for the joint fit; one step per sample
    samples_per_step=1, joint=False, joint_single_pass=False, refine_solver="ipopt",
)
#: defaults of the full study: those of ``huxley-casadi identify`` (commands.identify.PROCEDURE)
FULL = dict(starts=4, max_rounds=4, **PROCEDURE)
#: the options whose default is the mode's (QUICK or FULL)
_MODE_OPTIONS = ("starts", "static_starts", "max_rounds", "samples_per_step", "joint",
                 "joint_single_pass", "refine_solver")

#: sub-directories of the study directory
IDENT_DIR, CHECKS_DIR, ENERGETICS_DIR, ENERGETICS_TRUTH_DIR, CROSSVAL_DIR, LOG_DIR = (
    "identification", "checks", "energetics", "energetics_truth", "crossval", "logs")
QUICK_DATA = "quick_data.h5"
STATE_FILE = "study.json"


@dataclass(frozen=True)
class StudyOptions:
    """What the study does (every field has the command line's default).

    Attributes
    ----------
    data : the HDF5 recording.
    out : the study directory (created).
    quick : run the reduced study of :data:`QUICK`.
    animals : ids of the animals to include (None: every animal of the file).
    starts, static_starts, max_rounds : of the identification. These and the four
        options of the procedure below are None by default: :data:`QUICK`'s or
        :data:`FULL`'s values (FULL: ``commands.identify.PROCEDURE``, the procedure that
        passes the acceptance on every virtual animal).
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

    def resolved(self) -> "StudyOptions":
        """The options with the mode's defaults filled in, checked (:class:`UserError`)."""
        base = QUICK if self.quick else FULL
        pick = {name: base[name] if getattr(self, name) is None else getattr(self, name)
                for name in _MODE_OPTIONS}
        if self.joint is None and pick["max_rounds"] < 2:
            pick["joint"] = False          # (the default joint fit needs a second round)
        o = dataclasses.replace(self, **pick,
                                animals=None if self.animals is None else tuple(self.animals))
        for name in ("starts", "static_starts", "max_rounds", "workers"):
            if getattr(o, name) < 1:
                raise UserError(f"--{name.replace('_', '-')} {getattr(o, name)}: need at least 1")
        if o.max_iter is not None and o.max_iter < 1:
            raise UserError(f"--max-iter {o.max_iter}: need at least 1")
        if o.samples_per_step < 1:
            raise UserError(f"--samples-per-step {o.samples_per_step}: need at least 1")
        if o.joint and o.max_rounds < 2:
            raise UserError(f"--joint with --max-rounds {o.max_rounds}: the joint fit follows "
                            "round 2's stage 1, so it needs at least 2 rounds")
        check_joint_dxi(o.joint_dxi)
        if o.refine_solver not in REFINE_SOLVERS:
            raise UserError(f"--refine-solver {o.refine_solver}: expected "
                            f"{' or '.join(REFINE_SOLVERS)}")
        return o


# ---------------------------------------------------------------------------------------
# the reduced data of --quick
# ---------------------------------------------------------------------------------------
def _nearest(trials, score):
    return min(trials, key=lambda tr: (score(tr), tr.name)) if trials else None


def quick_trials(trials: Sequence) -> list:
    """The trials of one animal that the quick study keeps (see :data:`QUICK`).

    Selection by kind and condition attributes (``meta``: ``offset``, ``pulse_rate``,
    ``amplitude``, ``frequency``, ``phase``), so that it works on any recording: the
    force–length trials nearest each offset of ``QUICK["force_length_offsets"]`` (all of
    them when they carry no ``offset``); every metabolic trial; the force–frequency
    trials nearest each rate of ``QUICK["force_frequency_rates"]``; per condition of
    ``QUICK["sinusoids"]`` the nearest concentric and eccentric sinusoid. Trials without
    an attribute count as farthest, ties go to the first name in sort order; protocol
    order is kept.
    """
    keep = set()
    fl = [tr for tr in trials if tr.kind == "force_length"]
    if fl and all("offset" in tr.meta for tr in fl):
        for off in QUICK["force_length_offsets"]:
            keep.add(_nearest(fl, lambda t: abs(float(t.meta["offset"]) - off)).name)
    else:
        keep.update(tr.name for tr in fl)
    ff = [tr for tr in trials if tr.kind == "force_frequency"]
    for rate in QUICK["force_frequency_rates"]:
        tr = _nearest(ff, lambda t: abs(float(t.meta.get("pulse_rate", math.inf)) - rate))
        if tr is not None:
            keep.add(tr.name)
    sin = [tr for tr in trials if tr.kind == "sinusoid"]
    for amp, freq in QUICK["sinusoids"]:
        for phase in ("con", "ecc"):
            cand = [t for t in sin if t.meta.get("phase") == phase] or sin
            tr = _nearest(cand, lambda t: abs(float(t.meta.get("amplitude", math.inf)) - amp) / amp
                          + abs(float(t.meta.get("frequency", math.inf)) - freq) / freq)
            if tr is not None:
                keep.add(tr.name)
    return [tr for tr in trials if tr.kind == "metabolic" or tr.name in keep]


def write_quick_data(data, out_path, animals) -> Path:
    """Write the quick study's recording: ``animals`` (ids) of ``data`` with
    :func:`quick_trials`, and ``data``'s provenance (the truth parameters of virtual data).

    An existing file made from the same source (its SHA-256 is stored in the root
    attribute ``source_sha256``) and with the same animals is kept as it is, so that the
    identification checkpoints (keyed by the trial data) stay valid across reruns.
    """
    import h5py

    from .io import Animal, load_animals, read_provenance, write_animals

    out_path = Path(out_path)
    src_sha = file_sha256(data)
    ids = ",".join(map(str, animals))
    if out_path.exists():
        try:
            with h5py.File(out_path, "r") as f:
                if (f.attrs.get("source_sha256") == src_sha and f.attrs.get("source_animals") == ids):
                    return out_path
        except OSError:
            pass
    full = load_animals(data, smooth_length=False)
    reduced = []
    for k in animals:
        a = full[k]
        reduced.append(Animal(id=a.id, mass=a.mass, fibre_length_rest=a.fibre_length_rest,
                              temperature=a.temperature,
                              notes=(a.notes + " " if a.notes else "") + "(quick-study subset)",
                              trials=quick_trials(a.trials)))
    write_animals(out_path, reduced, force=True, provenance=read_provenance(data) or None,
                  attrs=dict(source=str(data), source_sha256=src_sha, source_animals=ids,
                             quick_selection=json.dumps(QUICK)))
    return out_path


# ---------------------------------------------------------------------------------------
# model checks: Fig. 2 data and the truth's RMSE
# ---------------------------------------------------------------------------------------
def force_length_points(params, trials) -> list[dict]:
    """Measured and modelled passive and active forces of the force–length trials [N].

    The windows are the static fit's (:func:`problems.static.windows`: the mean before the
    first pulse, the mean over the end of the tetanus); the model is the full simulation
    with ``params``. ``offset`` is the trial's MTC length relative to ``params.l_mtc_opt`` [m].
    """
    from problems import static

    from .cost import WindowResidual
    from .identification import fresh_simulator

    fl = static.force_length_trials(trials)
    pw = params.pulse_width
    res = WindowResidual([tr.t for tr in fl], [tr.force for tr in fl],
                         [static.windows(tr, pw) for tr in fl], params.F_max)
    out = []
    for i, tr in enumerate(fl):
        model = fresh_simulator(tr, "collocation", pw).run(params).force
        (pm, am), (pd, ad) = res.means(i, model), res.targets[i]
        out.append(dict(trial=tr.name, l_mtc=float(np.median(tr.l_mtc)),
                        offset=float(np.median(tr.l_mtc)) - params.l_mtc_opt,
                        passive_measured=float(pd), active_measured=float(ad),
                        passive_model=float(pm), active_model=float(am)))
    return out


def dynamic_rmse(params, trials, F_norm: float) -> dict:
    """RMSE_rel (Eqn 14) of ``params`` over the dynamic trials, normalised by ``F_norm``
    [N]: overall and per trial [%]."""
    from problems.dynamic import dynamic_trials

    from .cost import Eqn14Residual
    from .identification import fresh_simulator

    dyn = dynamic_trials(trials)
    res = Eqn14Residual([tr.t for tr in dyn], [tr.force for tr in dyn], F_norm)
    models = [fresh_simulator(tr, "collocation", params.pulse_width).run(params).force
              for tr in dyn]
    return dict(rmse_rel=res.rmse(models),
                per_trial=dict(zip([tr.name for tr in dyn], res.per_trial_rmse(models))))


def model_checks(animal, ident: dict, truth=None) -> dict:
    """The checks of one identified animal: Fig. 2 points with the identified parameters;
    with ``truth`` (Parameters, virtual data) also with the truth ones, and the RMSE_rel of
    the truth on the dynamic trials normalised by the identified F_max (the noise floor)."""
    from .parameters import Parameters

    P = Parameters.from_dict(ident["parameters"])
    d = dict(animal=str(animal.id), force_length=force_length_points(P, animal.trials))
    if truth is not None:
        d["force_length_truth"] = force_length_points(truth, animal.trials)
        d["truth_dynamic"] = dynamic_rmse(truth, animal.trials, P.F_max)
    return d


# ---------------------------------------------------------------------------------------
# one animal's task (runs in a worker process or on a Dask worker)
# ---------------------------------------------------------------------------------------
def _ident_options(spec: dict) -> dict:
    return dict(starts=spec["starts"], static_starts=spec["static_starts"], seed=spec["seed"],
                max_rounds=spec["max_rounds"], max_iter=spec["max_iter"],
                samples_per_step=spec.get("samples_per_step", 1),
                joint=spec.get("joint", False),
                joint_dxi=spec.get("joint_dxi", JOINT_REFINED_DXI),
                refine_solver=spec.get("refine_solver", "ipopt"),
                joint_single_pass=spec.get("joint_single_pass", False))


def _joint_wanted(spec: dict) -> tuple[bool, float | None, bool]:
    """(joint, joint_dxi, joint_single_pass) as the identification records them in its
    options."""
    from problems.dynamic import joint_options

    return joint_options(spec.get("joint", False), spec.get("joint_dxi", JOINT_REFINED_DXI),
                         spec["max_rounds"], spec.get("joint_single_pass", False))


def _ident_done(path: Path, spec: dict) -> bool:
    """Whether ``animal_K.json`` exists and was made from the same data with the same options."""
    try:
        d = json.loads(path.read_text())
        o = d["provenance"]["options"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    want = dict(data=str(spec["data"]), starts=spec["starts"],
                static_starts=spec["static_starts"], max_rounds=spec["max_rounds"])
    if any(o.get(k) != v for k, v in want.items()):
        return False
    if d["provenance"].get("seeds", {}).get("static") != spec["seed"]:
        return False
    if o.get("samples_per_step", 1) != spec.get("samples_per_step", 1):
        return False
    joint, joint_dxi, single_pass = _joint_wanted(spec)
    if (bool(o.get("joint", False)), o.get("joint_dxi")) != (joint, joint_dxi):
        return False
    # (as identify_animal records it: only when the second pass is made)
    solver = spec.get("refine_solver", "ipopt") if joint_dxi is not None else "ipopt"
    if o.get("refine_solver", "ipopt") != solver:
        return False
    if o.get("joint_single_pass", False) != single_pass:
        return False
    ipopt = o.get("ipopt") or {}
    return ipopt.get("max_iter") == spec["max_iter"]


def _json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _error(stage: str, e: BaseException) -> dict:
    kind = "user" if isinstance(e, UserError) else ("solver" if isinstance(e, SolverFailure)
                                                    else "internal")
    msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return dict(stage=stage, kind=kind, message=msg,
                traceback=None if kind != "internal" else traceback.format_exc())


def animal_task(spec: dict) -> dict:
    """Identification, model checks and energetics of one animal (see the module docstring).

    ``spec`` (plain, picklable): ``data, animal, out, starts, static_starts, seed,
    max_rounds, max_iter, workers, fresh, truth`` (whether the file has truth parameters),
    ``sim_method``. Never raises for a failed stage: returns ``dict(animal, stages, errors,
    wall_time)`` with each stage's status ("done", "skipped" = already done, "failed") and
    time, and the errors (``kind`` "user", "solver" or "internal").
    """
    from .commands import energetics as en_cmd
    from .commands import identify as id_cmd
    from .identification import write_json
    from .io import load_animals

    t0 = time.perf_counter()
    out = Path(spec["out"])
    k = spec["animal"]
    stages, errors = {}, []
    ident_path = out / IDENT_DIR / f"animal_{k}.json"
    checks_path = out / CHECKS_DIR / f"checks_{k}.json"
    log_path = out / LOG_DIR / f"animal_{k}.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    result = dict(animal=str(k), stages=stages, errors=errors)

    def stage(name, fn):
        ts = time.perf_counter()
        try:
            fn()
            stages[name] = dict(status="done", wall_time=time.perf_counter() - ts)
            return True
        except (UserError, SolverFailure, Exception) as e:   # a stage fails, the study goes on
            stages[name] = dict(status="failed", wall_time=time.perf_counter() - ts)
            errors.append(_error(name, e))
            return False

    with open(log_path, "a") as log:
        print(f"--- study task, animal {k}, {time.strftime('%Y-%m-%d %H:%M:%S')}", file=log,
              flush=True)
        # 1. identification
        if not spec["fresh"] and _ident_done(ident_path, spec):
            stages["identification"] = dict(status="skipped", wall_time=0.0)
        elif not stage("identification", lambda: id_cmd.identify(
                spec["data"], k, out / IDENT_DIR, workers=spec["workers"],
                fresh=spec["fresh"], progress=True, stream=log, **_ident_options(spec))):
            result["wall_time"] = time.perf_counter() - t0
            return result
        ident = _json(ident_path)
        ident_sha, data_sha = file_sha256(ident_path), file_sha256(spec["data"])
        animals = load_animals(spec["data"])
        a = next(v for kk, v in animals.items() if str(kk) == str(k))
        truth = None
        if spec["truth"]:
            truth = en_cmd.truth_parameters(spec["data"], a.id)

        # 2. model checks (Fig. 2, truth RMSE)
        old = None if spec["fresh"] else _json(checks_path)
        if (old is not None and old.get("identification_sha256") == ident_sha
                and old.get("data_sha256") == data_sha):
            stages["checks"] = dict(status="skipped", wall_time=0.0)
        else:
            def checks():
                d = model_checks(a, ident, truth)
                d.update(identification_sha256=ident_sha, data_sha256=data_sha)
                write_json(checks_path, d)
            stage("checks", checks)

        # 3. energetics, with the identified parameters and (virtual data) with the truth
        has_met = any(tr.kind == "metabolic" for tr in a.trials)
        if not has_met:
            stages["energetics"] = dict(status="no metabolic trials", wall_time=0.0)
        else:
            en_path = out / ENERGETICS_DIR / f"energetics_{a.id}.json"
            old = None if spec["fresh"] else _json(en_path)
            prov = (old or {}).get("provenance", {})
            if prov.get("parameters_sha256") == ident_sha and prov.get("data_sha256") == data_sha:
                stages["energetics"] = dict(status="skipped", wall_time=0.0)
            else:
                stage("energetics", lambda: en_cmd.fit_animal(
                    spec["data"], a.id, params=str(ident_path), out=out / ENERGETICS_DIR,
                    figures=True, sim_method=spec["sim_method"]))
            if truth is not None:
                en_path = out / ENERGETICS_TRUTH_DIR / f"energetics_{a.id}.json"
                old = None if spec["fresh"] else _json(en_path)
                if old is not None and old.get("provenance", {}).get("data_sha256") == data_sha:
                    stages["energetics_truth"] = dict(status="skipped", wall_time=0.0)
                else:
                    stage("energetics_truth", lambda: en_cmd.fit_animal(
                        spec["data"], a.id, truth=True, out=out / ENERGETICS_TRUTH_DIR,
                        sim_method=spec["sim_method"]))
        for e in errors:
            print(f"{e['stage']} failed ({e['kind']}): {e['message']}", file=log)
            if e.get("traceback"):
                print(e["traceback"], file=log)
    result["wall_time"] = time.perf_counter() - t0
    return result


def _task_guard(spec: dict) -> dict:
    """:func:`animal_task` that also reports an unexpected exception instead of raising."""
    try:
        return animal_task(spec)
    except KeyboardInterrupt:
        return dict(animal=str(spec["animal"]), stages={}, interrupted=True,
                    errors=[dict(stage="task", kind="interrupted", message="interrupted")])
    except Exception as e:       # noqa: BLE001 — reported, not swallowed
        return dict(animal=str(spec["animal"]), stages={}, errors=[_error("task", e)])


# ---------------------------------------------------------------------------------------
# running the tasks
# ---------------------------------------------------------------------------------------
def _run_dask(specs, address, on_done):
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise UserError("--scheduler needs dask.distributed: "
                        "pip install 'huxley_casadi[distributed]'") from None
    try:
        client = Client(address, timeout="30s")
    except (OSError, TimeoutError) as e:
        raise UserError(f"cannot connect to the Dask scheduler at {address!r}: {e}") from None
    try:
        futs = [client.submit(_task_guard, s, pure=False, key=f"study-animal-{s['animal']}-"
                              f"{hashlib.sha1(repr(sorted(s.items())).encode()).hexdigest()[:10]}")
                for s in specs]
        for fut in as_completed(futs):
            on_done(fut.result())
    finally:
        client.close()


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
        kinds = {e["kind"] for e in self.errors}
        if "user" in kinds:
            return 1
        return 2 if kinds else 0


def _hms(s: float) -> str:
    m, s = divmod(int(round(s)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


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


def run(options: StudyOptions, stream=None) -> StudySummary:
    """Run the study (see the module docstring); returns its :class:`StudySummary`.

    Bad input raises :class:`UserError` before anything runs. A stage that fails for an
    animal does not stop the others: its error is in ``summary.errors`` (and in the
    report), and ``summary.exit_code`` is 1 (bad input) or 2 (a solver failure).
    """
    from . import report as report_mod
    from .identification import provenance, write_json
    from .io import load_animals, read_provenance

    out_stream = stream or sys.stderr

    def say(msg):
        print(f"[study] {msg}", file=out_stream, flush=True)

    t_start = time.perf_counter()
    o = options.resolved()
    out = Path(o.out)
    if o.report_only:
        summary = StudySummary(options=dataclasses.asdict(o), animals=[])
        summary.report = report_mod.write_report(out)
        say(f"report written: {summary.report['markdown']}, {summary.report['html']}")
        return summary
    if not o.data:
        raise UserError("--data FILE is required (unless --report-only)")
    data = Path(o.data)
    if not data.exists():
        raise UserError(f"{data}: no such file")
    out.mkdir(parents=True, exist_ok=True)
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
    specs = [dict(data=str(work_data), animal=str(k), out=str(out), starts=o.starts,
                  static_starts=o.static_starts, seed=o.seed, max_rounds=o.max_rounds,
                  max_iter=o.max_iter, fresh=o.fresh, truth=has_truth,
                  sim_method=o.sim_method, workers=1,
                  samples_per_step=o.samples_per_step, joint=o.joint,
                  joint_dxi=o.joint_dxi, refine_solver=o.refine_solver,
                  joint_single_pass=o.joint_single_pass) for k in ids]
    # one animal alone: its starts may use the workers instead
    if len(specs) == 1 and not o.scheduler:
        specs[0]["workers"] = o.workers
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
        from problems.dynamic import compile_steps

        compile_steps(max_rounds=o.max_rounds, progress=say,
                      samples_per_step=o.samples_per_step, joint=o.joint,
                      joint_dxi=o.joint_dxi, joint_single_pass=o.joint_single_pass)
    t_tasks = time.perf_counter()
    n_done = [0]

    def on_done(res):
        n_done[0] += 1
        summary.tasks[res["animal"]] = res
        for e in res.get("errors", []):
            summary.errors.append(dict(animal=res["animal"], **e))
        el = time.perf_counter() - t_tasks
        say(f"animal {res['animal']} ({n_done[0]} of {len(specs)}): {_describe(res)}; "
            f"elapsed {_hms(el)}")
        for e in res.get("errors", []):
            say(f"  animal {res['animal']}: {e['stage']} failed: {e['message']}")
        state["tasks"][res["animal"]] = {k: v for k, v in res.items()}
        write_json(out / STATE_FILE, state)

    try:
        if o.scheduler:
            _run_dask(specs, o.scheduler, on_done)
        else:
            run_in_processes(_task_guard, [(s,) for s in specs], o.workers, on_done)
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
        summary.report = report_mod.write_report(out)
    except UserError as e:
        summary.errors.append(dict(animal=None, **_error("report", e)))
    summary.timings["report"] = time.perf_counter() - t_rep
    summary.timings["total"] = time.perf_counter() - t_start
    state.update(timings=summary.timings, errors=summary.errors,
                 finished=time.strftime("%Y-%m-%d %H:%M:%S"))
    write_json(out / STATE_FILE, state)
    if summary.report:
        say(f"report: {summary.report['markdown']}, {summary.report['html']} "
            f"({len(summary.report.get('figures', []))} figures)")
    say(f"done in {_hms(summary.timings['total'])} (animals {_hms(summary.timings['animals'])}, "
        f"cross-validation {_hms(summary.timings['crossval'])}, report "
        f"{_hms(summary.timings['report'])}); {len(summary.errors)} error(s)")
    return summary


def crossvalidate(data, out: Path, ids, o: StudyOptions, say) -> dict | None:
    """Table 4 over the identified animals of ``ids`` (:mod:`problems.crossval`), written to
    ``out/crossval``; skipped when the stored matrix was made from the same fits.

    Returns ``dict(status, animals, mean, sd, wall_time)``, with ``error`` when it failed;
    None with fewer than two identified animals.
    """
    from problems import crossval

    from .identification import write_json
    from .io import load_animals
    from .parameters import Parameters

    ident = out / IDENT_DIR
    fits, shas = {}, {}
    for k in ids:
        p = ident / f"animal_{k}.json"
        d = _json(p)
        if d is None or "parameters" not in d:
            continue
        fits[str(k)] = Parameters.from_dict(d["parameters"])
        shas[str(k)] = file_sha256(p)
    if len(fits) < 2:
        say(f"cross-validation skipped: {len(fits)} identified animal(s), it needs 2")
        return None
    key = hashlib.sha256(json.dumps([str(data), file_sha256(data), sorted(shas.items())]).encode()
                         ).hexdigest()
    cv_dir = out / CROSSVAL_DIR
    old = None if o.fresh else _json(cv_dir / "crossval.json")
    if old is not None and old.get("study_key") == key:
        say(f"cross-validation: up to date ({len(fits)} animals)")
        return dict(status="skipped", animals=old["animals"], mean=old.get("off_diagonal_mean"),
                    sd=old.get("off_diagonal_sd"), wall_time=0.0)
    animals = load_animals(data)
    trials = {str(k): a.trials for k, a in animals.items() if str(k) in fits}
    say(f"cross-validation: {len(fits)} × {len(fits)} animals on "
        f"{min(o.workers, len(fits))} process(es)")
    try:
        cv = crossval.crossval_matrix(trials, fits, workers=o.workers)
    except (UserError, SolverFailure) as e:
        say(f"cross-validation failed: {e}")
        return dict(status="failed", error=_error("crossval", e))
    crossval.write(cv, cv_dir, dict(data=str(data), study=str(out)))
    d = _json(cv_dir / "crossval.json")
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
