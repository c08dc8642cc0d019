"""Writing results: plain JSON types, atomic JSON and CSV files, provenance, file digests.

The generic writers every result of the project goes through. This module sits low in
the package: it imports only the standard library, NumPy, CasADi and SciPy (for their
versions) and, of the package, its version and model revision. :class:`Settings` gives a
workflow's settings dataclass its ``to_dict``/``from_dict`` (what provenance records).
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import platform
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import casadi as ca
import numpy as np

from ._version import MODEL_REVISION, __version__
from .errors import UserError


def jsonable(v):
    """Plain JSON types (numpy → Python, NaN/inf → None, tuples → lists)."""
    if isinstance(v, Mapping):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist())
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if v is None or isinstance(v, str):
        return v
    return str(v)


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file of this process and a rename,
    so that a reader never sees a half-written file (the parent folders are created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    with open(tmp, "w", newline="") as f:          # (the text's own line ends)
        f.write(text)
    os.replace(tmp, path)
    return path


def write_json(path, data) -> Path:
    """Write ``data`` as indented JSON, atomically."""
    return atomic_write_text(path, json.dumps(jsonable(data), indent=2, ensure_ascii=False) + "\n")


def short_number(x):
    """A CSV cell with floats at 6 significant digits (the default of :func:`write_csv`)."""
    return f"{x:.6g}" if isinstance(x, (float, np.floating)) else x


def write_csv(path, header: Sequence[str], rows: Iterable[Sequence], *,
              cell: Callable[[Any], Any] = short_number, lineterminator: str = "\n") -> Path:
    """A CSV table, atomically: ``header``, then ``rows`` with each value through
    ``cell``."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator=lineterminator)
    w.writerow(header)
    for row in rows:
        w.writerow([cell(x) for x in row])
    return atomic_write_text(path, buf.getvalue())


def provenance(options: Mapping | None = None, **extra) -> dict:
    """Versions of the package, CasADi, NumPy, SciPy and Python, plus ``options``."""
    import scipy                  # (lazily: SciPy is slow to import and only needed here)

    return jsonable(dict(package="huxley_casadi", package_version=__version__,
                         model_revision=MODEL_REVISION,
                         casadi_version=ca.__version__, numpy_version=np.__version__,
                         scipy_version=scipy.__version__, python_version=platform.python_version(),
                         options=dict(options or {}), **extra))


def file_sha256(path) -> str:
    """The SHA-256 of a file's bytes (hex): what provenance records of the data a result
    was made from, and what decides whether a stored result still applies."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class Settings:
    """Base of the workflows' frozen settings dataclasses: copies and (de)serialisation
    for provenance and resume. ``WHAT`` names the settings in error messages."""

    WHAT = "settings"

    def replace(self, **changes: Any):
        """A copy with some settings changed."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """Every setting under its name (JSON-ready)."""
        return jsonable(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]):
        """Settings from :meth:`to_dict`'s output (lists become tuples where the field's
        default is a tuple or None); an unknown key is a :class:`UserError`."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise UserError(f"{cls.WHAT}: unknown key(s) {', '.join(unknown)} "
                            f"(known: {', '.join(sorted(names))})")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

