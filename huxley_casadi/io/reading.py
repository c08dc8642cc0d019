"""Reading a recording: the checker of a file (:func:`check_file`) and checked loading
(:func:`load_animals`)."""
from __future__ import annotations

import json

import h5py
import numpy as np

from .animal import Animal, RawAnimal, RawTrial, to_animal
from .checks import check_animals, describe
from .format import FORMAT_NAME, FORMAT_VERSION
from .report import DataError, Report


#: what h5py raises on a damaged file: besides OSError, a broken B-tree or heap surfaces as
#: RuntimeError ("Link iteration failed"), KeyError, ValueError or TypeError
_H5_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError)


def _py(v):
    """An HDF5 attribute value as a plain Python value (arrays of strings decoded)."""
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray) and v.ndim == 0:
        return _py(v.item())
    if isinstance(v, np.ndarray) and v.dtype.kind == "S":
        return np.char.decode(v, "utf-8", "replace")
    return v


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


class _Reading:
    """Reports a damaged part of the file instead of letting h5py's exception through.

    Used as ``with _Reading(report, src, animal, trial) as r: ...``; after the block,
    ``r.failed`` says whether it was cut short.
    """

    def __init__(self, report: Report, src: str, animal=None, trial=None):
        self.report, self.src, self.animal, self.trial = report, src, animal, trial
        self.failed = False

    def __enter__(self) -> "_Reading":
        return self

    def __exit__(self, etype, e, tb) -> bool:
        if etype is None or not issubclass(etype, _H5_ERRORS):
            return False
        self.failed = True
        self.report.error(self.src, self.animal, self.trial, None,
                          f"cannot be read: the HDF5 file is damaged ({_one_line(e)})")
        return True


def _attrs(obj) -> dict:
    return {k: _py(v) for k, v in obj.attrs.items() if k != "units"}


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


def _read_trial(tgrp, rt: RawTrial, report: Report, key: str) -> None:
    src, name = rt.source, rt.name
    rt.attrs = _attrs(tgrp)
    rt.attr_units = _units_json(tgrp.attrs, src, report, key, name)
    for dname, ds in tgrp.items():
        if ds is None:
            report.error(src, key, name, dname, "cannot be opened: the HDF5 file is damaged")
            continue
        if not isinstance(ds, h5py.Dataset):
            continue
        rt.data[dname] = ds[()]
        u = _py(ds.attrs.get("units"))
        rt.units[dname] = None if u is None else str(u)


def _read_animal(g, ra: RawAnimal, report: Report) -> None:
    src, key = ra.source, ra.key
    ra.attrs = _attrs(g)
    ra.attr_units = _units_json(g.attrs, src, report, key, None)
    tg = g.get("trials")
    if not isinstance(tg, h5py.Group):
        return
    for name, tgrp in tg.items():
        if not isinstance(tgrp, h5py.Group):
            report.error(src, key, name, None, "not a group" if tgrp is not None else
                         "cannot be opened: the HDF5 file is damaged")
            continue
        rt = RawTrial(name=name, source=src)
        with _Reading(report, src, key, name) as r:
            _read_trial(tgrp, rt, report, key)
        rt.unreadable = r.failed
        ra.trials.append(rt)


def _read_raw(f, src: str, report: Report) -> list[RawAnimal]:
    fmt = _py(f.attrs.get("format"))
    ver = _py(f.attrs.get("format_version"))
    if not isinstance(fmt, str) or fmt != FORMAT_NAME:
        report.error(src, None, None, "format", f"not a {FORMAT_NAME} file (attribute 'format' "
                                                f"is {describe(fmt)})")
    if ver is None:
        report.error(src, None, None, "format_version", "attribute 'format_version' is missing")
    elif not isinstance(ver, int) or isinstance(ver, bool) or ver > FORMAT_VERSION or ver < 1:
        report.error(src, None, None, "format_version",
                     f"format version {describe(ver)} is not supported (this package reads ≤ "
                     f"{FORMAT_VERSION})")
    if "animals" not in f or not isinstance(f["animals"], h5py.Group):
        report.error(src, None, None, "animals", "group /animals is missing")
        return []
    out, damaged = [], False
    for key, g in f["animals"].items():
        if not isinstance(g, h5py.Group):
            damaged |= g is None
            report.error(src, key, None, None, "not a group" if g is not None else
                         "cannot be opened: the HDF5 file is damaged")
            continue
        ra = RawAnimal(key=key, source=src)
        with _Reading(report, src, key) as r:
            _read_animal(g, ra, report)
        damaged |= r.failed
        if not r.failed:
            out.append(ra)
    if not out and not damaged:
        report.error(src, None, None, "animals", "the file holds no animals")
    return out


def _open_raw(path, report: Report, name: str | None = None) -> list[RawAnimal]:
    src = name or str(path)
    report.files.append(src)
    raws: list[RawAnimal] = []
    try:
        with h5py.File(path, "r") as f, _Reading(report, src):
            raws = _read_raw(f, src, report)
    except FileNotFoundError:
        report.error(src, None, None, None, "no such file")
    except IsADirectoryError:
        report.error(src, None, None, None, "is a directory, not an HDF5 file")
    except _H5_ERRORS as e:
        report.error(src, None, None, None, f"cannot be read as HDF5 ({_one_line(e)})")
    return raws


def check_file(path, name: str | None = None) -> Report:
    """Check a recording and return a :class:`Report` of every problem found.

    Errors (the file cannot be used as it is): a damaged file, missing, empty or complex
    dataset, wrong shape, NaN/inf, non-monotonic time, missing or non-SI ``units``, values
    implausible for SI (mm passed as m, mN passed as N, ms passed as s, mg passed as kg),
    pulses or the movement start outside the trial, attributes of the wrong type, unknown
    kind, a metabolic trial without measured power ``p_met`` or ``r_F`` or movement
    frequency or whose first cycle does not fit, an animal id that is not a safe file
    name or that two animals share, an animal without force–length trials, missing mass
    or fibre length. Warnings: irregular sampling, no pulses in a stimulated trial,
    missing temperature or condition attributes, no trials for the dynamic fit.

    ``name`` is the file name used in the messages (default: ``path``).
    """
    report = Report()
    check_animals(_open_raw(path, report, name), report)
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
    check_animals(raws, report)
    report.raise_for_errors()
    animals = {}
    for raw in raws:
        try:
            a = to_animal(raw, smooth_length)
        except ValueError as e:      # (what the checks let through, the Trial refuses)
            raise DataError(f"{path}: animal {raw.key}: {e}", report=report) from None
        animals[a.id] = a
    return animals

