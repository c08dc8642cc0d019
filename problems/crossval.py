"""Cross-validation of the dynamic fits (docs/model.md §8; the article's Table 4).

Each animal's dynamic trials (sinusoid, force–frequency, ramp) are simulated with every
animal's dynamic parameters; the morphology — the static parameters, and F_max in the
Eqn 14 normalisation — stays the target animal's. Entry ``[i, j]`` of the matrix is the
RMSE_rel [%] of animal ``i``'s data predicted with animal ``j``'s dynamic parameters; the
diagonal is each animal's own fit. ::

    fits = load_fits("results/identification")         # animal → Parameters
    cv = crossval_matrix(trials_by_animal, fits, workers=2)
    write(cv, "results/crossval")                      # CSV and JSON
"""
from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from huxley_casadi.cost import Eqn14Residual
from huxley_casadi.errors import UserError
from huxley_casadi.estimation import fresh_simulator
from huxley_casadi.parameters import DYNAMIC, Parameters
from huxley_casadi.processes import run_in_processes
from huxley_casadi.records import jsonable, provenance, write_csv, write_json
from huxley_casadi.simulation import SimulationError
from huxley_casadi.trial import Trial

from .dynamic import dynamic_trials


@dataclass
class CrossValidation:
    """The matrix (rows: data of animal i; columns: dynamic parameters of animal j)."""

    animals: list
    matrix: np.ndarray
    failures: list[str] = field(default_factory=list)
    #: the simulations' warnings (e.g. bridges at the bond-length grid's edge), each naming
    #: the data's animal and the parameters' animal
    warnings: list[str] = field(default_factory=list)
    wall_time: float = 0.0

    @property
    def off_diagonal(self) -> np.ndarray:
        m = self.matrix
        return m[~np.eye(len(m), dtype=bool)]

    @property
    def mean(self) -> float:
        v = self.off_diagonal
        return float(np.nanmean(v)) if v.size else math.nan

    @property
    def sd(self) -> float:
        v = self.off_diagonal
        return float(np.nanstd(v, ddof=1)) if v.size > 1 else math.nan

    def to_dict(self) -> dict:
        return jsonable(dict(animals=[str(a) for a in self.animals], matrix=self.matrix,
                             rows="data of animal", columns="dynamic parameters of animal",
                             off_diagonal_mean=self.mean, off_diagonal_sd=self.sd,
                             diagonal=np.diag(self.matrix), failures=self.failures,
                             warnings=self.warnings,
                             wall_time=self.wall_time, unit="% of the target animal's F_max"))


def load_fits(directory) -> dict:
    """animal id (str) → :class:`Parameters` from the ``animal_*.json`` files of ``directory``."""
    d = Path(directory)
    files = sorted(d.glob("animal_*.json"))
    files = [f for f in files if not f.name.endswith(".checkpoint.json")]
    if not files:
        raise UserError(f"{d}: no animal_*.json identification results")
    out = {}
    for f in files:
        try:
            res = json.loads(f.read_text())
            out[str(res["animal"])] = Parameters.from_dict(res["parameters"])
        except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise UserError(f"{f}: not an identification result ({e})") from None
    return out


def _row(target, trials: Sequence[Trial], own: Parameters, sources: list, dyn: list[dict]):
    """RMSE_rel of one animal's data with each source's dynamic parameters, in the order
    of ``sources``, with the failures and the simulations' warnings, each naming the pair
    (a warning names only its trial; in a worker process it would go to stderr unnamed).
    The row's simulators are new (estimation.fresh_simulator), so it does not depend
    on what the process ran before, nor on whether the rows run in one process or
    several; within the row they refine as its entries need."""
    dyn_trials = dynamic_trials(trials, f"animal {target}")
    sims = [fresh_simulator(tr, "collocation", own.pulse_width) for tr in dyn_trials]
    res = Eqn14Residual([tr.t for tr in dyn_trials], [tr.force for tr in dyn_trials], own.F_max)
    row, fails, warns = [], [], []
    for src, values in zip(sources, dyn):
        P = own.replace(**values)
        pair = f"data of animal {target}, parameters of animal {src}"
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", RuntimeWarning)
                row.append(res.rmse([sim.run(P).force for sim in sims]))
            warns += [f"{pair}: {w.message}" for w in caught]
        except SimulationError as e:
            row.append(math.nan)
            fails.append(f"{pair}: {e}")
    return row, fails, warns


def crossval_matrix(trials: Mapping, fits: Mapping, *, workers: int = 1) -> CrossValidation:
    """The cross-validation matrix.

    Parameters
    ----------
    trials : animal id → its trials (only the dynamic ones are used).
    fits : animal id → its identified :class:`Parameters` (same keys, compared as str).
    workers : processes (one row per task; ``processes.run_in_processes``, so Ctrl-C
        stops them at once).
    """
    t0 = time.perf_counter()
    tr = {str(k): v for k, v in trials.items()}
    fp = {str(k): v for k, v in fits.items()}
    animals = [a for a in fp if a in tr]
    missing = sorted(set(fp) ^ set(tr))
    if len(animals) < 2:
        raise UserError(f"cross-validation needs at least 2 animals with data and a fit "
                        f"(have {', '.join(animals) or 'none'}; unmatched: {', '.join(missing)})")
    dyn = [{n: getattr(fp[a], n) for n in DYNAMIC} for a in animals]
    jobs = [(i, (a, tr[a], fp[a], animals, dyn)) for i, a in enumerate(animals)]
    done: dict[int, tuple] = {}          # row index → (row, failures, warnings)
    run_in_processes(_row_task, jobs, workers, lambda r: done.__setitem__(*r))
    rows = [done[i] for i in range(len(animals))]
    return CrossValidation(animals=animals, matrix=np.array([r[0] for r in rows]),
                           failures=[f for r in rows for f in r[1]],
                           warnings=[w for r in rows for w in r[2]],
                           wall_time=time.perf_counter() - t0)


def _row_task(index, job):
    return index, _row(*job)


def write(cv: CrossValidation, out, options: dict | None = None,
          figure: Callable | None = None) -> dict[str, Path]:
    """``crossval.csv`` (the matrix, Table 4 layout), ``crossval.json`` and, with
    ``figure`` (``figure(cv.to_dict(), path)``, e.g. the report's
    ``reporting.figures.figure_crossval``), the heatmap ``crossval.png``."""
    out = Path(out)
    rows = [[a] + list(cv.matrix[i]) for i, a in enumerate(cv.animals)]
    paths = {
        "csv": write_csv(out / "crossval.csv", ["data \\ parameters"] + cv.animals, rows),
        "json": write_json(out / "crossval.json",
                           {**cv.to_dict(), "provenance": provenance(options or {})}),
    }
    if figure is not None:
        paths["figure"] = figure(cv.to_dict(), out / "crossval.png")
    return paths
