"""The HDF5 recording format: writing, the checker, and checked loading.

The layout is documented in ``docs/data_format.md``. In short::

    /                                   format, format_version, created_by
    /animals/<id>/                      id, mass [kg], fibre_length_rest [m],
                                        temperature [°C], notes, units (JSON)
    /animals/<id>/trials/<name>/        kind, blebbistatin, condition attributes,
                                        units (JSON: unit of each attribute)
        t [s], l_mtc [m], force [N], pulse_times [s]      each with a ``units`` attribute
    /provenance/                        (virtual-lab files) seed, versions, truth parameters

:func:`check_file` collects *every* problem of a file into a :class:`Report` (errors and
warnings, each naming file, animal, trial and field) instead of stopping at the first;
:func:`load_animals` runs it and returns :class:`Animal` objects holding
:class:`~huxley_casadi.Trial` objects, or raises :class:`DataError` listing the errors.
:func:`write_animals` writes atomically (temporary file + ``os.replace``), checks what it
wrote before it renames it, and never overwrites an existing file unless ``force=True``.
The checks themselves work on a neutral in-memory form (:class:`RawTrial`,
:class:`RawAnimal`) so that the CSV import (:mod:`huxley_casadi.csv_import`) reports the
same problems in the same words.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

import numpy as np

from .errors import UserError
from .trial import KINDS, L_MAX, L_MIN, Trial


def file_sha256(path) -> str:
    """The SHA-256 of a file's bytes (hex): what provenance records of the data a result
    was made from, and what decides whether a stored result still applies."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


FORMAT_NAME = "huxley_casadi recording"
#: version of the layout written by this module; files of a newer version are refused
FORMAT_VERSION = 1

#: datasets of a trial and their SI units
DATASETS: dict[str, str] = {"t": "s", "l_mtc": "m", "force": "N", "pulse_times": "s"}
#: animal attributes with units (``id`` and ``notes`` have none)
ANIMAL_ATTRS: dict[str, str] = {"mass": "kg", "fibre_length_rest": "m", "temperature": "degC"}
#: trial attributes with units; other attributes are stored as given, without a unit
TRIAL_ATTRS: dict[str, str] = {
    "amplitude": "m", "frequency": "Hz", "pulse_rate": "Hz", "n_pulses": "1", "offset": "m",
    "movement_start": "s", "train_duration": "s", "p_met": "W/kg", "r_F": "1", "repeat": "1",
}
PHASES = ("con", "ecc")
#: accepted spellings of each SI unit
SI_ALIASES: dict[str, set[str]] = {
    "s": {"s"}, "m": {"m"}, "N": {"N"}, "kg": {"kg"}, "Hz": {"Hz", "1/s", "s-1", "s^-1"},
    "W/kg": {"W/kg", "W kg-1", "W kg^-1", "W·kg⁻¹", "W kg⁻¹"}, "1": {"1", "", "-"},
    "degC": {"degC", "°C", "C", "celsius"},
}
#: known non-SI units and the factor to SI, for the hint in a message
NON_SI: dict[str, tuple[str, float]] = {
    "ms": ("s", 1e-3), "us": ("s", 1e-6), "µs": ("s", 1e-6), "min": ("s", 60.0),
    "mm": ("m", 1e-3), "cm": ("m", 1e-2), "um": ("m", 1e-6), "µm": ("m", 1e-6),
    "mN": ("N", 1e-3), "uN": ("N", 1e-6), "µN": ("N", 1e-6), "kN": ("N", 1e3),
    "g": ("kg", 1e-3), "mg": ("kg", 1e-6), "K": ("degC", float("nan")),
    "mW/g": ("W/kg", 1.0), "mW/kg": ("W/kg", 1e-3), "kHz": ("Hz", 1e3),
}

#: sampling intervals above this cannot be SI seconds of a 2-kHz-like recording [s]
DT_MAX = 0.02
#: relative deviation of a sampling interval from the median that counts as irregular
DT_IRREGULAR = 0.01
#: specific tension [Pa] and density [kg m⁻³] for the force estimate from the mass
SPECIFIC_TENSION, DENSITY = 150e3, 1060.0
#: |force| above this multiple of the estimated F_max cannot be SI newtons
FORCE_FACTOR_MAX = 20.0
#: plausible ranges of the animal metadata in SI
MASS_RANGE = (1e-8, 0.1)           # kg
FIBRE_RANGE = (1e-4, 0.5)          # m
TEMPERATURE_RANGE = (0.0, 50.0)    # °C


