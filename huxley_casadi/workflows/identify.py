"""Identify one animal of a recording: :func:`identify` (docs/model.md §8 steps 1–2).

The procedure is :func:`huxley_casadi.problems.procedure.identify_animal` with the
options of an :class:`~huxley_casadi.problems.settings.IdentifySettings`; this module
loads the animal (with ``settings.command_lengths``, the trials a protocol CSV names on
its command lengths: :func:`command_length_trials`), compiles the steps the fits will
load, keeps the checkpoint, records the provenance and writes the result files:

* ``animal_K.json`` (keys ``animal, static, dynamic, rmse_rel, static_rmse, starts, fim,
  parameters, rounds, stage1, stage2, joint, provenance``);
* ``animal_K_static.csv`` and ``animal_K_dynamic.csv`` (rows like the article's Tables 2
  and 3), ``animal_K_starts.csv`` (every start: fit, status, iterations, cost);
* ``animal_K.checkpoint.json``, so that the same call resumes.

Progress: ``progress`` prints lines (the stages' starts and iterations, the summary) to
``stream``; the progress display (:mod:`huxley_casadi.progress`, silent unless a
:class:`~huxley_casadi.progress.Console` is open) hears of the animal, its planned stages
(:func:`~huxley_casadi.problems.procedure.planned_stages`), the compilation, every fit, start
and iteration.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from .. import progress as progress_display
from .. import protocol
from ..errors import UserError
from ..estimation import Checkpoint
from ..io import Animal, load_animals
from ..parameters import DYNAMIC, STATIC, UNITS
from ..problems.procedure import AnimalFit, compile_steps, identify_animal, planned_stages
from ..problems.settings import IdentifySettings
from ..records import provenance, write_csv, write_json
from .results import IdentificationResult


def find_animal(animals: dict, key, path) -> Animal:
    """The animal ``key`` of a loaded recording (ids compared as text)."""
    for k, a in animals.items():
        if str(k) == str(key):
            return a
    raise UserError(f"{path}: no animal {key!r} (animals: {', '.join(map(str, animals))})")


def command_length_trials(animal: Animal, path) -> tuple[list, dict]:
    """The animal's trials with the lengths of those the protocol CSV ``path`` names
    replaced by their command (:func:`huxley_casadi.protocol.with_command_lengths`: one
    least-squares offset, the recorded samples, force and pulses), and the record that the
    provenance keeps. A mismatch is a one-line :class:`UserError` naming the file, the
    animal, the trial and the field."""
    try:
        return protocol.with_command_lengths(animal.trials, path, animal=animal.id)
    except ValueError as e:
        raise UserError(str(e)) from None


def identify(data, animal, settings: IdentifySettings | None = None, *, out=None,
             fresh: bool = False, progress: bool = True, stream=None) -> IdentificationResult:
    """Identify animal ``animal`` of the HDF5 recording ``data`` (docs/data_format.md).

    ``settings`` default to the command line's (``IdentifySettings()``); with
    ``settings.command_lengths`` the trials that protocol CSV names are fitted on its
    command lengths (:func:`command_length_trials`). With ``out`` (a
    directory) the result files of the module docstring are written there and a rerun
    resumes from the checkpoint (``fresh``: start again); without it nothing is written.
    ``progress``: progress lines to ``stream`` (default stderr) and the summary; the
    progress bars are a :class:`~huxley_casadi.progress.Console`'s (``with
    hc.progress.Console(): ...``; see the module docstring), which stand for the lines
    when they would share stderr (the summary stays). Bad input raises
    :class:`~huxley_casadi.errors.UserError`; a fit whose every start failed raises
    :class:`~huxley_casadi.errors.SolverFailure`.
    """
    t0 = time.perf_counter()
    s = (settings or IdentifySettings()).validate()
    a = find_animal(load_animals(data), animal, data)
    trials, lengths = a.trials, None
    if s.command_lengths is not None:
        trials, lengths = command_length_trials(a, s.command_lengths)
    stem = f"animal_{a.id}"
    ck_path = None
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        ck_path = out / f"{stem}.checkpoint.json"
        if fresh and ck_path.exists():
            ck_path.unlink()
    display = progress_display.current()
    display.plan(f"animal {a.id}", planned_stages(s))
    lines = progress and not (display.shows and stream is None)
    try:
        if s.scheduler is None:
            # on a cold cache, every step the fits will load, compiled side by side first
            # (the fits' processes would compile them one after another, or wait for them)
            def say(msg):
                if lines:
                    display.write(f"[animal {a.id}] {msg}", stream or sys.stderr)

            display.phase("loading (on a cold cache: compiling) the collocation steps")
            compile_steps(s, progress=say)
        res = identify_animal(trials, a.fibre_length_rest, s, animal=a.id,
                              checkpoint=Checkpoint(ck_path), progress=lines, stream=stream)
    except BaseException as e:
        display.finish("interrupted" if isinstance(e, KeyboardInterrupt) else "failed")
        raise
    display.complete()          # (the stages with iterations; what follows has none)
    display.phase("fitted: writing the results")
    d = res.to_dict()
    d["provenance"] = _provenance(data, a.id, s, res, time.perf_counter() - t0, ck_path,
                                  lengths)
    result = IdentificationResult(d)
    if out is not None:
        write_files(result, res, out)
    if progress:
        display.write(summary(d), stream or sys.stderr)
    return result


def _provenance(data, animal_id, s: IdentifySettings, res: AnimalFit, wall_time: float,
                ck_path, lengths: dict | None = None) -> dict:
    options = dict(data=str(data), animal=str(animal_id), starts=s.starts,
                   static_starts=s.static_starts, workers=s.workers, scheduler=s.scheduler,
                   max_rounds=s.max_rounds, static_rtol=s.static_rtol,
                   free_F_max=res.options["free_F_max"], joint=res.options["joint"],
                   joint_dxi=res.options.get("joint_dxi"), ipopt=s.ipopt,
                   samples_per_step=s.samples_per_step)
    options.update({k: res.options[k] for k in ("refine_solver", "joint_single_pass")
                    if k in res.options})
    options.update(start_method="sobol (scrambled)", simulation_method="collocation")
    if lengths is not None:         # (only then: the recorded lengths are the default)
        options["command_lengths"] = lengths
    return provenance(options, seeds=dict(static=s.seed, dynamic=s.seed + 1),
                      wall_time=wall_time, checkpoint=None if ck_path is None else str(ck_path),
                      settings=s.to_dict(),
                      units={**{n: UNITS[n] for n in STATIC + DYNAMIC}, "rmse_rel": "% of F_max"})


def write_files(result: IdentificationResult, res: AnimalFit, out) -> None:
    """``animal_K.json`` and the three CSV tables of the module docstring, in ``out``."""
    out = Path(out)
    stem = f"animal_{result.animal}"
    write_json(out / f"{stem}.json", result.data)
    P = res.params
    write_csv(out / f"{stem}_static.csv",
              ["animal"] + [f"{n} [{UNITS[n]}]" for n in STATIC] + ["RMSE [% F_max]"],
              [[result.animal] + [getattr(P, n) for n in STATIC] + [res.static_rmse_fmax]])
    write_csv(out / f"{stem}_dynamic.csv",
              ["animal"] + [f"{n} [{UNITS[n]}]" for n in DYNAMIC] + ["RMSE_rel [%]"],
              [[result.animal] + [getattr(P, n) for n in DYNAMIC] + [res.rmse_rel]])
    rows = [[fr.label, s.index + 1, s.status, "failed" if s.failed else
             ("flagged" if s.flagged else "ok"), s.iterations, s.cost, s.rmse, s.n_eval,
             s.wall_time] for fr in res.fits for s in fr.starts]
    write_csv(out / f"{stem}_starts.csv",
              ["fit", "start", "ipopt_status", "state", "iterations", "cost", "rmse",
               "evaluations", "wall_time [s]"], rows)


def summary(d: dict) -> str:
    """A few lines on an identification result (its dict)."""
    lines = [f"animal {d['animal']}: RMSE_rel {d['rmse_rel']:.3f} % (dynamic), static RMSE "
             f"{d['static_rmse']:.3f} % F_max, {d['provenance']['wall_time']:.0f} s"]
    lines.append("  static:  " + ", ".join(f"{k} = {v:.5g}" for k, v in d["static"].items()))
    lines.append("  dynamic: " + ", ".join(f"{k} = {v:.4g}" for k, v in d["dynamic"].items()))
    nf = sum(s["failed"] for s in d["starts"])

    def rmse(s):
        return s["rmse_rel"] if s["rmse_rel"] is not None else float("nan")

    lines.append(f"  dynamic starts: {len(d['starts'])}, failed {nf}: " + "; ".join(
        f"{s['index'] + 1}: {s['status']} ({s['iterations']} it, RMSE {rmse(s):.3f} %)"
        for s in d["starts"]))
    cl = (d.get("provenance") or {}).get("options", {}).get("command_lengths")
    if cl:
        lines.append(f"  command lengths: {len(cl['trials'])} trial(s) of {cl['file']} "
                     f"(offset {cl['offset'] * 1e3:.4f} mm)")
    for w in (d.get("fim") or {}).get("weak_directions", []):
        lines.append(f"  weak direction: {w['combination']} (s.e. {w['se']:.3g})")
    return "\n".join(lines)
