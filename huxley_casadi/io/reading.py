"""Reading a recording: the checker of a file (:func:`check_file`) and checked loading
(:func:`load_animals`)."""
from __future__ import annotations

import json

import h5py
import numpy as np

from .animal import Animal, RawAnimal, RawTrial, to_animal
from .checks import check_animal
from .format import FORMAT_NAME, FORMAT_VERSION
from .report import Report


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

