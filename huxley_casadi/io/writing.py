"""Writing a recording: atomically, checked before it is renamed into place, never over
an existing file unless asked to."""
from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

import h5py
import numpy as np

from .._version import __version__
from .animal import Animal
from .format import FORMAT_NAME, FORMAT_VERSION, INT_MAX, INT_MIN, TRIAL_ATTRS
from .reading import check_file
from .report import DataError, Report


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
        if not INT_MIN <= int(v) <= INT_MAX:
            raise DataError(f"{where}: attribute {key!r} = {int(v)}: does not fit in a 64-bit "
                            f"integer")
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