class DataError(UserError):
    """A recording with errors (the message lists every error, one per line).

    ``report`` is the full :class:`Report` (warnings included) when there is one.
    """

    def __init__(self, message: str, report: "Report | None" = None):
        super().__init__(message)
        self.report = report


# ---------------------------------------------------------------------------------------
# the report
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Problem:
    """One problem: severity ("error" or "warning"), where it is, and what is wrong."""

    severity: str
    file: str
    animal: str | None
    trial: str | None
    field: str | None
    message: str

    def where(self) -> str:
        parts = [self.file]
        if self.animal is not None:
            parts.append(f"animal {self.animal}")
        if self.trial is not None:
            parts.append(f"trial {self.trial!r}")
        if self.field is not None:
            parts.append(f"field {self.field!r}")
        return ": ".join(parts)

    def __str__(self) -> str:
        return f"{self.severity}: {self.where()}: {self.message}"


@dataclass
class Report:
    """Every problem found in one or more files; ``ok`` when there is no error."""

    problems: list[Problem] = field(default_factory=list)
    files: list[str] = field(default_factory=list)

    def add(self, severity: str, file, animal, trial, fld, message: str) -> None:
        self.problems.append(Problem(severity, str(file), None if animal is None else str(animal),
                                     trial, fld, message))

    def error(self, file, animal, trial, fld, message: str) -> None:
        self.add("error", file, animal, trial, fld, message)

    def warning(self, file, animal, trial, fld, message: str) -> None:
        self.add("warning", file, animal, trial, fld, message)

    def extend(self, other: "Report") -> None:
        self.problems.extend(other.problems)
        self.files.extend(f for f in other.files if f not in self.files)

    @property
    def errors(self) -> list[Problem]:
        return [p for p in self.problems if p.severity == "error"]

    @property
    def warnings(self) -> list[Problem]:
        return [p for p in self.problems if p.severity == "warning"]

    @property
    def ok(self) -> bool:
        return not self.errors

    def find(self, trial: str | None = None, fld: str | None = None,
             severity: str | None = None) -> list[Problem]:
        """Problems matching the given trial, field and severity (None: any)."""
        return [p for p in self.problems
                if (trial is None or p.trial == trial) and (fld is None or p.field == fld)
                and (severity is None or p.severity == severity)]

    def summary(self) -> str:
        files = ", ".join(self.files) or "(no file)"
        return f"{files}: {len(self.errors)} error(s), {len(self.warnings)} warning(s)"

    def __str__(self) -> str:
        return "\n".join([str(p) for p in self.errors] + [str(p) for p in self.warnings]
                         + [self.summary()])

    def raise_for_errors(self) -> None:
        """Raise :class:`DataError` listing every error (one line each) if there is one."""
        if self.errors:
            lines = [str(p) for p in self.errors]
            raise DataError("\n".join(lines) if len(lines) == 1 else
                            f"{len(lines)} errors:\n" + "\n".join(lines), report=self)


# ---------------------------------------------------------------------------------------
# animals (the in-memory, validated form)
# ---------------------------------------------------------------------------------------
@dataclass
class Animal:
    """One animal (fibre bundle): metadata in SI and its trials.

    Parameters
    ----------
    id : int or str, the animal's identifier (the HDF5 group name is ``str(id)``).
    mass : bundle mass [kg].
    fibre_length_rest : fibre length at rest [m] (bounds l_CE,opt in the static fit).
    temperature : bath temperature [°C], or None when not recorded.
    notes : free text.
    trials : the recordings, in protocol order.
    """

    id: int | str
    mass: float
    fibre_length_rest: float
    temperature: float | None = None
    notes: str = ""
    trials: list[Trial] = field(default_factory=list)

    def __post_init__(self):
        where = f"animal {self.id}"
        for name, (lo, hi) in (("mass", MASS_RANGE), ("fibre_length_rest", FIBRE_RANGE)):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{where}: {name} = {v!r} {ANIMAL_ATTRS[name]} is not plausible "
                                 f"(expected {lo:g} … {hi:g} {ANIMAL_ATTRS[name]})")
            setattr(self, name, v)
        names = [tr.name for tr in self.trials]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"{where}: duplicate trial name(s) {', '.join(dup)}")

    def trial(self, name: str) -> Trial:
        """The trial called ``name`` (a :class:`DataError` listing the names otherwise)."""
        for tr in self.trials:
            if tr.name == name:
                return tr
        raise DataError(f"animal {self.id}: no trial {name!r} (trials: "
                        f"{', '.join(tr.name for tr in self.trials)})")

    def of_kind(self, kind: str) -> list[Trial]:
        return [tr for tr in self.trials if tr.kind == kind]

    @property
    def trial_names(self) -> list[str]:
        return [tr.name for tr in self.trials]


