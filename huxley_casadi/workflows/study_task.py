"""One animal's task of the study, in a worker process or on a Dask worker.

:func:`animal_task` runs the identification, the model checks and the energetics of one
animal (docs/model.md §8; the stages of :mod:`huxley_casadi.workflows.study`), skipping
a stage whose result exists and was made from the same data with the same settings, and
reports each stage's status instead of raising.

"The same data" is the animal's content, not the file's path: :func:`data_keys` digests
what the recording holds of the animal (``/animals/<id>``, docs/data_format.md) and of
its truth (``/provenance/truth/<id>``), so a changed animal is redone and the others of
the file are not, and a moved file is no reason to redo anything. A result whose
workflow does not record these digests (the identification, the energetics) gets a
sidecar ``input_<result>.json`` (:func:`write_stamp`) that holds them together with the
SHA-256 of the result file it describes; the model checks record them themselves.

Progress: each task keeps its animal's state (stage, start, iterations; the model checks
and energetics after them) in ``DIR/logs/animal_K.progress.json`` beside its log
(:class:`huxley_casadi.progress.FileTracker`), which the study's console reads: a file,
because the task may run in another process or on a Dask worker (which already shares
the study directory), and because it outlives a worker that dies.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
import traceback
from pathlib import Path

import h5py
import numpy as np

from .. import progress
from ..errors import SolverFailure, UserError
from ..io import load_animals
from ..problems.procedure import planned_stages
from ..problems.settings import IdentifySettings
from ..records import file_sha256, write_json
from .checks import model_checks
from .energetics import EnergeticsSettings, fit_energetics, truth_parameters
from .identify import identify

#: sub-directories of the study directory
IDENT_DIR, CHECKS_DIR, ENERGETICS_DIR, ENERGETICS_TRUTH_DIR, CROSSVAL_DIR, LOG_DIR = (
    "identification", "checks", "energetics", "energetics_truth", "crossval", "logs")
STATE_FILE = "study.json"


# ---------------------------------------------------------------------------------------
# one animal's task (runs in a worker process or on a Dask worker)
# ---------------------------------------------------------------------------------------
def _tree_sha256(group) -> str:
    """SHA-256 of an HDF5 group: every member's name (in the file's order, which is the
    trials' protocol order), attributes and values (as read, so compression does not
    count)."""
    h = hashlib.sha256()

    def value(v) -> bytes:
        if isinstance(v, bytes):
            return v
        if isinstance(v, str):
            return v.encode()
        a = np.asarray(v)
        if a.dtype.kind in "OSUV":
            return repr(a.tolist()).encode()
        return f"{a.dtype.str}{a.shape}".encode() + np.ascontiguousarray(a).tobytes()

    def add(name: str, obj) -> None:
        h.update(f"\0{name}\0".encode())
        for k in sorted(obj.attrs):
            h.update(f"@{k}=".encode() + value(obj.attrs[k]))
        if isinstance(obj, h5py.Dataset):
            h.update(b"=" + value(obj[()]))
        else:
            for child in obj:
                add(f"{name}/{child}", obj[child])

    add("", group)
    return h.hexdigest()


def data_keys(data, animal) -> dict:
    """What the results of animal ``animal`` depend on in the recording ``data``:
    ``animal_sha256``, the SHA-256 of its group ``/animals/<id>`` (metadata, trials in
    their order, every sample; docs/data_format.md), and ``truth_sha256``, that of
    ``/provenance/truth/<id>`` (None when the file has no truth for it)."""
    try:
        with h5py.File(data, "r") as f:
            g = f.get(f"animals/{animal}")
            if not isinstance(g, h5py.Group):
                raise UserError(f"{data}: no animal {animal!r}")
            t = f.get(f"provenance/truth/{animal}")
            return dict(animal_sha256=_tree_sha256(g),
                        truth_sha256=_tree_sha256(t) if isinstance(t, h5py.Group) else None)
    except OSError as e:
        raise UserError(f"{data}: cannot read the recording ({e})") from None


def stamp_path(result: Path) -> Path:
    """The sidecar of a result file: ``input_<stem>.json`` beside it (a name that the
    ``animal_*.json`` and ``energetics_*.json`` patterns of the readers do not match)."""
    result = Path(result)
    return result.with_name(f"input_{result.stem}.json")


def write_stamp(result: Path, keys: dict) -> None:
    """Record that ``result`` (as it is now: its SHA-256) was made from the data ``keys``
    (:func:`data_keys`) describe."""
    write_json(stamp_path(result), dict(result=Path(result).name,
                                        result_sha256=file_sha256(result), **keys))


def stamp_matches(result: Path, keys: dict) -> bool | None:
    """Whether ``result`` was made from the data ``keys`` describe, by its sidecar: True
    or False; None when there is no sidecar for this very file (none, unreadable, or one
    of an earlier version of the result: the result was written without the study)."""
    try:
        st = json.loads(stamp_path(result).read_text())
        if st["result_sha256"] != file_sha256(result):
            return None
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return all(st.get(k) == v for k, v in keys.items())


def _newer(data, path: Path) -> bool:
    """Whether the file ``data`` was modified after ``path`` was written."""
    try:
        return os.stat(data).st_mtime_ns > os.stat(path).st_mtime_ns
    except OSError:
        return False


def identification_done(path: Path, data, settings: IdentifySettings,
                        keys: dict | None = None) -> bool:
    """Whether ``animal_K.json`` exists and was made from the same data with the same
    settings (as the identification applied and recorded them).

    The same data: with ``keys`` (:func:`data_keys`' ``animal_sha256``) and a sidecar of
    the file (:func:`stamp_matches`), the animal's content, whatever the file's path. A
    result without the sidecar (written by ``huxley-casadi identify``, or by a study
    interrupted before it stamped the result) counts when it names ``data``'s path and
    ``data`` was not modified after it.
    """
    try:
        d = json.loads(path.read_text())
        o = d["provenance"]["options"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    stamped = None if keys is None else stamp_matches(path, keys)
    if stamped is False:
        return False
    if stamped is None and (o.get("data") != str(data) or _newer(data, path)):
        return False
    s, a = settings, settings.applied()
    want = dict(starts=s.starts, static_starts=s.static_starts, max_rounds=s.max_rounds)
    if any(o.get(k) != v for k, v in want.items()):
        return False
    if d["provenance"].get("seeds", {}).get("static") != s.seed:
        return False
    # a fit on a protocol's command lengths is not one on the recorded lengths
    if (o.get("command_lengths") or {}).get("file") != s.command_lengths:
        return False
    recorded = (o.get("samples_per_step", 1), bool(o.get("joint", False)), o.get("joint_dxi"),
                o.get("refine_solver", "ipopt"), o.get("joint_single_pass", False),
                (o.get("ipopt") or {}).get("max_iter"))
    return recorded == (s.samples_per_step, a.joint, a.joint_dxi, a.refine_solver,
                        a.joint_single_pass, s.max_iter)


def read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def stage_error(stage: str, e: BaseException) -> dict:
    kind = "user" if isinstance(e, UserError) else ("solver" if isinstance(e, SolverFailure)
                                                    else "internal")
    msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return dict(stage=stage, kind=kind, message=msg,
                traceback=None if kind != "internal" else traceback.format_exc())


def animal_task(spec: dict) -> dict:
    """Identification, model checks and energetics of one animal (see the module docstring).

    ``spec`` (plain, picklable): ``data, animal, out, identify`` (the
    :class:`IdentifySettings` as a dict), ``fresh``, ``truth`` (whether the file has truth
    parameters), ``sim_method``. Never raises for a failed stage: returns ``dict(animal, stages, errors,
    wall_time)`` with each stage's status ("done", "skipped" = already done, "failed") and
    time, and the errors (``kind`` "user", "solver" or "internal").
    """
    t0 = time.perf_counter()
    settings = IdentifySettings.from_dict(spec["identify"])
    out = Path(spec["out"])
    k = spec["animal"]
    fresh = spec["fresh"]
    stages, errors = {}, []
    ident_path = out / IDENT_DIR / f"animal_{k}.json"
    checks_path = out / CHECKS_DIR / f"checks_{k}.json"
    log_path = out / LOG_DIR / f"animal_{k}.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    result = dict(animal=str(k), stages=stages, errors=errors)
    tracker = progress.FileTracker(progress_path(out, k), f"animal {k}",
                                   planned_stages(settings))

    def stage(name, fn):
        """Run ``fn`` as stage ``name``: "skipped" when it returns that, else "done"."""
        ts = time.perf_counter()
        try:
            status = fn() or "done"
            stages[name] = dict(status=status, wall_time=time.perf_counter() - ts)
            return True
        except (UserError, SolverFailure, Exception) as e:   # a stage fails, the study goes on
            stages[name] = dict(status="failed", wall_time=time.perf_counter() - ts)
            errors.append(stage_error(name, e))
            return False

    def skip_or_make(path: Path, keys: dict, recorded: bool, make):
        """The stage of the result file ``path``: "skipped" when its sidecar says it was
        made from ``keys``' data, or, without one, when ``recorded`` (its own record of the
        data file's SHA-256 matches; the sidecar is written then); else ``make()`` and the
        sidecar."""
        stamped = None if fresh else stamp_matches(path, keys)
        if stamped or (stamped is None and not fresh and recorded):
            if stamped is None:
                write_stamp(path, keys)
            return "skipped"
        make()
        write_stamp(path, keys)
        return None

    keys = {}

    def identification():
        keys.update(data_keys(spec["data"], k))
        want = dict(animal_sha256=keys["animal_sha256"])
        if not fresh and identification_done(ident_path, spec["data"], settings, want):
            if stamp_matches(ident_path, want) is None:
                write_stamp(ident_path, want)
            tracker.complete(preloaded=True)
            return "skipped"
        identify(spec["data"], k, settings, out=out / IDENT_DIR, fresh=fresh, progress=True,
                 stream=log)
        write_stamp(ident_path, want)
        return None

    with progress.using(tracker), open(log_path, "a") as log:
        print(f"--- study task, animal {k}, {time.strftime('%Y-%m-%d %H:%M:%S')}", file=log,
              flush=True)
        # 1. identification
        if not stage("identification", identification):
            tracker.finish("failed")
            result["wall_time"] = time.perf_counter() - t0
            return result
        tracker.phase("model checks")
        ident = read_json(ident_path)
        ident_sha, data_sha = file_sha256(ident_path), file_sha256(spec["data"])
        animals = load_animals(spec["data"])
        a = next(v for kk, v in animals.items() if str(kk) == str(k))
        truth = None
        if spec["truth"]:
            truth = truth_parameters(spec["data"], a.id)

        # 2. model checks (Fig. 2, truth RMSE): they record what they were made from
        made_from = dict(identification_sha256=ident_sha, **keys)
        old = None if fresh else read_json(checks_path)
        if old is not None and old.get("identification_sha256") == ident_sha and (
                all(old.get(n) == v for n, v in made_from.items())
                or ("animal_sha256" not in old and old.get("data_sha256") == data_sha)):
            stages["checks"] = dict(status="skipped", wall_time=0.0)
        else:
            def checks():
                d = model_checks(a, ident, truth)
                d.update(made_from, data_sha256=data_sha)
                write_json(checks_path, d)
            stage("checks", checks)

        # 3. energetics, with the identified parameters and (virtual data) with the truth
        tracker.phase("energetics")
        has_met = any(tr.kind == "metabolic" for tr in a.trials)
        if not has_met:
            stages["energetics"] = dict(status="no metabolic trials", wall_time=0.0)
        else:
            en_path = out / ENERGETICS_DIR / f"energetics_{a.id}.json"
            prov = (read_json(en_path) or {}).get("provenance", {})
            stage("energetics", lambda: skip_or_make(
                en_path, dict(parameters_sha256=ident_sha, **keys),
                prov.get("parameters_sha256") == ident_sha and prov.get("data_sha256") == data_sha,
                lambda: fit_energetics(spec["data"], a.id, str(ident_path),
                                       EnergeticsSettings(figures=True,
                                                          sim_method=spec["sim_method"]),
                                       out=out / ENERGETICS_DIR)))
            if truth is not None:
                tracker.phase("energetics with the truth parameters")
                en_path = out / ENERGETICS_TRUTH_DIR / f"energetics_{a.id}.json"
                prov = (read_json(en_path) or {}).get("provenance", {})
                stage("energetics_truth", lambda: skip_or_make(
                    en_path, keys, prov.get("data_sha256") == data_sha,
                    lambda: fit_energetics(spec["data"], a.id, None,
                                           EnergeticsSettings(sim_method=spec["sim_method"]),
                                           truth=True, out=out / ENERGETICS_TRUTH_DIR)))
        for e in errors:
            print(f"{e['stage']} failed ({e['kind']}): {e['message']}", file=log)
            if e.get("traceback"):
                print(e["traceback"], file=log)
    tracker.finish("failed" if errors else "done")
    result["wall_time"] = time.perf_counter() - t0
    return result


def progress_path(out, animal) -> Path:
    """The progress file of animal ``animal``'s task in the study directory ``out``."""
    return Path(out) / LOG_DIR / f"animal_{animal}.progress.json"


def guarded_task(spec: dict) -> dict:
    """:func:`animal_task` that also reports an unexpected exception instead of raising."""
    try:
        return animal_task(spec)
    except KeyboardInterrupt:
        return dict(animal=str(spec["animal"]), stages={}, interrupted=True,
                    errors=[dict(stage="task", kind="interrupted", message="interrupted")])
    except Exception as e:       # noqa: BLE001 — reported, not swallowed
        return dict(animal=str(spec["animal"]), stages={}, errors=[stage_error("task", e)])


# ---------------------------------------------------------------------------------------
# running the tasks
# ---------------------------------------------------------------------------------------
def run_on_dask(specs, address, on_done, say=None):
    """Run :func:`guarded_task` of every spec on the Dask scheduler at ``address``;
    ``on_done(result)`` as each finishes; ``say``: a line with the dashboard's address."""
    try:
        from dask.distributed import Client, as_completed   # (optional: the [distributed] extra)
    except ImportError:
        raise UserError("--scheduler needs dask.distributed: "
                        "pip install 'huxley_casadi[distributed]'") from None
    try:
        client = Client(address, timeout="30s")
    except (OSError, TimeoutError) as e:
        raise UserError(f"cannot connect to the Dask scheduler at {address!r}: {e}") from None
    if say is not None:
        say(f"Dask scheduler {address}: dashboard {client.dashboard_link}")
    try:
        futs = [client.submit(guarded_task, s, pure=False, key=f"study-animal-{s['animal']}-"
                              f"{hashlib.sha1(repr(sorted(s.items())).encode()).hexdigest()[:10]}")
                for s in specs]
        for fut in as_completed(futs):
            on_done(fut.result())
    finally:
        client.close()
