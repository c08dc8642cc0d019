"""Import a lab's own recordings from CSV into the HDF5 format (docs/data_format.md).

Layout: **one CSV file per trial** with a header row naming the columns ``t, l_mtc, force,
stim`` (any order; further columns are ignored with a warning; lines starting with ``#``
are comments), and **one JSON manifest per animal**::

    {
      "animal": {"id": 3, "mass": 1.05, "fibre_length_rest": 6.0, "temperature": 32,
                 "notes": "left soleus"},
      "units": {"time": "ms", "length": "mm", "force": "mN", "mass": "mg"},
      "stim_threshold": 2.5,
      "trials": [
        {"file": "fl_-1.00mm.csv", "kind": "force_length", "offset": -1.0},
        {"file": "met_con.csv", "name": "met_0.25mm_2Hz_con", "kind": "metabolic",
         "amplitude": 0.25, "frequency": 2, "phase": "con", "n_pulses": 5,
         "pulse_rate": 100, "p_met": 21.3, "r_F": 0.71, "blebbistatin": false, "repeat": 0}
      ]
    }

``units`` declares, per dimension, the unit of every quantity of that dimension in the
manifest and in the CSV files: time (``t``, ``movement_start``, ``train_duration``: s, ms),
length (``l_mtc``, ``fibre_length_rest``, ``amplitude``, ``offset``: m, mm, µm), force
(N, mN), mass (kg, g, mg). Undeclared dimensions are SI. Frequencies are in Hz and
``p_met`` in W kg⁻¹ (= mW g⁻¹). Everything is converted to SI on import.

Pulse times are the rising edges of the sampled ``stim`` channel: the time of each sample
at or above the threshold whose predecessor is below it (a channel already high at the
first sample counts as a pulse there). The threshold is ``stim_threshold`` (in the
channel's own units) or, by default, midway between the channel's minimum and maximum in
that trial; a flat channel has no pulses. Resolution: one sample period.

The import collects every problem (CSV, manifest, and the checks of
:func:`huxley_casadi.io.check_file`) into one :class:`~huxley_casadi.io.Report`, and
writes the HDF5 file (atomically, never over an existing one without ``force``) only
when there is no error.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Iterable

import numpy as np

from .io import (Animal, DataError, RawAnimal, RawTrial, Report, TRIAL_ATTRS, animal_id,
                 check_animal, to_animal, write_animals)
from .trial import Trial

COLUMNS = ("t", "l_mtc", "force", "stim")
#: dimension → accepted unit → factor to SI
UNITS: dict[str, dict[str, float]] = {
    "time": {"s": 1.0, "ms": 1e-3},
    "length": {"m": 1.0, "mm": 1e-3, "µm": 1e-6, "um": 1e-6},
    "force": {"N": 1.0, "mN": 1e-3},
    "mass": {"kg": 1.0, "g": 1e-3, "mg": 1e-6},
}
#: which dimension each converted quantity has
DIMENSION = {"t": "time", "movement_start": "time", "train_duration": "time",
             "l_mtc": "length", "fibre_length_rest": "length", "amplitude": "length",
             "offset": "length", "force": "force", "mass": "mass"}
ANIMAL_KEYS = ("id", "mass", "fibre_length_rest", "temperature", "notes")
TRIAL_KEYS = ("file", "name", "kind", "blebbistatin", "phase") + tuple(TRIAL_ATTRS)


def detect_pulses(t: np.ndarray, stim: np.ndarray, threshold: float | None = None) -> np.ndarray:
    """Pulse start times [s] from the rising edges of a sampled stimulus channel.

    ``threshold`` defaults to midway between the channel's minimum and maximum; a channel
    whose range is below 1e-9 of its magnitude (flat) has no pulses.
    """
    stim = np.asarray(stim, dtype=float)
    lo, hi = float(stim.min()), float(stim.max())
    if threshold is None:
        if hi - lo <= 1e-9 * max(1.0, abs(hi)):
            return np.zeros(0)
        threshold = 0.5 * (lo + hi)
    high = stim >= threshold
    rising = high & ~np.concatenate([[False], high[:-1]])
    return np.asarray(t, dtype=float)[rising]


def _read_csv(path: Path, report: Report, animal: str, name: str):
    """Columns of a trial CSV as float arrays, or None after reporting the problem."""
    err = lambda fld, msg: report.error(path, animal, name, fld, msg)  # noqa: E731
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        err("file", "CSV file not found")
        return None
    except (OSError, UnicodeDecodeError) as e:
        err("file", f"CSV file cannot be read ({e})")
        return None
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines())
             if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        err("file", "CSV file is empty")
        return None
    try:
        header = [h.strip() for h in next(csv.reader([lines[0][1]]))]
    except csv.Error as e:
        err("file", f"CSV header cannot be parsed ({e})")
        return None
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        hint = (" (semicolon-separated: a decimal-comma export? use ',' between fields and "
                "'.' for decimals)" if ";" in lines[0][1] else "")
        err(missing[0], f"column(s) {', '.join(missing)} missing from the header "
                        f"(found: {_shorten(', '.join(header))}; expected "
                        f"{', '.join(COLUMNS)}){hint}")
        return None
    extra = [h for h in header if h not in COLUMNS]
    if extra:
        report.warning(path, animal, name, extra[0], f"column(s) {', '.join(extra)} ignored")
    idx = [header.index(c) for c in COLUMNS]
    try:
        return _rows(lines, header, idx, err)
    except csv.Error as e:
        err("file", f"CSV file cannot be parsed ({e})")
        return None


def _rows(lines, header, idx, err):
    rows = []
    for lineno, row in zip((n for n, _ in lines[1:]), csv.reader(ln for _, ln in lines[1:])):
        if len(row) != len(header):
            hint = " (decimal comma?)" if len(row) > len(header) else ""
            err("file", f"line {lineno}: {len(row)} fields, the header has {len(header)}{hint}")
            return None
        vals = []
        for c, j in zip(COLUMNS, idx):
            try:
                vals.append(float(row[j]))
            except ValueError:
                err(c, f"line {lineno}: {_shorten(row[j].strip())!r} is not a number"
                       f"{_number_hint(row[j])}")
                return None
        rows.append(vals)
    if not rows:
        err("file", "CSV file has a header but no data rows")
        return None
    arr = np.array(rows, dtype=float)
    return {c: arr[:, k] for k, c in enumerate(COLUMNS)}


def _shorten(text: str, n: int = 60) -> str:
    return text if len(text) <= n else text[:n - 1] + "…"


def _number_hint(cell: str) -> str:
    """Why a cell that is not a number might be so, for the message."""
    cell = cell.strip()
    if "," in cell:
        try:
            float(cell.replace(",", "."))
            return " (decimal comma? use '.' for decimals)"
        except ValueError:
            pass
    try:
        complex(cell)
        return " (a complex number: a recording is real)"
    except ValueError:
        return ""


def _units(manifest: dict, path: Path, report: Report, animal: str) -> dict[str, float] | None:
    declared = manifest.get("units", {})
    if not isinstance(declared, dict):
        report.error(path, animal, None, "units", "'units' must be an object "
                                                  "{dimension: unit}")
        return None
    factors = {d: 1.0 for d in UNITS}
    ok = True
    for dim, unit in declared.items():
        if dim not in UNITS:
            report.error(path, animal, None, "units", f"unknown dimension {dim!r} (expected "
                                                      f"{', '.join(UNITS)})")
            ok = False
        elif not isinstance(unit, str):
            report.error(path, animal, None, "units", f"the unit for {dim} must be a string, "
                                                      f"not {type(unit).__name__}")
            ok = False
        elif unit not in UNITS[dim]:
            report.error(path, animal, None, "units", f"unit {unit!r} for {dim} is not accepted "
                                                      f"(accepted: {', '.join(UNITS[dim])})")
            ok = False
        else:
            factors[dim] = UNITS[dim][unit]
    return factors if ok else None


def _convert(key: str, value, factors: dict[str, float]):
    dim = DIMENSION.get(key)
    if dim is None or isinstance(value, bool) or not isinstance(value, (int, float)):
        return value
    return float(value) * factors[dim]


def _outside(csv_path: Path, folder: Path) -> bool:
    """Whether ``csv_path`` (symbolic links followed) lies outside ``folder``."""
    try:
        csv_path.resolve().relative_to(folder.resolve())
        return False
    except ValueError:
        return True


def read_manifest(path, report: Report, *, allow_outside: bool = False) -> RawAnimal | None:
    """Parse one manifest and its CSV files into a (converted, unchecked) RawAnimal.

    A CSV path that leaves the manifest's folder (``..``, an absolute path, a symbolic
    link) is refused unless ``allow_outside``: a manifest from elsewhere does not get to
    read, and echo in messages, any file the user can read.
    """
    path = Path(path)
    report.files.append(str(path))
    try:
        manifest = json.loads(path.read_text(encoding="utf-8-sig"))
    except FileNotFoundError:
        report.error(path, None, None, None, "manifest not found")
        return None
    except IsADirectoryError:
        report.error(path, None, None, None, "manifest is a directory, not a file")
        return None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        report.error(path, None, None, None, f"manifest is not valid JSON ({e})")
        return None
    if not isinstance(manifest, dict):
        report.error(path, None, None, None, "manifest must be a JSON object")
        return None
    info = manifest.get("animal", {})
    if not isinstance(info, dict):
        report.error(path, None, None, "animal", "'animal' must be an object")
        return None
    key = str(info.get("id", path.stem))
    factors = _units(manifest, path, report, key)
    if factors is None:
        return None
    for k in info:
        if k not in ANIMAL_KEYS:
            report.warning(path, key, None, k, f"unknown animal key {k!r} ignored")
    attrs = {k: _convert(k, info[k], factors) for k in ANIMAL_KEYS if k in info}
    attr_units = {"mass": "kg", "fibre_length_rest": "m", "temperature": "degC"}
    raw = RawAnimal(key=key, source=str(path), attrs=attrs, attr_units=attr_units)
    threshold = manifest.get("stim_threshold")
    if threshold is not None and (isinstance(threshold, bool)
                                  or not isinstance(threshold, (int, float))):
        report.error(path, key, None, "stim_threshold", f"{threshold!r} is not a number")
        return raw
    entries = manifest.get("trials")
    if not isinstance(entries, list) or not entries:
        report.error(path, key, None, "trials", "'trials' must be a non-empty list")
        return raw
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or "file" not in e:
            report.error(path, key, f"#{i}", "file", "a trial entry must be an object with 'file'")
            continue
        csv_path = (path.parent / str(e["file"]))
        name = str(e.get("name", Path(str(e["file"])).stem))
        for k in e:
            if k not in TRIAL_KEYS:
                report.warning(path, key, name, k, f"unknown trial key {k!r} stored as given")
                if not isinstance(e[k], (str, int, float)):
                    report.error(path, key, name, k, f"{k} is {type(e[k]).__name__}: only "
                                                     f"numbers, strings and booleans are stored")
        if not allow_outside and _outside(csv_path, path.parent):
            report.error(path, key, name, "file", f"CSV file {str(e['file'])!r} lies outside "
                                                  f"the manifest's folder (refused; allow it "
                                                  f"explicitly with allow_outside / "
                                                  f"--allow-outside)")
            cols = None
        else:
            cols = _read_csv(csv_path, report, key, name)
        tattrs = {k: _convert(k, v, factors) for k, v in e.items() if k not in ("file", "name")}
        rt = RawTrial(name=name, source=str(csv_path), attrs=tattrs,
                      attr_units={k: TRIAL_ATTRS[k] for k in tattrs if k in TRIAL_ATTRS})
        if cols is not None:
            t = cols["t"] * factors["time"]
            rt.data = {"t": t, "l_mtc": cols["l_mtc"] * factors["length"],
                       "force": cols["force"] * factors["force"],
                       "pulse_times": detect_pulses(t, cols["stim"], threshold)}
            rt.units = {"t": "s", "l_mtc": "m", "force": "N", "pulse_times": "s"}
        else:
            rt.unreadable = True
        raw.trials.append(rt)
    return raw


def read_manifests(paths: Iterable, *, allow_outside: bool = False
                   ) -> tuple[list[RawAnimal], Report]:
    """Parse and check every manifest; the report holds every problem found
    (``allow_outside``: see :func:`read_manifest`)."""
    report = Report()
    raws = []
    for p in paths:
        raw = read_manifest(p, report, allow_outside=allow_outside)
        if raw is None:
            continue
        check_animal(raw, report)
        raws.append(raw)
    ids = [str(animal_id(r)) for r in raws]
    for i in sorted({i for i in ids if ids.count(i) > 1}):
        report.error(", ".join(r.source for r, j in zip(raws, ids) if j == i), i, None, "id",
                     "the same animal id in several manifests")
    return raws, report


def import_csv(manifests: Iterable, out, *, force: bool = False,
               allow_outside: bool = False) -> Report:
    """Import CSV recordings (one manifest per animal) into the HDF5 file ``out``.

    Returns the report (warnings only). Raises :class:`~huxley_casadi.io.DataError`
    (with ``.report``) listing every error, in which case nothing is written.
    ``allow_outside`` lets a manifest name CSV files outside its own folder.
    """
    out = Path(out)
    if out.exists() and not force:
        raise DataError(f"{out}: file exists; use --force (force=True) to overwrite it")
    raws, report = read_manifests(list(manifests), allow_outside=allow_outside)
    report.raise_for_errors()
    animals = [to_animal(r) for r in raws]
    report.extend(write_animals(out, animals, force=force))
    return report


# ---------------------------------------------------------------------------------------
# export (the inverse: useful for tests, examples and exchanging data)
# ---------------------------------------------------------------------------------------
def export_csv(animal: Animal, directory, *, units: dict[str, str] | None = None,
               pulse_width: float = 4e-3, stim_high: float = 5.0) -> Path:
    """Write ``animal`` as a manifest plus one CSV per trial into ``directory``.

    ``units`` (dimension → unit, see :data:`UNITS`) selects the units written; the
    stimulus channel is 0 or ``stim_high`` with blocks of ``pulse_width`` starting at the
    first sample at or after each pulse. Returns the manifest path.
    """
    units = dict(units or {})
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    factors = {dim: UNITS[dim][units.get(dim, next(iter(UNITS[dim])))] for dim in UNITS}
    inv = lambda key, v: v / factors[DIMENSION[key]] if key in DIMENSION else v  # noqa: E731
    entries = []
    for tr in animal.trials:
        fname = f"{tr.name}.csv"
        stim = _stim_channel(tr, pulse_width) * stim_high
        cols = np.column_stack([tr.t / factors["time"], tr.l_mtc / factors["length"],
                                tr.force / factors["force"], stim])
        with open(d / fname, "w", encoding="utf-8", newline="") as fh:
            fh.write(f"# animal {animal.id}, trial {tr.name}, kind {tr.kind}\n")
            fh.write(",".join(COLUMNS) + "\n")
            np.savetxt(fh, cols, delimiter=",", fmt="%.17g")
        entry = {"file": fname, "name": tr.name, "kind": tr.kind,
                 "blebbistatin": bool(tr.blebbistatin)}
        entry.update({k: inv(k, _plain(v)) for k, v in tr.meta.items()})
        entries.append(entry)
    info = {"id": animal.id, "mass": inv("mass", animal.mass),
            "fibre_length_rest": inv("fibre_length_rest", animal.fibre_length_rest),
            "notes": animal.notes}
    if animal.temperature is not None:
        info["temperature"] = animal.temperature
    manifest = {"animal": info, "units": {k: v for k, v in units.items()},
                "stim_threshold": 0.5 * stim_high, "trials": entries}
    mpath = d / f"animal_{animal.id}.json"
    mpath.write_text(json.dumps(manifest, indent=1), encoding="utf-8")
    return mpath


def _plain(v):
    if isinstance(v, np.generic):
        return v.item()
    return v


def _stim_channel(tr: Trial, pulse_width: float) -> np.ndarray:
    s = np.zeros(tr.t.size)
    for p in tr.pulse_times:
        i = int(np.searchsorted(tr.t, p - 1e-9 * max(1.0, abs(p)), side="left"))
        j = int(np.searchsorted(tr.t, tr.t[min(i, tr.t.size - 1)] + pulse_width - 1e-12))
        s[i:max(j, i + 1)] = 1.0
    return s
