"""Numbers as the report's tables show them, their CSV files, and the order of the animals.

Shared by the study's tables (:mod:`.tables`) and the energetics tables
(:mod:`.energetics_tables`): significant digits with an en dash for a missing value,
mean ± s.d. cells, CSV files at full precision (an empty cell for a missing value), and
animals in numeric order (``"2"`` before ``"10"``), names after.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .. import records


def fmt(v, digits: int = 3) -> str:
    """``digits`` significant digits; None, NaN and inf as an en dash, booleans as yes/no,
    strings as given."""
    if v is None:
        return "–"
    if isinstance(v, str):
        return v
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    try:
        v = float(v)
    except (TypeError, ValueError):
        return str(v)
    if not math.isfinite(v):
        return "–"
    return f"{v:.{digits}g}"


def num(v) -> float | None:
    """``v`` as a finite float, else None."""
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def mean_sd(vals: Iterable) -> tuple[float | None, float | None]:
    """Mean and sample s.d. of the finite values (s.d. None below two values)."""
    v = [x for x in (num(u) for u in vals) if x is not None]
    if not v:
        return None, None
    return float(np.mean(v)), (float(np.std(v, ddof=1)) if len(v) > 1 else None)


def pm(m, s, digits: int = 3, unit: str = "") -> str:
    """``m ± s`` (``m`` alone without an s.d., an en dash without a mean)."""
    if m is None:
        return "–"
    return f"{fmt(m, digits)}{unit}" + (f" ± {fmt(s, 2)}{unit}" if s is not None else "")


def animal_key(a):
    """Sort key of an animal id: numbers in numeric order first, then names."""
    try:
        return (0, int(a), "")
    except (TypeError, ValueError):
        return (1, 0, str(a))


def csv_value(v):
    """A CSV cell: floats at full precision (``repr``), None and NaN/inf empty, lists joined
    with ``;``."""
    if v is None:
        return ""
    if isinstance(v, (float, np.floating)):
        return repr(float(v)) if math.isfinite(v) else ""
    if isinstance(v, (list, tuple)):
        return ";".join(map(str, v))
    return v


def write_csv(path, header: Sequence[str], rows: Iterable[Sequence]) -> Path:
    """A CSV file of ``header`` (units in brackets) and ``rows`` (:func:`csv_value` cells,
    the csv module's default line ends)."""
    return records.write_csv(path, header, rows, cell=csv_value, lineterminator="\r\n")