# ---------------------------------------------------------------------------------------
# the neutral form that the checks work on
# ---------------------------------------------------------------------------------------
@dataclass
class RawTrial:
    """A trial as found in a file, before any check: arrays may be missing or malformed.

    ``data`` maps dataset name → array (absent: missing); ``units`` maps dataset name →
    its ``units`` attribute (None: missing); ``attrs`` are the trial attributes and
    ``attr_units`` the units declared for them (None: the ``units`` attribute is missing).
    ``source`` is the file named in messages. ``unreadable`` marks a trial whose source
    could not be read at all (already reported): it counts for its kind but is not checked.
    """

    name: str
    source: str
    attrs: dict[str, Any] = field(default_factory=dict)
    attr_units: dict[str, str] | None = None
    data: dict[str, np.ndarray] = field(default_factory=dict)
    units: dict[str, str | None] = field(default_factory=dict)
    unreadable: bool = False


@dataclass
class RawAnimal:
    """An animal as found in a file (see :class:`RawTrial`)."""

    key: str
    source: str
    attrs: dict[str, Any] = field(default_factory=dict)
    attr_units: dict[str, str] | None = None
    trials: list[RawTrial] = field(default_factory=list)


DEFAULT_MISSING = "'units' attribute missing"


def _unit_problem(unit: str | None, expected: str, missing: str | None = None) -> str | None:
    """None when ``unit`` spells ``expected``; else the message to report.

    ``missing`` is the message when no unit is given (default: a missing dataset
    ``units`` attribute).
    """
    if unit is None:
        return f"{missing or DEFAULT_MISSING} (expected {expected!r})"
    u = str(unit).strip()
    if u in SI_ALIASES[expected]:
        return None
    if u in NON_SI and NON_SI[u][0] == expected:
        factor = NON_SI[u][1]
        hint = (f"multiply by {factor:g}" if math.isfinite(factor) else "convert")
        return (f"units {u!r} are not SI (expected {expected!r}: {hint}; or declare the unit "
                f"in a CSV manifest and use `huxley-casadi import`)")
    return f"units {u!r} are not the expected {expected!r}"


def _isnum(v) -> bool:
    return (isinstance(v, (int, float, np.integer, np.floating))
            and not isinstance(v, (bool, np.bool_)))


def estimated_f_max(mass: float, fibre_length: float) -> float:
    """F_max estimated from mass and fibre length (specific tension 150 kN m⁻²) [N]."""
    return SPECIFIC_TENSION * mass / (DENSITY * fibre_length)


def check_animal(raw: RawAnimal, report: Report) -> None:
    """Append every problem of one animal (metadata and trials) to ``report``."""
    src, a = raw.source, raw.key
    units = raw.attr_units
    if units is None:
        report.error(src, a, None, "units", "animal attribute 'units' (JSON: unit of each "
                                            "metadata attribute) is missing")
        units = {}
    meta_ok: dict[str, float] = {}
    for name, (lo, hi) in (("mass", MASS_RANGE), ("fibre_length_rest", FIBRE_RANGE),
                           ("temperature", TEMPERATURE_RANGE)):
        exp = ANIMAL_ATTRS[name]
        if name not in raw.attrs:
            sev = report.warning if name == "temperature" else report.error
            sev(src, a, None, name, f"metadata {name} [{exp}] is missing")
            continue
        v = raw.attrs[name]
        if not _isnum(v) or not math.isfinite(float(v)):
            report.error(src, a, None, name, f"{name} = {v!r} is not a finite number")
            continue
        if raw.attr_units is not None:
            msg = _unit_problem(units.get(name), exp, f"no unit declared for {name}")
            if msg:
                report.error(src, a, None, name, msg)
                continue
        v = float(v)
        if not lo <= v <= hi:
            hint = {"mass": "mg passed as kg?", "fibre_length_rest": "mm passed as m?",
                    "temperature": "kelvin passed as °C?"}[name]
            report.error(src, a, None, name, f"{name} = {v:g} {exp} is not plausible "
                                             f"(expected {lo:g} … {hi:g} {exp}; {hint})")
            continue
        meta_ok[name] = v
    if "id" not in raw.attrs:
        report.warning(src, a, None, "id", "attribute 'id' missing; the group name is used")
    f_est = None
    if "mass" in meta_ok and "fibre_length_rest" in meta_ok:
        f_est = estimated_f_max(meta_ok["mass"], meta_ok["fibre_length_rest"])
    names = [tr.name for tr in raw.trials]
    for n in sorted({n for n in names if names.count(n) > 1}):
        report.error(src, a, n, None, "duplicate trial name")
    if not raw.trials:
        report.error(src, a, None, "trials", "the animal has no trials")
        return
    kinds = []
    for tr in raw.trials:
        kinds.append(tr.attrs.get("kind"))
        if not tr.unreadable:
            check_trial(tr, a, report, f_est=f_est,
                        fibre_length=meta_ok.get("fibre_length_rest"))
    if "force_length" not in kinds:
        report.error(src, a, None, "kind", "no force_length trials: the static fit "
                                           "(MODEL.md §8.1) needs them")
    if "force_frequency" not in kinds and "sinusoid" not in kinds:
        report.warning(src, a, None, "kind", "no force_frequency or sinusoid trials: the "
                                             "dynamic fit (MODEL.md §8.2) is not possible")


