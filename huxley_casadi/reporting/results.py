"""The results of a study directory, read for the report.

:func:`load_results` reads what the study (:mod:`huxley_casadi.workflows.study`)
writes: ``study.json`` (the state: options, tasks, errors, timings),
``identification/animal_K.json``, ``checks/checks_K.json``,
``energetics/energetics_K.json``, ``energetics_truth/`` and ``crossval/crossval.json``,
and, from the data file's ``/provenance``, the truth of virtual animals. Results of an
animal whose identification did not succeed in this study are left out: they come from
other options or another run.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

from ..errors import UserError
from ..io import read_provenance
from .formatting import animal_key


@dataclass
class Results:
    """Everything a study directory holds (dicts as read from the JSON files)."""

    out: Path
    state: dict = field(default_factory=dict)
    identification: dict = field(default_factory=dict)     # animal → animal_K.json
    checks: dict = field(default_factory=dict)             # animal → checks_K.json
    energetics: dict = field(default_factory=dict)         # animal → energetics_K.json
    energetics_truth: dict = field(default_factory=dict)
    crossval: dict | None = None
    truth: dict = field(default_factory=dict)              # animal → truth parameters
    data_provenance: dict = field(default_factory=dict)

    @property
    def animals(self) -> list[str]:
        names = set(self.identification) | set(self.energetics)
        names |= set(self.state.get("animals", []))
        return sorted(names, key=animal_key)

    @property
    def virtual(self) -> bool:
        return bool(self.truth)

    def ordered(self, per_animal: Mapping[str, dict]) -> list[tuple[str, dict]]:
        """``(animal, result)`` of the animals ``per_animal`` holds (e.g.
        ``self.identification``), in animal order."""
        return [(a, per_animal[a]) for a in self.animals if a in per_animal]


def _read(path: Path) -> dict | None:
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) else None


def _collect(directory: Path, pattern: str, prefix: str, want=None) -> dict:
    out = {}
    for p in sorted(directory.glob(pattern)):
        if p.name.endswith(".checkpoint.json"):
            continue
        d = _read(p)
        if d is None:
            continue
        k = str(d.get("animal", p.stem[len(prefix):]))
        if want is None or k in want:
            out[k] = d
    return out


def _identification_status(task: Mapping):
    return ((task.get("stages") or {}).get("identification") or {}).get("status")


def load_results(out) -> Results:
    """Read a study directory (:class:`UserError` when it holds no results at all)."""
    out = Path(out)
    if not out.is_dir():
        raise UserError(f"{out}: no such study directory")
    state = _read(out / "study.json") or {}
    want = set(state["animals"]) if state.get("animals") else None
    r = Results(out=out, state=state)
    r.identification = _collect(out / "identification", "animal_*.json", "animal_", want)
    r.checks = _collect(out / "checks", "checks_*.json", "checks_", want)
    r.energetics = _collect(out / "energetics", "energetics_*.json", "energetics_", want)
    r.energetics_truth = _collect(out / "energetics_truth", "energetics_*.json", "energetics_",
                                  want)
    # keep only the per-animal result files (the collect step writes summaries too)
    r.energetics = {k: v for k, v in r.energetics.items() if "trials" in v and "c1" in v}
    r.energetics_truth = {k: v for k, v in r.energetics_truth.items()
                          if "trials" in v and "c1" in v}
    r.identification = {k: v for k, v in r.identification.items() if "static" in v}
    # results of an animal whose identification failed in this study are stale (made
    # with other options, or by another run): they are not reported
    failed = {str(k) for k, t in (state.get("tasks") or {}).items()
              if _identification_status(t) not in ("done", "skipped")}
    for d in (r.identification, r.checks, r.energetics, r.energetics_truth):
        for k in failed:
            d.pop(k, None)
    r.crossval = _read(out / "crossval" / "crossval.json")
    if r.crossval and not set(map(str, r.crossval.get("animals", []))) <= set(r.identification):
        r.crossval = None
    data = state.get("work_data") or state.get("data")
    if data and Path(data).exists():
        try:
            r.data_provenance = read_provenance(data)
        except OSError:
            r.data_provenance = {}
        r.truth = {str(k): v for k, v in (r.data_provenance.get("truth") or {}).items()
                   if isinstance(v, Mapping)}
    if not (r.identification or r.energetics or state):
        raise UserError(f"{out}: no study results (identification/animal_K.json) to report")
    return r
