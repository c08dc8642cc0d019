"""Tables of the energetics results (docs/model.md §7; the article's Table 5), as CSV and Markdown.

The input is the result dict of one animal's fit (``problems.energetics`` ``solve()``, the
content of ``energetics_K.json``). Per animal: :func:`table5_row` — c1, c2, c3 with their
standard errors, the P_met RMSE of the pre-blebbistatin trials (% of measured and W kg⁻¹)
and the force RMSE_rel of the metabolic trials (Eqn 14 over their simulated first cycles).
Per condition (repeats pooled): :func:`condition_rows` — measured and predicted power,
its split into cross-bridge and activation parts, the activation fraction (model, and
measured where a blebbistatin trial of the same movement exists), the mechanical
efficiency (net work / metabolic energy of the first cycle) and the work per cycle.

Units as in the headers: powers W kg⁻¹, work J kg⁻¹ per cycle, c1 and c2 J kg⁻¹ per unit
normalised flux, c3 W kg⁻¹, RMSE in % or W kg⁻¹.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from .formatting import animal_key, fmt, mean_sd, num
from .formatting import write_csv as _write_rows

COSTS = ("c1", "c2", "c3")

#: one column: (key, header with unit, Markdown formatter)
Column = tuple[str, str, Callable[[Any], str]]


def _f(digits: int) -> Callable[[Any], str]:
    return lambda v: fmt(v, digits)


# -- columns shared by the tables -------------------------------------------------------------
_MEASURED: Column = ("measured", "measured [W/kg]", _f(4))
#: the model's mean metabolic power and its split into cross-bridge and activation parts
_PREDICTED: list[Column] = [
    ("predicted", "predicted [W/kg]", _f(4)),
    ("p_cb", "cross-bridge [W/kg]", _f(4)),
    ("p_act", "activation [W/kg]", _f(4)),
]
#: the work per cycle, modelled and measured
_WORK: list[Column] = [
    ("work_per_kg", "work/cycle model [J/kg]", _f(4)),
    ("work_measured_per_kg", "work/cycle measured [J/kg]", _f(4)),
]

# -- per animal: the article's Table 5 --------------------------------------------------------
TABLE5_COLUMNS: list[Column] = [
    ("animal", "animal", str),
    ("c1", "c1 [J/kg]", _f(4)), ("c1_se", "s.e. c1", _f(2)),
    ("c2", "c2 [J/kg]", _f(4)), ("c2_se", "s.e. c2", _f(2)),
    ("c3", "c3 [W/kg]", _f(4)), ("c3_se", "s.e. c3", _f(2)),
    ("rmse_pct", "P_met RMSE [%]", _f(3)),
    ("rmse_w_per_kg", "P_met RMSE [W/kg]", _f(3)),
    ("force_rmse_rel_pct", "force RMSE_rel [% F_max]", _f(3)),
    ("rmse_bleb_pct", "post-bleb. RMSE [%]", _f(3)),
    ("rmse_bleb_w_per_kg", "post-bleb. RMSE [W/kg]", _f(3)),
    ("at_bound", "at bound 0", str),
]


def table5_row(result: Mapping) -> dict:
    """The Table 5 row of one animal's result dict (plus SEs, post-blebbistatin RMSE,
    the unconstrained solution and which costs sit at their bound 0)."""
    row: dict = {"animal": result.get("animal")}
    for k in COSTS:
        row[k] = num(result.get(k))
        row[f"{k}_se"] = num(result.get(f"{k}_se"))
    for k in ("rmse_pct", "rmse_w_per_kg", "force_rmse_rel_pct", "rmse_bleb_pct",
              "rmse_bleb_w_per_kg"):
        row[k] = num(result.get(k))
    bound = result.get("at_bound") or {}
    row["at_bound"] = ",".join(k for k in COSTS if bound.get(k)) or "–"
    unc = result.get("unconstrained") or {}
    for k in COSTS:
        row[f"{k}_unconstrained"] = num(unc.get(k))
    row["method"] = result.get("method")
    return row


def table5(results: Iterable[Mapping]) -> list[dict]:
    """Table 5 rows of several animals, in animal order, followed by a mean and an s.d. row
    (over animals, as the article reports them) when there are at least two."""
    rows = sorted((table5_row(r) for r in results), key=lambda r: animal_key(r["animal"]))
    aggregates = []
    if len(rows) >= 2:
        for label, fn in (("mean", np.mean), ("s.d.", lambda x: np.std(x, ddof=1))):
            agg: dict = {"animal": label}
            for key, _, _ in TABLE5_COLUMNS[1:]:
                vals = [r[key] for r in rows if isinstance(r.get(key), (int, float))]
                agg[key] = float(fn(vals)) if len(vals) >= 2 else None
            agg["at_bound"] = ""
            aggregates.append(agg)
    return rows + aggregates


# -- per condition ----------------------------------------------------------------------------
CONDITION_COLUMNS: list[Column] = [
    ("condition", "condition", str),
    ("n_trials", "trials", str),
    _MEASURED,
    ("measured_sd", "s.d. measured", _f(2)),
    *_PREDICTED,
    ("activation_fraction", "activation fraction (model)", _f(3)),
    ("activation_fraction_measured", "activation fraction (measured)", _f(3)),
    ("efficiency", "efficiency (model)", _f(3)),
    *_WORK,
]


def condition_of(row: Mapping) -> tuple:
    """The condition of a trial row: (blebbistatin, phase, amplitude [m], frequency [Hz])."""
    c = row.get("condition") or {}
    amp = c.get("amplitude")
    freq = c.get("frequency")
    return (bool(row.get("blebbistatin")), c.get("phase"),
            None if amp is None else round(float(amp), 9),
            None if freq is None else round(float(freq), 9))


def condition_label(key: tuple) -> str:
    """E.g. ``"con 0.25 mm 2 Hz"``, ``"bleb. ecc 0.25 mm 2 Hz"``."""
    bleb, phase, amp, freq = key
    parts = ["bleb."] if bleb else []
    parts.append(phase or "?")
    parts.append("? mm" if amp is None else f"{amp * 1e3:.2f} mm")
    parts.append("? Hz" if freq is None else f"{freq:g} Hz")
    return " ".join(parts)


def _mean(vals) -> float | None:
    return mean_sd(vals)[0]


def condition_rows(result: Mapping) -> list[dict]:
    """Per condition of one animal (repeats pooled, in first-appearance order): mean measured
    and predicted power, their split, activation fraction, efficiency and work.

    ``activation_fraction_measured`` is the mean measured power of the blebbistatin trials of
    the same movement (phase, amplitude, frequency) over this condition's mean measured
    power (Lemaire et al. 2019's estimate of the activation share); None when there is no
    such trial. ``efficiency`` is the model's, first cycle: net work / metabolic energy.
    """
    groups: dict[tuple, list[Mapping]] = {}
    for row in result.get("trials", []):
        groups.setdefault(condition_of(row), []).append(row)
    bleb_power = {k[1:]: _mean(r["measured"] for r in rows)
                  for k, rows in groups.items() if k[0]}
    out = []
    for key, rows in groups.items():
        meas = [r["measured"] for r in rows if r.get("measured") is not None]
        d = dict(condition=condition_label(key), key=key, blebbistatin=key[0], phase=key[1],
                 amplitude=key[2], frequency=key[3], n_trials=len(rows),
                 trials=[r["name"] for r in rows],
                 measured=_mean(meas),
                 measured_sd=float(np.std(meas, ddof=1)) if len(meas) >= 2 else None)
        for k in ("predicted", "p_cb", "p_act", "activation_fraction", "efficiency",
                  "work_per_kg", "work_measured_per_kg"):
            d[k] = _mean(r.get(k) for r in rows)
        pb = bleb_power.get(key[1:]) if not key[0] else None
        d["activation_fraction_measured"] = (pb / d["measured"] if pb is not None and d["measured"]
                                             else None)
        out.append(d)
    return out


ACROSS_COLUMNS: list[Column] = [
    ("condition", "condition", str),
    ("n_animals", "animals", str),
    _MEASURED, ("measured_sd", "s.d.", _f(2)),
    ("predicted", "predicted [W/kg]", _f(4)), ("predicted_sd", "s.d.", _f(2)),
    ("activation_fraction", "activation fraction (model)", _f(3)),
    ("activation_fraction_sd", "s.d.", _f(2)),
    ("activation_fraction_measured", "activation fraction (measured)", _f(3)),
    ("activation_fraction_measured_sd", "s.d.", _f(2)),
    ("efficiency", "efficiency (model)", _f(3)), ("efficiency_sd", "s.d.", _f(2)),
]


def across_animals(results: Iterable[Mapping]) -> list[dict]:
    """Per condition, the mean and s.d. across animals of the within-animal condition means
    (:func:`condition_rows`): measured and predicted power, activation fractions, efficiency
    (as the article's Fig. 4 pools repeated measures before averaging over animals)."""
    pooled: dict[str, list[dict]] = {}
    for r in results:
        for c in condition_rows(r):
            pooled.setdefault(c["condition"], []).append(c)
    out = []
    for label, rows in pooled.items():
        d: dict = {"condition": label, "n_animals": len(rows)}
        for k in ("measured", "predicted", "activation_fraction", "activation_fraction_measured",
                  "efficiency"):
            d[k], d[f"{k}_sd"] = mean_sd(x.get(k) for x in rows)
        out.append(d)
    return out


TRIAL_COLUMNS: list[Column] = [
    ("name", "trial", str),
    ("blebbistatin", "bleb.", _f(4)),
    ("r_F", "r_F", _f(3)),
    _MEASURED,
    *_PREDICTED,
    ("j1", "J1 [1/s]", _f(4)),
    ("j2", "J2 [1/s]", _f(4)),
    ("gamma", "gamma [-]", _f(4)),
    ("activation_fraction", "activation fraction", _f(3)),
    ("efficiency", "efficiency", _f(3)),
    *_WORK,
    ("force_rmse_rel_pct", "force RMSE_rel [% F_max]", _f(3)),
]


def trial_rows(result: Mapping) -> list[dict]:
    """One row per metabolic trial of one animal (the result's ``trials``)."""
    return [dict(r) for r in result.get("trials", [])]


# -- writers ------------------------------------------------------------------------------------
def markdown_table(rows: Sequence[Mapping], columns: Sequence[Column]) -> str:
    """A GitHub-flavoured Markdown table of ``rows`` (missing values as an en dash)."""
    head = "| " + " | ".join(h for _, h, _ in columns) + " |"
    sep = "|" + "|".join("---" for _ in columns) + "|"
    body = []
    for r in rows:
        cells = []
        for key, _, f in columns:
            v = r.get(key)
            cells.append("–" if v is None else f(v))
        body.append("| " + " | ".join(cells) + " |")
    return "\n".join([head, sep] + body)


def write_csv(path, rows: Sequence[Mapping], columns: Sequence[Column]) -> Path:
    """CSV of ``rows`` with the columns' headers (units in brackets); full precision."""
    return _write_rows(path, [h for _, h, _ in columns],
                       ([r.get(k) for k, _, _ in columns] for r in rows))


def write_markdown(path, sections: Sequence[tuple[str, str]], title: str | None = None) -> Path:
    """A Markdown file of ``(heading, body)`` sections (body: a table or text)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    parts = [f"# {title}\n"] if title else []
    for heading, body in sections:
        parts.append(f"## {heading}\n\n{body}\n")
    path.write_text("\n".join(parts))
    return path


def _write_tables(out_dir, stem: str,
                  tables: Mapping[str, tuple[Sequence[Mapping], Sequence[Column]]], md_name: str,
                  sections: Sequence[tuple[str, str]], title: str) -> list[Path]:
    """``STEM_NAME.csv`` for every table ``NAME: (rows, columns)`` of ``tables``, then the
    Markdown file ``md_name`` of the ``(heading, NAME)`` sections; returns their paths."""
    out_dir = Path(out_dir)
    paths = [write_csv(out_dir / f"{stem}_{name}.csv", rows, cols)
             for name, (rows, cols) in tables.items()]
    paths.append(write_markdown(out_dir / md_name, [
        (heading, markdown_table(*tables[name])) for heading, name in sections], title=title))
    return paths


def write_animal_report(result: Mapping, out_dir, stem: str | None = None) -> list[Path]:
    """The tables of one animal in ``out_dir``: ``STEM_table5.csv``, ``STEM_conditions.csv``,
    ``STEM_trials.csv`` and ``STEM.md`` with all three (``STEM`` = ``energetics_K``)."""
    stem = stem or f"energetics_{result.get('animal')}"
    tables = {"table5": ([table5_row(result)], TABLE5_COLUMNS),
              "conditions": (condition_rows(result), CONDITION_COLUMNS),
              "trials": (trial_rows(result), TRIAL_COLUMNS)}
    return _write_tables(out_dir, stem, tables, f"{stem}.md", [
        ("Table 5 row (docs/model.md §7; RMSE over the pre-blebbistatin trials)", "table5"),
        ("Per condition", "conditions"),
        ("Per trial", "trials"),
    ], title=f"Energetics of animal {result.get('animal')} ({result.get('method')} fit)")


def write_summary(results: Sequence[Mapping], out_dir, stem: str = "energetics") -> list[Path]:
    """Across animals: ``STEM_table5.csv`` (one row per animal, then mean and s.d.),
    ``STEM_conditions.csv`` (per animal and condition), ``STEM_across_animals.csv`` (per
    condition, :func:`across_animals`) and ``STEM_summary.md`` with all three."""
    cond = []
    for r in sorted(results, key=lambda r: animal_key(r.get("animal"))):
        for c in condition_rows(r):
            cond.append({"animal": r.get("animal"), **c})
    tables = {"table5": (table5(results), TABLE5_COLUMNS),
              "conditions": (cond, [("animal", "animal", str)] + CONDITION_COLUMNS),
              "across_animals": (across_animals(results), ACROSS_COLUMNS)}
    return _write_tables(out_dir, stem, tables, f"{stem}_summary.md", [
        ("Table 5 (per animal; RMSE over the pre-blebbistatin trials)", "table5"),
        ("Per condition, across animals (mean and s.d. of the within-animal means)",
         "across_animals"),
        ("Per animal and condition", "conditions"),
    ], title="Energetics: all animals")