def check_trial(raw: RawTrial, animal: str, report: Report, *, f_est: float | None = None,
                fibre_length: float | None = None) -> None:
    """Append every problem of one trial to ``report`` (see :func:`check_file`)."""
    src, a, n = raw.source, animal, raw.name
    n_err0 = len(report.errors)
    err = lambda fld, msg: report.error(src, a, n, fld, msg)     # noqa: E731
    warn = lambda fld, msg: report.warning(src, a, n, fld, msg)  # noqa: E731

    # -- kind and flags ---------------------------------------------------------------
    kind = raw.attrs.get("kind")
    if kind is None:
        err("kind", "attribute 'kind' is missing")
    elif kind not in KINDS:
        err("kind", f"unknown kind {kind!r} (expected one of {', '.join(KINDS)})")
    elif kind == "unknown":
        warn("kind", "kind 'unknown': no fit uses this trial")
    bleb = raw.attrs.get("blebbistatin", None)
    if bleb is not None and not isinstance(bleb, (bool, np.bool_)):
        err("blebbistatin", f"blebbistatin = {bleb!r} must be a boolean")

    # -- datasets: presence, shape, numbers, units ------------------------------------
    arrays: dict[str, np.ndarray] = {}
    for name, unit in DATASETS.items():
        if name not in raw.data:
            err(name, f"dataset {name!r} is missing")
            continue
        v = raw.data[name]
        try:
            v = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            err(name, f"dataset {name!r} is not numeric")
            continue
        if v.ndim != 1:
            err(name, f"wrong shape {v.shape}: expected a 1-D array")
            continue
        bad = ~np.isfinite(v)
        if np.any(bad):
            i = int(np.argmax(bad))
            err(name, f"{int(bad.sum())} NaN/inf value(s), first at sample {i}")
            continue
        msg = _unit_problem(raw.units.get(name), unit)
        if msg:
            err(name, msg)
            continue
        arrays[name] = v
    t = arrays.get("t")
    if t is not None:
        if t.size < 4:
            err("t", f"wrong shape {t.shape}: at least 4 samples are needed")
            t = None
    for name in ("l_mtc", "force"):
        v = arrays.get(name)
        if v is not None and t is not None and v.shape != t.shape:
            err(name, f"wrong shape {v.shape}: t has shape {t.shape}")
            arrays.pop(name)

    # -- time ------------------------------------------------------------------------
    if t is not None:
        d = np.diff(t)
        if np.any(d <= 0):
            i = int(np.argmax(d <= 0))
            err("t", f"time is not strictly increasing (sample {i + 1}: {float(t[i + 1])!r} s "
                     f"after {float(t[i])!r} s)")
        else:
            dt = float(np.median(d))
            if dt > DT_MAX:
                err("t", f"sampling interval {dt:g} s is not plausible SI seconds (ms passed "
                         f"as s?; expected ≤ {DT_MAX:g} s)")
            dev = np.abs(d - dt) / dt
            if np.any(dev > DT_IRREGULAR):
                i = int(np.argmax(dev))
                warn("t", f"irregular sampling: interval {d[i]:.6g} s at sample {i + 1} vs "
                          f"median {dt:.6g} s ({int((dev > DT_IRREGULAR).sum())} irregular "
                          f"interval(s); dropped samples?)")

    # -- plausibility of lengths and forces -----------------------------------------------
    l = arrays.get("l_mtc")
    if l is not None:
        if l.min() < L_MIN or l.max() > L_MAX:
            err("l_mtc", f"l_mtc spans [{l.min():.4g}, {l.max():.4g}] m: not plausible SI metres "
                         f"(expected within [{L_MIN:g}, {L_MAX:g}] m; mm passed as m?)")
        elif fibre_length is not None and not 0.5 * fibre_length <= l.mean() <= 10 * fibre_length:
            warn("l_mtc", f"mean l_mtc {l.mean():.4g} m is far from the fibre length at rest "
                          f"{fibre_length:.4g} m")
    F = arrays.get("force")
    if F is not None:
        fmax = float(np.max(np.abs(F))) if F.size else 0.0
        if f_est is not None and fmax > FORCE_FACTOR_MAX * f_est:
            err("force", f"|force| reaches {fmax:.4g} N, {fmax / f_est:.3g} × the F_max estimated "
                         f"from mass and fibre length ({f_est:.3g} N): not plausible SI newtons "
                         f"(mN passed as N?)")
        elif f_est is None and fmax > 1e3:
            err("force", f"|force| reaches {fmax:.4g} N: not plausible SI newtons "
                         f"(mN passed as N?)")

    # -- pulses ------------------------------------------------------------------------
    pt = arrays.get("pulse_times")
    if pt is not None:
        if np.any(np.diff(pt) < 0):
            err("pulse_times", "pulse times are not sorted")
        if t is not None and pt.size and (pt.min() < t[0] or pt.max() > t[-1]):
            out = int(((pt < t[0]) | (pt > t[-1])).sum())
            err("pulse_times", f"{out} pulse(s) outside the trial: pulses span "
                               f"[{pt.min():.6g}, {pt.max():.6g}] s, the trial "
                               f"[{t[0]:.6g}, {t[-1]:.6g}] s")
        if pt.size == 0 and kind in ("force_length", "force_frequency", "sinusoid", "metabolic"):
            warn("pulse_times", f"no stimulus pulses in a {kind} trial")

    # -- condition attributes ----------------------------------------------------------------
    aunits = raw.attr_units
    declared = [k for k in TRIAL_ATTRS if k in raw.attrs]
    if aunits is None and declared:
        err("units", f"trial attribute 'units' (JSON) is missing; it must declare the units of "
                     f"{', '.join(declared)}")
        aunits = None
    for k in declared:
        v = raw.attrs[k]
        if not _isnum(v) or not math.isfinite(float(v)):
            err(k, f"{k} = {v!r} is not a finite number")
            continue
        if aunits is not None:
            msg = _unit_problem(aunits.get(k), TRIAL_ATTRS[k], f"no unit declared for {k}")
            if msg:
                err(k, msg)
    phase = raw.attrs.get("phase")
    if phase is not None and phase not in PHASES:
        err("phase", f"phase {phase!r} must be 'con' or 'ecc'")
    amp = raw.attrs.get("amplitude")
    l_ok = l is not None and L_MIN <= l.min() and l.max() <= L_MAX
    if _isnum(amp) and l_ok:
        amp = abs(float(amp))
        ref = fibre_length if fibre_length is not None else float(np.mean(l))
        half = 0.5 * float(l.max() - l.min())
        if amp > 0.5 * ref:
            err("amplitude", f"amplitude {amp:.4g} m is not plausible for a muscle of "
                             f"{ref:.4g} m (mm passed as m?)")
        elif kind in ("sinusoid", "metabolic") and not 0.8 * half <= amp <= 1.25 * half:
            warn("amplitude", f"amplitude {amp:.4g} m does not match the recorded length "
                              f"change (half range {half:.4g} m)")
    if kind in ("sinusoid", "metabolic"):
        for k in ("amplitude", "frequency", "phase"):
            if k not in raw.attrs:
                (err if (kind == "metabolic" and k == "frequency") else warn)(
                    k, f"condition attribute {k!r} is missing"
                       + (" (needed for the first cycle, MODEL.md §7)" if k == "frequency"
                          else ""))
    f = raw.attrs.get("frequency")
    if _isnum(f) and not 0 < float(f) <= 1e3:
        err("frequency", f"movement frequency {float(f):g} Hz is not plausible")

    # -- metabolic trials ----------------------------------------------------------------------
    if kind == "metabolic":
        if "p_met" not in raw.attrs:
            err("p_met", "metabolic trial without its measured mean metabolic power p_met [W/kg]")
        elif _isnum(raw.attrs["p_met"]) and not -10 <= float(raw.attrs["p_met"]) <= 1e3:
            warn("p_met", f"p_met = {float(raw.attrs['p_met']):g} W/kg is outside "
                          f"-10 … 1000 W/kg")
        if "r_F" not in raw.attrs:
            err("r_F", "metabolic trial without its force-decline ratio r_F (MODEL.md §7)")
        elif _isnum(raw.attrs["r_F"]) and not 0 < float(raw.attrs["r_F"]) <= 1.5:
            warn("r_F", f"r_F = {float(raw.attrs['r_F']):g} is outside (0, 1.5]")
        if bleb is None:
            warn("blebbistatin", "metabolic trial without a blebbistatin flag; False assumed")

    # -- whatever else the Trial itself refuses ----------------------------------------------
    if len(report.errors) == n_err0:
        try:
            to_trial(raw)
        except ValueError as e:
            err(None, str(e))


