"""One animal's task of the study, in a worker process or on a Dask worker.

:func:`animal_task` runs the identification, the model checks and the energetics of one
animal (docs/model.md §8; the stages of :mod:`huxley_casadi.workflows.study`), skipping
a stage whose result exists and was made from the same data with the same settings, and
reports each stage's status instead of raising.
"""
from __future__ import annotations

import hashlib
import json
import time
import traceback
from pathlib import Path

from ..errors import SolverFailure, UserError
from ..io import load_animals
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
def identification_done(path: Path, data, settings: IdentifySettings) -> bool:
    """Whether ``animal_K.json`` exists and was made from the same data with the same
    settings (as the identification applied and recorded them)."""
    try:
        d = json.loads(path.read_text())
        o = d["provenance"]["options"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    s, a = settings, settings.applied()
    want = dict(data=str(data), starts=s.starts, static_starts=s.static_starts,
                max_rounds=s.max_rounds)
    if any(o.get(k) != v for k, v in want.items()):
        return False
    if d["provenance"].get("seeds", {}).get("static") != s.seed:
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
            errors.append(stage_error(name, e))
            return False

    with open(log_path, "a") as log:
        print(f"--- study task, animal {k}, {time.strftime('%Y-%m-%d %H:%M:%S')}", file=log,
              flush=True)
        # 1. identification
        if not spec["fresh"] and identification_done(ident_path, spec["data"], settings):
            stages["identification"] = dict(status="skipped", wall_time=0.0)
        elif not stage("identification", lambda: identify(
                spec["data"], k, settings, out=out / IDENT_DIR, fresh=spec["fresh"],
                progress=True, stream=log)):
            result["wall_time"] = time.perf_counter() - t0
            return result
        ident = read_json(ident_path)
        ident_sha, data_sha = file_sha256(ident_path), file_sha256(spec["data"])
        animals = load_animals(spec["data"])
        a = next(v for kk, v in animals.items() if str(kk) == str(k))
        truth = None
        if spec["truth"]:
            truth = truth_parameters(spec["data"], a.id)

        # 2. model checks (Fig. 2, truth RMSE)
        old = None if spec["fresh"] else read_json(checks_path)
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
            old = None if spec["fresh"] else read_json(en_path)
            prov = (old or {}).get("provenance", {})
            if prov.get("parameters_sha256") == ident_sha and prov.get("data_sha256") == data_sha:
                stages["energetics"] = dict(status="skipped", wall_time=0.0)
            else:
                stage("energetics", lambda: fit_energetics(
                    spec["data"], a.id, str(ident_path),
                    EnergeticsSettings(figures=True, sim_method=spec["sim_method"]),
                    out=out / ENERGETICS_DIR))
            if truth is not None:
                en_path = out / ENERGETICS_TRUTH_DIR / f"energetics_{a.id}.json"
                old = None if spec["fresh"] else read_json(en_path)
                if old is not None and old.get("provenance", {}).get("data_sha256") == data_sha:
                    stages["energetics_truth"] = dict(status="skipped", wall_time=0.0)
                else:
                    stage("energetics_truth", lambda: fit_energetics(
                        spec["data"], a.id, None,
                        EnergeticsSettings(sim_method=spec["sim_method"]), truth=True,
                        out=out / ENERGETICS_TRUTH_DIR))
        for e in errors:
            print(f"{e['stage']} failed ({e['kind']}): {e['message']}", file=log)
            if e.get("traceback"):
                print(e["traceback"], file=log)
    result["wall_time"] = time.perf_counter() - t0
    return result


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
def run_on_dask(specs, address, on_done):
    try:
        from dask.distributed import Client, as_completed   # (optional: the [distributed] extra)
    except ImportError:
        raise UserError("--scheduler needs dask.distributed: "
                        "pip install 'huxley_casadi[distributed]'") from None
    try:
        client = Client(address, timeout="30s")
    except (OSError, TimeoutError) as e:
        raise UserError(f"cannot connect to the Dask scheduler at {address!r}: {e}") from None
    try:
        futs = [client.submit(guarded_task, s, pure=False, key=f"study-animal-{s['animal']}-"
                              f"{hashlib.sha1(repr(sorted(s.items())).encode()).hexdigest()[:10]}")
                for s in specs]
        for fut in as_completed(futs):
            on_done(fut.result())
    finally:
        client.close()
