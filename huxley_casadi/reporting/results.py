"""The results of a study directory, read for the report.

:func:`load_results` reads what the study (:mod:`huxley_casadi.workflows.study`)
writes: ``study.json`` (the state: options, tasks, errors, timings),
``identification/animal_K.json``, ``checks/checks_K.json``,
``energetics/energetics_K.json``, ``energetics_truth/`` and ``crossval/crossval.json``,
and, from the data file's ``/provenance``, the truth of virtual animals. Results of an
animal whose identification did not succeed in this study are left out: they come from
other options or another run.

Nothing unreadable is dropped silently: an identification result of the study that cannot
be read (truncated, not JSON) is a :class:`UserError` naming the file, since every table
rests on it; any other unreadable file is left out and named in :attr:`Results.unreadable`,
which the report lists.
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
    unreadable: list = field(default_factory=list)         # "FILE: why", left out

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


def _read(path: Path, unreadable: list | None = None) -> dict | None:
    """The JSON object in ``path``; None when there is no such file, or when it cannot be
    read, which ``unreadable`` (if given) then records as ``"FILE: why"``."""
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as e:
        why = f"unreadable ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})"
    else:
        if isinstance(d, dict):
            return d
        why = f"not a JSON object (a {type(d).__name__})"
    if unreadable is not None:
        unreadable.append(f"{path}: {why}")
    return None


def _collect(directory: Path, pattern: str, prefix: str, want=None, unreadable=None,
             skip=frozenset()) -> dict:
    """``animal → result`` of the files ``pattern`` of ``directory`` (checkpoints aside)
    for the animals of ``want`` (None: every animal) but not of ``skip``; an unreadable
    one goes to ``unreadable``."""
    out = {}
    for p in sorted(directory.glob(pattern)):
        if p.name.endswith(".checkpoint.json"):
            continue
        named = p.stem[len(prefix):]
        if (want is not None and named not in want) or named in skip:
            continue               # (another run's animal, or one this study failed)
        d = _read(p, unreadable)
        if d is None:
            continue
        k = str(d.get("animal", named))
        if (want is None or k in want) and k not in skip:
            out[k] = d
    return out


def _identification_status(task: Mapping):
    return ((task.get("stages") or {}).get("identification") or {}).get("status")


def load_results(out) -> Results:
    """Read a study directory (:class:`UserError` when it holds no results at all)."""
    out = Path(out)
    if not out.is_dir():
        raise UserError(f"{out}: no such study directory")
    unreadable: list[str] = []
    state = _read(out / "study.json", unreadable) or {}
    want = set(map(str, state["animals"])) if state.get("animals") else None
    # results of an animal whose identification failed in this study are stale (made
    # with other options, or by another run): they are not reported
    failed = {str(k) for k, t in (state.get("tasks") or {}).items()
              if _identification_status(t) not in ("done", "skipped")}
    r = Results(out=out, state=state, unreadable=unreadable)
    bad_ident: list[str] = []
    r.identification = _collect(out / "identification", "animal_*.json", "animal_", want,
                                bad_ident, failed)
    if bad_ident:
        raise UserError(f"{bad_ident[0]}; the report needs this identification result: "
                        f"rerun the study (without --report-only) to redo it")
    r.checks = _collect(out / "checks", "checks_*.json", "checks_", want, unreadable, failed)
    r.energetics = _collect(out / "energetics", "energetics_*.json", "energetics_", want,
                            unreadable, failed)
    r.energetics_truth = _collect(out / "energetics_truth", "energetics_*.json", "energetics_",
                                  want, unreadable, failed)
    # keep only the per-animal result files (the collect step writes summaries too)
    r.energetics = {k: v for k, v in r.energetics.items() if "trials" in v and "c1" in v}
    r.energetics_truth = {k: v for k, v in r.energetics_truth.items()
                          if "trials" in v and "c1" in v}
    r.identification = {k: v for k, v in r.identification.items() if "static" in v}
    r.crossval = _read(out / "crossval" / "crossval.json", unreadable)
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