def to_trial(raw: RawTrial, smooth_length: bool = False) -> Trial:
    """Build the :class:`Trial` of a checked :class:`RawTrial`."""
    meta = {k: v for k, v in raw.attrs.items() if k not in ("kind", "blebbistatin")}
    return Trial(t=np.asarray(raw.data["t"], float), l_mtc=np.asarray(raw.data["l_mtc"], float),
                 pulse_times=np.asarray(raw.data["pulse_times"], float),
                 force=np.asarray(raw.data["force"], float), name=raw.name,
                 kind=str(raw.attrs.get("kind", "unknown")), meta=meta,
                 blebbistatin=bool(raw.attrs.get("blebbistatin", False)),
                 smooth_length=smooth_length)


def _animal_id(raw: RawAnimal) -> int | str:
    v = raw.attrs.get("id", raw.key)
    if isinstance(v, (np.integer, int)) and not isinstance(v, bool):
        return int(v)
    v = str(v)
    return int(v) if v.isdigit() else v


def to_animal(raw: RawAnimal, smooth_length: bool = False) -> Animal:
    """Build the :class:`Animal` of a checked :class:`RawAnimal`."""
    temp = raw.attrs.get("temperature")
    return Animal(id=_animal_id(raw), mass=float(raw.attrs["mass"]),
                  fibre_length_rest=float(raw.attrs["fibre_length_rest"]),
                  temperature=None if temp is None else float(temp),
                  notes=str(raw.attrs.get("notes", "")),
                  trials=[to_trial(tr, smooth_length) for tr in raw.trials])


