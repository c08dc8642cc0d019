"""Provenance of a recording: the ``/provenance`` group of a virtual-lab file, and the
hash of a file's bytes (:func:`huxley_casadi.records.file_sha256`) that results record of
the data they were made from."""
from __future__ import annotations

import h5py

from ..records import file_sha256
from .reading import _py

__all__ = ["file_sha256", "read_provenance"]


def read_provenance(path) -> dict:
    """The ``/provenance`` group as nested dicts (empty for files without one)."""
    def walk(g) -> dict:
        d: dict = {k: _py(v) for k, v in g.attrs.items()}
        for k, v in g.items():
            d[k] = walk(v) if isinstance(v, h5py.Group) else v[()]
        return d

    with h5py.File(path, "r") as f:
        return walk(f["provenance"]) if "provenance" in f else {}
