"""Optimal experiment design for one identified animal: :func:`design_experiments`
(docs/design.md).

From an :class:`~huxley_casadi.workflows.results.IdentificationResult` (its parameters,
its force-noise σ and the Fisher information of its trials, docs/identification.md §3),
every candidate trial of :mod:`huxley_casadi.design.candidates` is simulated once with
exact sensitivities (:mod:`huxley_casadi.design.information`); the selection of k trials
by a criterion (:mod:`~huxley_casadi.design.criteria`, :mod:`~huxley_casadi.design.selection`)
is linear algebra on the summed information. The :class:`DesignResult` ranks the trials
with the predicted standard errors of the log-parameters after each, and writes them
(:meth:`DesignResult.save`): ``design_K.csv`` and ``design_K.md`` (the ranked table),
``design_K_candidates.csv`` (every candidate alone), ``design_K.json``,
``protocol_K.csv`` (the recommended trials as a protocol ``huxley-casadi lab --protocol``
simulates) and ``design_K.png`` (the figure).
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from .. import protocol
from ..design.candidates import Candidate, CandidateSettings, candidate_trials
from ..design.criteria import Criterion
from ..design.figure import design_figure
from ..design.information import NAMES, existing_information, information, standard_errors
from ..design.selection import METHODS, select
from ..errors import UserError
from ..grid import DEFAULT_DXI
from ..io import load_animals
from ..records import (Settings, atomic_write_text, jsonable, provenance, write_csv,
                       write_json)
from .identify import find_animal
from .results import IdentificationResult


@dataclass(frozen=True)
class DesignSettings(Settings):
    """The options of a design; every default is the command line's.

    Attributes
    ----------
    criterion : "D", "A", "target:NAME" or "weakest" (:mod:`huxley_casadi.design.criteria`).
    k : trials to recommend.
    method : "greedy" or "exchange" (:mod:`huxley_casadi.design.selection`).
    repeats : whether a candidate may be recommended more than once.
    workers : processes for the candidates' sensitivities.
    dxi : bond-length grid spacing [h] of the candidates' simulations.
    """

    WHAT = "design settings"

    criterion: str = "D"
    k: int = 3
    method: str = "exchange"
    repeats: bool = False
    workers: int = 2
    dxi: float = DEFAULT_DXI

    def validate(self) -> "DesignSettings":
        if not int(self.k) == self.k or self.k < 1:
            raise UserError(f"-k {self.k}: need a whole number of trials ≥ 1")
        if self.method not in METHODS:
            raise UserError(f"--method {self.method}: expected one of {', '.join(METHODS)}")
        if not self.workers >= 1:
            raise UserError(f"--workers {self.workers}: need at least 1")
        return self


@dataclass
class DesignResult:
    """A design: the recommended trials in rank order with the predicted standard errors
    of the log-parameters (≈ relative s.e.) before and after each (``se_path[r]``: after
    the first r trials, ``se_path[0]`` the existing data's alone), the criterion's value
    after each, and every candidate's information (``fims``, for re-use)."""

    animal: str
    names: tuple[str, ...]
    criterion: Criterion
    method: str
    sigma: float
    existing: np.ndarray
    se_reported: np.ndarray
    candidates: list[Candidate]
    fims: list[np.ndarray]
    statuses: list[str]
    chosen: list[int]
    loss_path: list[float]
    se_path: list[np.ndarray]
    l_mtc_opt: float
    pulse_width: float
    timing: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)

    @property
    def recommended(self) -> list[Candidate]:
        return [self.candidates[i] for i in self.chosen]

    @property
    def se_before(self) -> np.ndarray:
        return self.se_path[0]

    @property
    def se_after(self) -> np.ndarray:
        return self.se_path[-1]

    def se(self, name: str, after: bool = True) -> float:
        return float((self.se_after if after else self.se_before)[self.names.index(name)])

    def rows(self) -> list[list]:
        """The ranked table: rank 0 is the existing data, rank r adds the r-th trial."""
        out = [[0, "(existing trials)", "", "", "", self.criterion.loss(self.existing)]
               + list(self.se_path[0])]
        for r, (i, lv) in enumerate(zip(self.chosen, self.loss_path), 1):
            c = self.candidates[i]
            out.append([r, c.name, c.family, _condition(c), c.duration, lv]
                       + list(self.se_path[r]))
        return out

    def header(self) -> list[str]:
        return (["rank", "trial", "family", "condition", "duration [s]", "criterion"]
                + [f"se log {n}" for n in self.names])

    def candidate_rows(self) -> list[list]:
        """Every candidate added alone to the existing data: criterion and s.e., best first."""
        rows = []
        for c, M, st in zip(self.candidates, self.fims, self.statuses):
            tot = self.existing + M
            rows.append([c.name, c.family, _condition(c), c.duration, st,
                         self.criterion.loss(tot)] + list(standard_errors(tot)))
        return sorted(rows, key=lambda r: r[5])

    def to_markdown(self) -> str:
        lines = [f"# Experiment design for animal {self.animal}", "",
                 f"Criterion: {self.criterion.describe()} (`{self.criterion.spec}`), "
                 f"{self.method} selection of {len(self.chosen)} of {len(self.candidates)} "
                 f"candidates; force noise σ = {self.sigma * 1e3:.4g} mN. Standard errors "
                 "are of the log-parameters (≈ relative s.e.), predicted from the Fisher "
                 "information at the identified parameters (docs/design.md).", ""]
        head = ["rank", "trial", "duration [s]"] + [f"log {n}" for n in self.names]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for row in self.rows():
            dur = "" if row[4] == "" else f"{row[4]:.2f}"
            lines.append("| " + " | ".join([str(row[0]), row[1], dur]
                                            + [f"{v:.3g}" for v in row[6:]]) + " |")
        lines += ["", "The fit's own (sandwich) s.e. of the existing data: "
                      + ", ".join(f"log {n} {v:.3g}" for n, v in zip(self.names, self.se_reported))
                  + ".", "", "Recommended trials:", ""]
        for r, c in enumerate(self.recommended, 1):
            lines.append(f"{r}. `{c.name}` ({c.family}: {_condition(c)}; {c.duration:.2f} s)")
        if self.timing:
            lines += ["", "Run time: " + ", ".join(f"{k} {v:.1f} s" for k, v in
                                                    self.timing.items()) + "."]
        return "\n".join(lines) + "\n"

    def to_dict(self) -> dict:
        return jsonable(dict(
            animal=self.animal, names=list(self.names), criterion=self.criterion.spec,
            method=self.method, sigma=self.sigma, existing_fim=self.existing,
            se_reported=self.se_reported, recommended=[c.name for c in self.recommended],
            loss_path=self.loss_path, se_path=[list(s) for s in self.se_path],
            candidates=[dict(name=c.name, family=c.family, condition=c.condition,
                             duration=c.duration, status=st, fim=M)
                        for c, M, st in zip(self.candidates, self.fims, self.statuses)],
            timing=self.timing, provenance=self.provenance))

    def write_protocol(self, path) -> Path:
        """The recommended trials as a protocol CSV (:func:`protocol.write_protocol_csv`)."""
        protocol.write_protocol_csv(path, [c.trial for c in self.recommended], self.l_mtc_opt,
                                    self.pulse_width)
        return Path(path)

    def save(self, out, *, figure: bool = True) -> dict[str, Path]:
        """Write the files of the module docstring into the directory ``out``."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        stem = f"design_{self.animal}"
        files = dict(table=write_csv(out / f"{stem}.csv", self.header(), self.rows()))
        files["candidates"] = write_csv(
            out / f"{stem}_candidates.csv",
            ["trial", "family", "condition", "duration [s]", "status", "criterion alone"]
            + [f"se log {n}" for n in self.names], self.candidate_rows())
        files["markdown"] = atomic_write_text(out / f"{stem}.md", self.to_markdown())
        files["json"] = write_json(out / f"{stem}.json", self.to_dict())
        files["protocol"] = self.write_protocol(out / f"protocol_{self.animal}.csv")
        if figure:
            files["figure"] = design_figure(
                out / f"{stem}.png", self.names, self.se_before, self.se_after,
                [c.trial for c in self.recommended], self.l_mtc_opt, self.pulse_width,
                title=f"animal {self.animal}: {self.criterion.spec}, {len(self.chosen)} trials")
        return files


def _condition(c: Candidate) -> str:
    return ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}"
                     for k, v in c.condition.items())


def _as_result(fit) -> IdentificationResult:
    if isinstance(fit, IdentificationResult):
        return fit
    if isinstance(fit, (str, Path)):
        return IdentificationResult.load(fit)
    raise UserError(f"design_experiments: expected an IdentificationResult or its JSON file, "
                    f"got {type(fit).__name__}")


def design_experiments(fit, data=None, *, candidates: Sequence | None = None,
                       criterion: str = "D", k: int = 3, settings: DesignSettings | None = None,
                       candidate_settings: CandidateSettings | None = None, out=None,
                       figure: bool = True, progress: bool = True, stream=None,
                       fims: Sequence[np.ndarray] | None = None) -> DesignResult:
    """Recommend ``k`` trials that tighten an identified animal's parameters most.

    Parameters
    ----------
    fit : the animal's :class:`IdentificationResult` (or its ``animal_K.json``): the
        parameters the candidates are simulated with, σ and the existing trials' FIM.
    data : the animal's recording (HDF5); when given, the animal must be in it.
    candidates : :class:`~huxley_casadi.design.candidates.Candidate` objects, or candidate
        names to keep of ``candidate_settings``' grid (default: all of it).
    criterion, k : the design criterion and the number of trials (override ``settings``).
    out : a directory to write the result files into (:meth:`DesignResult.save`).
    fims : the candidates' FIMs when already computed (same order): no simulation.
    """
    t0 = time.perf_counter()
    s = (settings or DesignSettings()).replace(criterion=criterion, k=int(k)).validate()
    res = _as_result(fit)
    if data is not None:
        find_animal(load_animals(data), res.animal, data)
    P = res.parameters
    M0, sigma = existing_information(res.fim, NAMES)
    crit = Criterion.parse(s.criterion, NAMES, M0)
    if candidates is None or all(isinstance(c, str) for c in candidates):
        cands = candidate_trials(P, candidate_settings, names=candidates)
    else:
        cands = list(candidates)
    if not cands:
        raise UserError("design: no candidate trials")
    if not s.repeats and s.k > len(cands):
        raise UserError(f"-k {s.k}: only {len(cands)} candidates")
    t1 = time.perf_counter()
    if fims is None:
        infos = information([c.trial for c in cands], P, sigma, NAMES, dxi=s.dxi,
                            workers=s.workers, progress=progress, stream=stream)
        fims = [i.fim for i in infos]
        statuses = [i.status for i in infos]
        cpu = sum(i.cpu_time for i in infos)
    else:
        fims, statuses, cpu = list(fims), ["given"] * len(fims), 0.0
    failed = [c.name for c, st in zip(cands, statuses) if st.startswith("failed")]
    if progress and failed:
        print(f"[design] {len(failed)} candidate(s) failed to simulate and are left out: "
              + ", ".join(failed), file=stream or sys.stderr, flush=True)
    t2 = time.perf_counter()
    sel = select(M0, fims, s.k, crit.loss, s.method, repeats=s.repeats)
    se_path = [standard_errors(M0)]
    M = M0.copy()
    for i in sel.chosen:
        M = M + fims[i]
        se_path.append(standard_errors(M))
    t3 = time.perf_counter()
    reported = np.array([res.fim["se_log"][list(res.fim["names"]).index(n)] for n in NAMES])
    result = DesignResult(
        animal=res.animal, names=NAMES, criterion=crit, method=s.method, sigma=sigma,
        existing=M0, se_reported=reported, candidates=cands, fims=list(fims),
        statuses=statuses, chosen=sel.chosen, loss_path=sel.path, se_path=se_path,
        l_mtc_opt=P.l_mtc_opt, pulse_width=P.pulse_width,
        timing=dict(candidates=t1 - t0, sensitivities=t2 - t1, sensitivities_cpu=cpu,
                    selection=t3 - t2))
    result.provenance = provenance(dict(settings=s.to_dict(), data=None if data is None
                                        else str(data), n_candidates=len(cands),
                                        failed=failed),
                                   wall_time=time.perf_counter() - t0)
    if out is not None:
        result.save(out, figure=figure)
    return result