# ---------------------------------------------------------------------------------------
# HDF5 reading
# ---------------------------------------------------------------------------------------
def _py(v):
    """An HDF5 attribute value as a plain Python value."""
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray) and v.ndim == 0:
        return v.item()
    return v


def _units_json(attrs, src, report, animal, trial) -> dict[str, str] | None:
    if "units" not in attrs:
        return None
    try:
        d = json.loads(_py(attrs["units"]))
        if not isinstance(d, dict):
            raise ValueError
        return {str(k): str(v) for k, v in d.items()}
    except (TypeError, ValueError):
        report.error(src, animal, trial, "units", "attribute 'units' is not a JSON object "
                                                  "mapping attribute names to units")
        return {}


def _read_raw(f, src: str, report: Report) -> list[RawAnimal]:
    import h5py

    fmt = _py(f.attrs.get("format"))
    ver = _py(f.attrs.get("format_version"))
    if fmt != FORMAT_NAME:
        report.error(src, None, None, "format", f"not a {FORMAT_NAME} file (attribute 'format' "
                                                f"is {fmt!r})")
    if ver is None:
        report.error(src, None, None, "format_version", "attribute 'format_version' is missing")
    elif not isinstance(ver, int) or ver > FORMAT_VERSION or ver < 1:
        report.error(src, None, None, "format_version",
                     f"format version {ver!r} is not supported (this package reads ≤ "
                     f"{FORMAT_VERSION})")
    if "animals" not in f or not isinstance(f["animals"], h5py.Group):
        report.error(src, None, None, "animals", "group /animals is missing")
        return []
    out = []
    for key, g in f["animals"].items():
        if not isinstance(g, h5py.Group):
            report.error(src, key, None, None, "not a group")
            continue
        attrs = {k: _py(v) for k, v in g.attrs.items() if k != "units"}
        ra = RawAnimal(key=key, source=src, attrs=attrs,
                       attr_units=_units_json(g.attrs, src, report, key, None))
        tg = g.get("trials")
        if isinstance(tg, h5py.Group):
            for name, tgrp in tg.items():
                if not isinstance(tgrp, h5py.Group):
                    report.error(src, key, name, None, "not a group")
                    continue
                rt = RawTrial(name=name, source=src,
                              attrs={k: _py(v) for k, v in tgrp.attrs.items() if k != "units"},
                              attr_units=_units_json(tgrp.attrs, src, report, key, name))
                for dname, ds in tgrp.items():
                    if not isinstance(ds, h5py.Dataset):
                        continue
                    rt.data[dname] = ds[()]
                    u = ds.attrs.get("units")
                    rt.units[dname] = None if u is None else str(_py(u))
                ra.trials.append(rt)
        out.append(ra)
    if not out:
        report.error(src, None, None, "animals", "the file holds no animals")
    return out


