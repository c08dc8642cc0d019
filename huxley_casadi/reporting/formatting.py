"""Numbers as the report's tables show them, their CSV files, and the order of the animals.

Shared by the study's tables (:mod:`.tables`) and the energetics tables
(:mod:`.energetics_tables`): numbers for people (significant digits, digit groups from
10 000 up, powers of ten as ``1.6·10⁵``, an en dash for a missing value), mean ± s.d.
cells at one precision, CSV files at full precision (an empty cell for a missing value), and
animals in numeric order (``"2"`` before ``"10"``), names after.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .. import records


#: superscript digits of a power of ten
SUP = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")
#: the narrow no-break space that groups the digits of numbers from 10 000 up
GROUP = "\u202f"
#: fixed-point notation for magnitudes in [10**LOW, 10**HIGH), a power of ten outside
LOW, HIGH = -3, 5


def _exponent(v: float) -> int:
    return int(math.floor(math.log10(abs(v)))) if v else 0


def _fixed(v: float, decimals: int) -> str:
    """``v`` rounded to ``decimals`` places (negative: to tens, hundreds, …); digits from
    10 000 up grouped by threes; a value that rounds to zero carries no minus sign (never
    "−0.00"); the minus is U+2212."""
    r = round(float(v), decimals)
    if r == 0:
        r = 0.0
    s = f"{abs(r):,.{max(decimals, 0)}f}"
    s = s.replace(",", GROUP if abs(r) >= 1e4 else "")
    return ("−" if r < 0 else "") + s


def _power(v: float, digits: int) -> str:
    """``v`` as ``m·10ⁿ`` with ``digits`` significant digits in ``m``."""
    e = _exponent(v)
    m = round(v / 10.0 ** e, digits - 1)
    if abs(m) >= 10:
        m, e = m / 10, e + 1
    return f"{_fixed(m, digits - 1)}·10{str(e).translate(SUP)}"


def _number(v):
    """``v`` as a finite float, or the text to show instead (en dash, yes/no, the string)."""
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
    return v if math.isfinite(v) else "–"


def fmt(v, digits: int = 3) -> str:
    """``v`` with ``digits`` significant digits, for people: fixed point from 10⁻³ to below
    10⁵ (``0.00123``, ``1500``, ``69 800``), a power of ten outside (``1.6·10⁵``); None,
    NaN and inf as an en dash, booleans as yes/no, strings as given."""
    v = _number(v)
    if isinstance(v, str):
        return v
    if v == 0:
        return "0"
    e = _exponent(v)
    e = _exponent(round(v, digits - 1 - e))      # (9.996 to 3 digits is 10.0)
    if LOW <= e < HIGH:
        return _fixed(v, digits - 1 - e)
    return _power(v, digits)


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
    """``m ± s`` to one precision: that of ``m``'s ``digits`` significant digits, finer (by
    up to two places) where ``s`` needs it for two significant digits (``581 ± 104``,
    ``17.4 ± 12.8``, ``0.3002 ± 0.0012``), that of ``s``'s two where ``s`` exceeds ``m``;
    a common power of ten outside fixed point (``(1.6 ± 0.4)·10⁵``); ``m`` alone without an
    s.d., an en dash without a mean."""
    m, s = _number(m), _number(s)
    if isinstance(m, str):
        return "–" if m == "–" else m
    if isinstance(s, str):
        return f"{fmt(m, digits)}{unit}"
    e = _exponent(max(abs(m), abs(s)))
    if not LOW <= e < HIGH:
        scale = 10.0 ** e
        return f"({pm(m / scale, s / scale, digits)})·10{str(e).translate(SUP)}{unit}"
    d_m = digits - 1 - _exponent(m)
    if s == 0:
        d = d_m
    elif abs(s) >= abs(m):            # the s.d. sets the precision
        d = 1 - _exponent(s)
    else:
        d = min(max(1 - _exponent(s), d_m), d_m + 2)
    return f"{_fixed(m, d)}{unit} ± {_fixed(abs(s), d)}{unit}"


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


#: a solver's status (IPOPT's, TRF's by :data:`~huxley_casadi.estimation.options.TRF_STATUS`,
#: and the stall test's) in words; the CSV files keep the code
STATUS_WORDS = {
    "Solve_Succeeded": "converged",
    "Converged_Gradient": "converged (gradient test)",
    "Converged_Cost": "converged (cost no longer falls)",
    "Converged_Step": "converged (step test)",
    "Converged_Cost_Step": "converged (cost and step tests)",
    "Converged_GN_Step": "converged (Gauss–Newton step test)",
    "Solved_To_Acceptable_Level": "stopped at IPOPT's acceptable level (accepted, flagged)",
    "Stalled_Cost": "stopped: the cost no longer fell (accepted, flagged)",
    "Maximum_Iterations_Exceeded": "failed: iteration limit reached",
    "Maximum_Evaluations_Exceeded": "failed: evaluation limit reached",
    "Maximum_CpuTime_Exceeded": "failed: time limit reached",
    "Error_In_Evaluation": "failed: a simulation failed",
    "Restoration_Failed": "failed: IPOPT's restoration phase failed",
    "Infeasible_Problem_Detected": "failed: infeasible",
    "Interrupted": "interrupted",
}


def status_words(status) -> str:
    """A solver status in words (another ``Converged_X`` as ``converged (X test)``, any
    other unknown one as ``solver status CODE``)."""
    if status is None:
        return "–"
    s = str(status)
    if s not in STATUS_WORDS and s.startswith("Converged_"):
        return f"converged ({s[len('Converged_'):].replace('_', ' ').lower()} test)"
    return STATUS_WORDS.get(s, f"solver status {s}")


def fixed(v, decimals: int) -> str:
    """``v`` to ``decimals`` places for people (no "−0.00"; an en dash for a missing
    value)."""
    v = _number(v)
    return v if isinstance(v, str) else _fixed(v, decimals)