def _open_raw(path, report: Report, name: str | None = None) -> list[RawAnimal]:
    import h5py

    src = name or str(path)
    report.files.append(src)
    try:
        with h5py.File(path, "r") as f:
            return _read_raw(f, src, report)
    except FileNotFoundError:
        report.error(src, None, None, None, "no such file")
    except OSError as e:
        report.error(src, None, None, None, f"cannot be read as HDF5 ({e})")
    return []


def check_file(path, name: str | None = None) -> Report:
    """Check a recording and return a :class:`Report` of every problem found.

    Errors (the file cannot be used as it is): missing dataset, wrong shape, NaN/inf,
    non-monotonic time, missing or non-SI ``units``, values implausible for SI (mm passed
    as m, mN passed as N, ms passed as s, mg passed as kg), pulses outside the trial,
    unknown kind, a metabolic trial without measured power ``p_met`` or ``r_F`` or
    movement frequency, an animal without force–length trials, missing mass or fibre
    length. Warnings: irregular sampling, no pulses in a stimulated trial, missing
    temperature or condition attributes, no trials for the dynamic fit.

    ``name`` is the file name used in the messages (default: ``path``).
    """
    report = Report()
    for raw in _open_raw(path, report, name):
        check_animal(raw, report)
    return report


def load_animals(path, *, smooth_length: bool = True) -> dict[int | str, Animal]:
    """Read a checked recording: animal id → :class:`Animal` (in file order).

    Raises :class:`DataError` listing every error of :func:`check_file` (warnings do not
    stop loading; run ``huxley-casadi check`` to see them). ``smooth_length`` is passed
    to every :class:`Trial`: recorded lengths are quantised, and an interpolating spline
    through quantisation steps has a jagged velocity.
    """
    report = Report()
    raws = _open_raw(path, report)
    for raw in raws:
        check_animal(raw, report)
    report.raise_for_errors()
    return {a.id: a for a in (to_animal(r, smooth_length) for r in raws)}


def read_provenance(path) -> dict:
    """The ``/provenance`` group as nested dicts (empty for files without one)."""
    import h5py

    def walk(g) -> dict:
        d: dict = {k: _py(v) for k, v in g.attrs.items()}
        for k, v in g.items():
            d[k] = walk(v) if isinstance(v, h5py.Group) else v[()]
        return d

    with h5py.File(path, "r") as f:
        return walk(f["provenance"]) if "provenance" in f else {}


# ---------------------------------------------------------------------------------------
# HDF5 writing
# ---------------------------------------------------------------------------------------
#: arrays shorter than this are stored without compression (chunking does not pay)
_COMPRESS_MIN = 64


def _dataset(g, name: str, data: np.ndarray, unit: str | None):
    data = np.asarray(data, dtype=float)
    kw = dict(compression="gzip", compression_opts=6, shuffle=True) \
        if data.size >= _COMPRESS_MIN else {}
    ds = g.create_dataset(name, data=data, **kw)
    if unit is not None:
        ds.attrs["units"] = unit
    return ds


def _attr_value(where: str, key: str, v):
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    if isinstance(v, str):
        return v
    raise DataError(f"{where}: attribute {key!r} = {v!r}: only numbers, strings and booleans "
                    f"can be stored")


def _write_animal(g, a: Animal) -> None:
    g.attrs["id"] = a.id
    g.attrs["mass"] = float(a.mass)
    g.attrs["fibre_length_rest"] = float(a.fibre_length_rest)
    units = {"mass": "kg", "fibre_length_rest": "m"}
    if a.temperature is not None:
        g.attrs["temperature"] = float(a.temperature)
        units["temperature"] = "degC"
    g.attrs["notes"] = a.notes
    g.attrs["units"] = json.dumps(units)
    tg = g.create_group("trials", track_order=True)
    for tr in a.trials:
        where = f"animal {a.id}: trial {tr.name!r}"
        if "/" in tr.name or tr.name in (".", ""):
            raise DataError(f"{where}: a trial name cannot contain '/' or be empty")
        h = tg.create_group(tr.name, track_order=True)
        h.attrs["kind"] = tr.kind
        h.attrs["blebbistatin"] = bool(tr.blebbistatin)
        aunits = {}
        for k, v in tr.meta.items():
            if k in ("kind", "blebbistatin", "units"):
                raise DataError(f"{where}: meta key {k!r} is reserved")
            h.attrs[k] = _attr_value(where, k, v)
            if k in TRIAL_ATTRS:
                aunits[k] = TRIAL_ATTRS[k]
        h.attrs["units"] = json.dumps(aunits)
        _dataset(h, "t", tr.t, "s")
        _dataset(h, "l_mtc", tr.l_mtc, "m")
        if tr.force is None:
            raise DataError(f"{where}: a recording needs the measured force")
        _dataset(h, "force", tr.force, "N")
        _dataset(h, "pulse_times", tr.pulse_times, "s")


def _write_tree(g, tree: Mapping[str, Any]) -> None:
    """Nested dicts → groups; arrays → datasets; the key ``units`` (a dict) → JSON."""
    for k, v in tree.items():
        if isinstance(v, Mapping) and k != "units":
            _write_tree(g.create_group(k, track_order=True), v)
        elif k == "units" and isinstance(v, Mapping):
            g.attrs["units"] = json.dumps(dict(v))
        elif isinstance(v, np.ndarray) and v.ndim > 0:
            _dataset(g, k, v, None)
        else:
            g.attrs[k] = _attr_value(f"provenance {g.name}", k, v)


@contextlib.contextmanager
def atomic_path(path, force: bool = False) -> Iterator[Path]:
    """A temporary path next to ``path``, renamed onto it when the block succeeds.

    Refuses an existing ``path`` unless ``force``. On any exception (including
    KeyboardInterrupt) the temporary file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    if path.exists() and not force:
        raise DataError(f"{path}: file exists; use --force (force=True) to overwrite it")
    if not path.parent.is_dir():
        raise DataError(f"{path}: directory {path.parent} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)   # mkstemp creates 0600
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_animals(path, animals: Iterable[Animal] | Mapping[Any, Animal], *, force: bool = False,
                  provenance: Mapping[str, Any] | None = None,
                  attrs: Mapping[str, Any] | None = None) -> Report:
    """Write ``animals`` to the HDF5 file ``path`` (atomic; never overwrites unless ``force``).

    ``provenance`` (nested dicts of scalars/arrays) goes to ``/provenance``; ``attrs`` are
    extra root attributes. The written file is checked before it is renamed into place:
    a file with errors is never left behind (:class:`DataError`). Returns the report
    (it may hold warnings).
    """
    import h5py

    from . import __version__

    if isinstance(animals, Mapping):
        animals = list(animals.values())
    animals = list(animals)
    ids = [str(a.id) for a in animals]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise DataError(f"{path}: duplicate animal id(s) {', '.join(dup)}")
    with atomic_path(path, force) as tmp:
        with h5py.File(tmp, "w", track_order=True) as f:
            f.attrs["format"] = FORMAT_NAME
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["created_by"] = f"huxley_casadi {__version__}"
            for k, v in (attrs or {}).items():
                f.attrs[k] = _attr_value("file", k, v)
            ag = f.create_group("animals", track_order=True)
            for a in animals:
                _write_animal(ag.create_group(str(a.id), track_order=True), a)
            if provenance:
                _write_tree(f.create_group("provenance", track_order=True), provenance)
        report = check_file(tmp, name=str(path))
        report.raise_for_errors()
    return report
