"""The study report: ``report.md`` and ``report.html`` with figures and tables.

Reads a study directory (:mod:`huxley_casadi.study`: ``identification/animal_K.json``,
``checks/checks_K.json``, ``energetics/energetics_K.json``, ``energetics_truth/``,
``crossval/crossval.json``, ``study.json``) and writes, next to ``report.md``:

* ``figures/`` — Fig. 2 (force–length data and fit), Fig. 3 (force traces and metabolic
  power, per animal), Fig. 4 (predicted against measured metabolic power), the Table 4
  heatmap (cross-validation), as PNG;
* ``tables/`` — the article's Tables 2 (static parameters), 3 (dynamic), 4 (cross-
  validation) and 5 (energetics) as CSV in SI units (units in the headers).

Every table puts the article's published numbers (MODEL.md §10;
:mod:`huxley_casadi.parameter_sets.lemaire2025`) beside ours; on virtual data (a file whose
``/provenance/truth`` holds the animals' parameters) the recovered parameters are also
set against the truth. The report is built as a list of blocks (heading, text, table,
figure) rendered to Markdown and to one self-contained HTML page (inline style; the
figures are the PNG files).

Display units: mN, mm, s⁻¹, s, W kg⁻¹; c1, c2 in J kg⁻¹ per unit normalised flux (the
article's c1, c2 are in another normalisation, so only their ratio compares, MODEL.md §7).
"""
from __future__ import annotations

import csv
import html
import json
import math
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .errors import UserError
from .parameter_sets import lemaire2025
from .parameters import DYNAMIC, STATIC

#: the article's summary numbers (MODEL.md §10)
PUBLISHED = dict(
    static_rmse=(2.3, 0.8),            # force–length fits, % F_max (mean, s.d.)
    dynamic_rmse=(5.1, 1.6),           # dynamic fits RMSE_rel, %
    crossval=(11.4, 2.8),              # cross-validation, off-diagonal mean (s.d.), %
    met_rmse_pct=(20.3, 12.6),         # metabolic RMSE, % of measured
    met_rmse_w=4.3,                    # W/kg
    bleb_rmse_pct=27.0, bleb_rmse_w=1.7,
    repeat_sd_con=1.8, repeat_sd_bleb=1.2,                  # W/kg
    activation_fraction_con=(0.37, 0.07), activation_fraction_ecc=(0.56, 0.17),
    efficiency_con=0.15, efficiency_ecc=-0.13,
)
#: issue 4's acceptance on virtual data: static within 2 %, dynamic within 10 % of truth,
#: dynamic RMSE_rel within 0.3 percentage points of the truth's
TOL_STATIC, TOL_DYNAMIC, TOL_RMSE_PP = 0.02, 0.10, 0.3

#: display of a parameter: (header, factor from SI, digits)
SHOW = {
    "F_max": ("F_max [mN]", 1e3, 4), "l_ce_opt": ("l_CE,opt [mm]", 1e3, 4),
    "l_see_slack": ("l_SEE,0 [mm]", 1e3, 4), "eps_pee": ("ε_PEE [-]", 1.0, 3),
    "f1": ("f1 [s⁻¹]", 1.0, 3), "g2": ("g2 [s⁻¹]", 1.0, 3), "g3": ("g3 [s⁻¹]", 1.0, 3),
    "tau_act": ("τ_act [s]", 1.0, 3), "tau_deact": ("τ_deact [s]", 1.0, 3),
    "kappa": ("κ [-]", 1.0, 3),
}
SI_UNIT = {"F_max": "N", "l_ce_opt": "m", "l_see_slack": "m", "eps_pee": "1", "f1": "1/s",
           "g2": "1/s", "g3": "1/s", "tau_act": "s", "tau_deact": "s", "kappa": "1"}


def fmt(v, digits: int = 3) -> str:
    """``digits`` significant digits; None, NaN and inf as an en dash."""
    if v is None:
        return "–"
    if isinstance(v, str):
        return v
    try:
        v = float(v)
    except (TypeError, ValueError):
        return str(v)
    if not math.isfinite(v):
        return "–"
    return f"{v:.{digits}g}"


def _num(v) -> float | None:
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _mean_sd(vals) -> tuple[float | None, float | None]:
    v = [x for x in (_num(u) for u in vals) if x is not None]
    if not v:
        return None, None
    return float(np.mean(v)), (float(np.std(v, ddof=1)) if len(v) > 1 else None)


def _pm(m, s, digits=3, unit="") -> str:
    if m is None:
        return "–"
    return f"{fmt(m, digits)}{unit}" + (f" ± {fmt(s, 2)}{unit}" if s is not None else "")


def _akey(a):
    try:
        return (0, int(a), "")
    except (TypeError, ValueError):
        return (1, 0, str(a))


# ---------------------------------------------------------------------------------------
# the results of a study directory
# ---------------------------------------------------------------------------------------
@dataclass
class Results:
    """Everything a study directory holds (dicts as read from the JSON files)."""

    out: Path
    state: dict = field(default_factory=dict)
    identification: dict = field(default_factory=dict)     # animal → animal_K.json
    checks: dict = field(default_factory=dict)             # animal → checks_K.json
    energetics: dict = field(default_factory=dict)         # animal → energetics_K.json
    energetics_truth: dict = field(default_factory=dict)
    crossval: dict | None = None
    truth: dict = field(default_factory=dict)              # animal → truth parameters
    data_provenance: dict = field(default_factory=dict)

    @property
    def animals(self) -> list[str]:
        names = set(self.identification) | set(self.energetics)
        names |= set(self.state.get("animals", []))
        return sorted(names, key=_akey)

    @property
    def virtual(self) -> bool:
        return bool(self.truth)


def _read(path: Path) -> dict | None:
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) else None


def _collect(directory: Path, pattern: str, prefix: str, want=None) -> dict:
    out = {}
    for p in sorted(directory.glob(pattern)):
        if p.name.endswith(".checkpoint.json"):
            continue
        d = _read(p)
        if d is None:
            continue
        k = str(d.get("animal", p.stem[len(prefix):]))
        if want is None or k in want:
            out[k] = d
    return out


def load_results(out) -> Results:
    """Read a study directory (:class:`UserError` when it holds no results at all)."""
    from .io import read_provenance

    out = Path(out)
    if not out.is_dir():
        raise UserError(f"{out}: no such study directory")
    state = _read(out / "study.json") or {}
    want = set(state["animals"]) if state.get("animals") else None
    r = Results(out=out, state=state)
    r.identification = _collect(out / "identification", "animal_*.json", "animal_", want)
    r.checks = _collect(out / "checks", "checks_*.json", "checks_", want)
    r.energetics = _collect(out / "energetics", "energetics_*.json", "energetics_", want)
    r.energetics_truth = _collect(out / "energetics_truth", "energetics_*.json", "energetics_",
                                  want)
    # keep only the per-animal result files (the collect step writes summaries too)
    r.energetics = {k: v for k, v in r.energetics.items() if "trials" in v and "c1" in v}
    r.energetics_truth = {k: v for k, v in r.energetics_truth.items()
                          if "trials" in v and "c1" in v}
    r.identification = {k: v for k, v in r.identification.items() if "static" in v}
    # results of an animal whose identification failed in this study are stale (made
    # with other options, or by an earlier run): they are not reported
    failed = {str(k) for k, t in (state.get("tasks") or {}).items()
              if ((t.get("stages") or {}).get("identification") or {}).get("status") != "done"
              and ((t.get("stages") or {}).get("identification") or {}).get("status") != "skipped"}
    for d in (r.identification, r.checks, r.energetics, r.energetics_truth):
        for k in failed:
            d.pop(k, None)
    r.crossval = _read(out / "crossval" / "crossval.json")
    if r.crossval and not set(map(str, r.crossval.get("animals", []))) <= set(r.identification):
        r.crossval = None
    data = state.get("work_data") or state.get("data")
    if data and Path(data).exists():
        try:
            r.data_provenance = read_provenance(data)
        except OSError:
            r.data_provenance = {}
        r.truth = {str(k): v for k, v in (r.data_provenance.get("truth") or {}).items()
                   if isinstance(v, Mapping)}
    if not (r.identification or r.energetics or state):
        raise UserError(f"{out}: no study results (identification/animal_K.json) to report")
    return r


# ---------------------------------------------------------------------------------------
# report blocks and their rendering
# ---------------------------------------------------------------------------------------
@dataclass
class Block:
    kind: str                       # "h1", "h2", "h3", "p", "table", "figure", "list", "pre"
    text: str = ""
    headers: Sequence[str] = ()
    rows: Sequence[Sequence[str]] = ()
    path: str = ""                  # figure path relative to the report


def H(level: int, text: str) -> Block:
    return Block(f"h{level}", text)


def P(text: str) -> Block:
    return Block("p", text)


def T(headers, rows, caption: str = "") -> Block:
    return Block("table", caption, list(headers), [list(map(str, r)) for r in rows])


def F(path: str, caption: str) -> Block:
    return Block("figure", caption, path=path)


def L(items) -> Block:
    return Block("list", rows=[[str(i)] for i in items])


def to_markdown(blocks: Sequence[Block]) -> str:
    out = []
    for b in blocks:
        if b.kind.startswith("h"):
            out.append("#" * int(b.kind[1]) + " " + b.text)
        elif b.kind == "p":
            out.append(b.text)
        elif b.kind == "list":
            out.append("\n".join(f"- {r[0]}" for r in b.rows))
        elif b.kind == "pre":
            out.append("```\n" + b.text + "\n```")
        elif b.kind == "table":
            esc = lambda s: str(s).replace("|", "\\|")  # noqa: E731
            lines = ["| " + " | ".join(map(esc, b.headers)) + " |",
                     "|" + "|".join("---" for _ in b.headers) + "|"]
            lines += ["| " + " | ".join(map(esc, r)) + " |" for r in b.rows]
            if b.text:
                lines.insert(0, f"*{b.text}*\n")
            out.append("\n".join(lines))
        elif b.kind == "figure":
            out.append(f"![{b.text}]({b.path})\n\n*{b.text}*")
    return "\n\n".join(out) + "\n"


_CSS = """
body { font-family: system-ui, sans-serif; max-width: 72rem; margin: 2rem auto; padding: 0 1rem;
       line-height: 1.45; color: #222; }
table { border-collapse: collapse; margin: 0.6rem 0 1.2rem; font-size: 0.85rem; }
th, td { border: 1px solid #bbb; padding: 0.2rem 0.45rem; text-align: right; }
th { background: #eee; } td:first-child, th:first-child { text-align: left; }
caption { caption-side: top; text-align: left; font-style: italic; padding-bottom: 0.3rem; }
figure { margin: 1rem 0 1.6rem; } img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-style: italic; font-size: 0.9rem; }
pre { background: #f6f6f6; padding: 0.6rem; overflow-x: auto; font-size: 0.8rem; }
code { background: #f3f3f3; }
"""


def _inline(s: str) -> str:
    """Markdown's inline `code` and **bold** to HTML (the rest escaped)."""
    parts = html.escape(s).split("`")
    for i in range(1, len(parts), 2):
        parts[i] = f"<code>{parts[i]}</code>"
    s = "".join(parts)
    bits = s.split("**")
    for i in range(1, len(bits), 2):
        bits[i] = f"<strong>{bits[i]}</strong>"
    return "".join(bits)


def to_html(blocks: Sequence[Block], title: str) -> str:
    out = [f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
           f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>"]
    for b in blocks:
        if b.kind.startswith("h"):
            out.append(f"<{b.kind}>{_inline(b.text)}</{b.kind}>")
        elif b.kind == "p":
            out.append(f"<p>{_inline(b.text)}</p>")
        elif b.kind == "list":
            out.append("<ul>" + "".join(f"<li>{_inline(r[0])}</li>" for r in b.rows) + "</ul>")
        elif b.kind == "pre":
            out.append(f"<pre>{html.escape(b.text)}</pre>")
        elif b.kind == "table":
            cap = f"<caption>{_inline(b.text)}</caption>" if b.text else ""
            head = "".join(f"<th>{_inline(h)}</th>" for h in b.headers)
            body = "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>"
                           for r in b.rows)
            out.append(f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif b.kind == "figure":
            out.append(f"<figure><img src=\"{html.escape(b.path)}\" alt=\"{html.escape(b.text)}\">"
                       f"<figcaption>{_inline(b.text)}</figcaption></figure>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def _write_csv(path: Path, header, rows) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow(["" if v is None else (repr(float(v)) if isinstance(v, float) else v)
                        for v in r])
    return path


# ---------------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------------
def _figure(size):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def figure2(checks: Mapping[str, Mapping], path, dpi: int = 110) -> Path:
    """Fig. 2: per animal, passive and active isometric force [mN] against the MTC length
    relative to the fitted l_MTC,opt [mm]: data (symbols) and the fitted model (lines;
    dashed: the truth model, on virtual data)."""
    animals = sorted(checks, key=_akey)
    if not animals:
        raise ValueError("figure2: no force–length checks to draw")
    n = len(animals)
    ncol = min(3, n)
    nrow = int(math.ceil(n / ncol))
    fig = _figure((3.4 * ncol, 2.8 * nrow))
    for j, a in enumerate(animals):
        ax = fig.add_subplot(nrow, ncol, j + 1)
        pts = sorted(checks[a]["force_length"], key=lambda p: p["offset"])
        x = np.array([p["offset"] for p in pts]) * 1e3
        for key, mk, lab in (("active", "o", "active"), ("passive", "s", "passive")):
            ax.plot(x, [p[f"{key}_measured"] * 1e3 for p in pts], mk, color="k", ms=4,
                    mfc="k" if key == "active" else "none", label=f"{lab}, measured")
            ax.plot(x, [p[f"{key}_model"] * 1e3 for p in pts], "-", color="C0", lw=1.2,
                    label="model (fitted)" if key == "active" else None)
        tpts = checks[a].get("force_length_truth")
        if tpts:
            tpts = sorted(tpts, key=lambda p: p["l_mtc"])
            # the truth is drawn at the same recorded lengths (offsets of the fitted optimum)
            xt = np.array([p["l_mtc"] for p in tpts])
            xt = (xt - (pts[0]["l_mtc"] - pts[0]["offset"])) * 1e3
            for key in ("active", "passive"):
                ax.plot(xt, [p[f"{key}_model"] * 1e3 for p in tpts], "--", color="C3", lw=0.9,
                        label="model (truth)" if key == "active" else None)
        ax.set_title(f"animal {a}", fontsize=9)
        ax.set_xlabel("l_MTC − l_MTC,opt [mm]", fontsize=8)
        ax.set_ylabel("force [mN]", fontsize=8)
        ax.tick_params(labelsize=7)
        if j == 0:
            ax.legend(fontsize=6, loc="center left")
    fig.suptitle("Fig. 2: isometric force–length data and fit (active: end of the 100-Hz "
                 "tetanus; passive: before it)", fontsize=10)
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    return path


def figure_crossval(cv: Mapping, path) -> Path:
    """The Table 4 heatmap (:func:`problems.crossval.heatmap`) from ``crossval.json``."""
    from problems import crossval

    m = np.array([[np.nan if v is None else float(v) for v in row] for row in cv["matrix"]])
    obj = crossval.CrossValidation(animals=list(cv["animals"]), matrix=m,
                                   failures=list(cv.get("failures") or []))
    return crossval.heatmap(obj, path)


# ---------------------------------------------------------------------------------------
# the tables
# ---------------------------------------------------------------------------------------
def _published(table: Mapping, r: "Results", a):
    """The article's row for animal ``a`` — only on virtual-lab data, whose animals are the
    article's (a recording's animal 3 is not the article's animal 3)."""
    if not r.virtual or not str(a).isdigit():
        return None
    return table.get(int(a))


def _article_mean_row(label: str, table: Mapping, cols: Sequence[int], shown) -> list[str]:
    """Mean ± s.d. over the article's animals of the given columns of one of its tables."""
    out = [label]
    for j in cols:
        v = [row[j] for row in table.values()]
        out.append(f"{shown(j, float(np.mean(v)))} ± {fmt(float(np.std(v, ddof=1)), 2)}")
    return out


def _val(ident: Mapping, name: str):
    sec = "static" if name in STATIC else "dynamic"
    return _num((ident.get(sec) or {}).get(name))


def _shown(name: str, v) -> str:
    head, factor, digits = SHOW[name]
    return fmt(None if v is None else v * factor, digits)


def table2(r: Results) -> tuple[list, list, list]:
    """Static parameters per animal (+ truth on virtual data): (md headers, md rows, csv rows)."""
    names = list(STATIC)
    heads = ["animal"] + [SHOW[n][0] for n in names] + ["RMSE [% F_max]"]
    csv_rows, rows = [], []
    for a in r.animals:
        d = r.identification.get(a)
        if d is None:
            continue
        vals = [_val(d, n) for n in names]
        rows.append([a] + [_shown(n, v) for n, v in zip(names, vals)] + [fmt(d.get("static_rmse"))])
        t = r.truth.get(a)
        csv_rows.append([a] + vals + [_num(d.get("static_rmse"))]
                        + ([_num(t.get(n)) for n in names] if t else [None] * len(names)))
        if t:
            rows.append([f"{a} (truth)"] + [_shown(n, _num(t.get(n))) for n in names] + ["–"])
    vals = [[_val(d, n) for n in names] + [_num(d.get("static_rmse"))]
            for d in (r.identification[a] for a in r.animals if a in r.identification)]
    if len(vals) >= 2:
        arr = np.array([[np.nan if v is None else v for v in row] for row in vals])
        m, s = np.nanmean(arr, 0), np.nanstd(arr, 0, ddof=1)
        rows.append(["mean ± s.d."] + [f"{_shown(n, m[j])} ± {fmt(s[j] * SHOW[n][1], 2)}"
                                       for j, n in enumerate(names)]
                    + [f"{fmt(m[-1])} ± {fmt(s[-1], 2)}"])
    rows.append(["article"] + ["(not published)"] * len(names)
                + [f"{PUBLISHED['static_rmse'][0]} ± {PUBLISHED['static_rmse'][1]}"])
    return heads, rows, csv_rows


def table3(r: Results) -> tuple[list, list, list]:
    """Dynamic parameters per animal beside the article's Table 3."""
    names = list(DYNAMIC)
    heads = ["animal"] + [SHOW[n][0] for n in names] + ["RMSE_rel [%]"]
    rows, csv_rows = [], []
    for a in r.animals:
        d = r.identification.get(a)
        if d is None:
            continue
        vals = [_val(d, n) for n in names]
        rows.append([a] + [_shown(n, v) for n, v in zip(names, vals)] + [fmt(d.get("rmse_rel"))])
        pub = _published(lemaire2025.TABLE3, r, a)
        if pub:
            rows.append([f"{a} (article)"] + [_shown(n, v) for n, v in zip(names, pub[:6])]
                        + [fmt(pub[6])])
        csv_rows.append([a] + vals + [_num(d.get("rmse_rel"))]
                        + (list(pub) if pub else [None] * 7))
    ours = [_num(r.identification[a].get("rmse_rel")) for a in r.animals if a in r.identification]
    m, s = _mean_sd(ours)
    rows.append(["mean ± s.d."] + [""] * len(names) + [_pm(m, s)])
    art = _article_mean_row("article mean ± s.d. (9 animals)", lemaire2025.TABLE3, range(6),
                            lambda j, v: _shown(names[j], v))
    rows.append(art + [f"{PUBLISHED['dynamic_rmse'][0]} ± {PUBLISHED['dynamic_rmse'][1]}"])
    return heads, rows, csv_rows


def recovery_table(r: Results) -> tuple[list, list, list]:
    """Virtual data: recovered/truth − 1 [%] of every static and dynamic parameter, with
    the relative standard error of the dynamic ones (identifiability), the fit's RMSE_rel
    against the truth's on the same data, and the acceptance of issue 4."""
    names = list(STATIC) + list(DYNAMIC)
    heads = (["animal"] + [f"{n} [%]" for n in names]
             + ["RMSE_rel fit [%]", "RMSE_rel truth [%]", "within tolerance"])
    rows, csv_rows = [], []
    for a in r.animals:
        d, t = r.identification.get(a), r.truth.get(a)
        if d is None or t is None:
            continue
        se = {}
        fim = d.get("fim") or {}
        for n, s in zip(fim.get("names") or [], fim.get("se_log") or []):
            se[n] = _num(s)
        errs, cells, ok = [], [], []
        for n in names:
            v, tv = _val(d, n), _num(t.get(n))
            e = None if v is None or not tv else v / tv - 1.0
            errs.append(e)
            tol = TOL_STATIC if n in STATIC else TOL_DYNAMIC
            good = e is not None and abs(e) <= tol
            ok.append(good)
            c = fmt(None if e is None else 100 * e, 2)
            if n in se and se[n] is not None:
                c += f" (±{fmt(100 * se[n], 2)})"
            cells.append(c if good else f"**{c}**")
        chk = r.checks.get(a) or {}
        tr = _num((chk.get("truth_dynamic") or {}).get("rmse_rel"))
        fit = _num(d.get("rmse_rel"))
        floor_ok = fit is not None and tr is not None and fit <= tr + TOL_RMSE_PP
        verdict = ("yes" if all(ok) and floor_ok else
                   ", ".join(x for x, y in (("noise floor", floor_ok),
                                            ("static", all(ok[:len(STATIC)])),
                                            ("dynamic", all(ok[len(STATIC):]))) if not y)
                   + " off")
        rows.append([a] + cells + [fmt(fit), fmt(tr), verdict])
        csv_rows.append([a] + errs + [fit, tr, verdict])
    return heads, rows, csv_rows


def weak_directions(r: Results) -> list[str]:
    """The poorly determined parameter combinations at each animal's optimum (FIM)."""
    items = []
    for a in r.animals:
        d = r.identification.get(a) or {}
        fim = d.get("fim") or {}
        for w in fim.get("weak_directions") or []:
            items.append(f"animal {a}: {w.get('combination')} determined to ± "
                         f"{fmt(w.get('se'), 2)} (log units)")
    return items


def table4(cv: Mapping) -> tuple[list, list, list]:
    animals = list(cv["animals"])
    heads = ["data \\ parameters"] + animals
    rows = [[a] + [fmt(v, 3) for v in row] for a, row in zip(animals, cv["matrix"])]
    csv_rows = [[a] + [_num(v) for v in row] for a, row in zip(animals, cv["matrix"])]
    return heads, rows, csv_rows


def table5(r: Results) -> tuple[list, list, list]:
    """Energetics per animal beside the article's Table 5 (and, on virtual data, the truth
    costs and the fit made with the truth parameters)."""
    heads = ["animal", "c1 [J/kg]", "c2 [J/kg]", "c3 [W/kg]", "c2/c1", "P_met RMSE [%]",
             "P_met RMSE [W/kg]", "force RMSE_rel [%]", "post-bleb. RMSE [%]"]
    rows, csv_rows = [], []
    for a in r.animals:
        e = r.energetics.get(a)
        if e is None:
            continue
        ratio = (e["c2"] / e["c1"]) if _num(e.get("c1")) else None
        unc = e.get("unconstrained") or {}
        c2 = fmt(e.get("c2"), 3)
        if (e.get("at_bound") or {}).get("c2"):
            c2 += f" (unconstr. {fmt(unc.get('c2'), 3)})"
        se = lambda k: f" ± {fmt(e[k + '_se'], 2)}" if _num(e.get(k + "_se")) is not None else ""  # noqa: E731
        rows.append([a, f"{fmt(e.get('c1'), 3)}{se('c1')}", f"{c2}{se('c2')}",
                     f"{fmt(e.get('c3'), 3)}{se('c3')}", fmt(ratio),
                     fmt(e.get("rmse_pct")), fmt(e.get("rmse_w_per_kg")),
                     fmt(e.get("force_rmse_rel_pct")), fmt(e.get("rmse_bleb_pct"))])
        et = r.energetics_truth.get(a)
        if et is not None:
            ratio_t = (et["c2"] / et["c1"]) if _num(et.get("c1")) else None
            rows.append([f"{a} (truth parameters)", fmt(et.get("c1")), fmt(et.get("c2")),
                         fmt(et.get("c3")), fmt(ratio_t), fmt(et.get("rmse_pct")),
                         fmt(et.get("rmse_w_per_kg")), fmt(et.get("force_rmse_rel_pct")),
                         fmt(et.get("rmse_bleb_pct"))])
        t = r.truth.get(a)
        if t is not None and all(k in t for k in ("c1", "c2", "c3")):
            rows.append([f"{a} (truth costs)", fmt(t["c1"]), fmt(t["c2"]), fmt(t["c3"]),
                         fmt(t["c2"] / t["c1"] if t["c1"] else None), "", "", "", ""])
        pub = _published(lemaire2025.TABLE5, r, a)
        if pub:
            rows.append([f"{a} (article; c1, c2 in J kg⁻¹ m⁻¹)", fmt(pub[0]), fmt(pub[1]),
                         fmt(pub[2]), fmt(pub[1] / pub[0]), fmt(pub[3]), "", fmt(pub[4]), ""])
        csv_rows.append([a, _num(e.get("c1")), _num(e.get("c1_se")), _num(e.get("c2")),
                         _num(e.get("c2_se")), _num(e.get("c3")), _num(e.get("c3_se")),
                         _num(e.get("rmse_pct")), _num(e.get("rmse_w_per_kg")),
                         _num(e.get("force_rmse_rel_pct")), _num(e.get("rmse_bleb_pct")),
                         _num(e.get("rmse_bleb_w_per_kg")),
                         *(pub[:5] if pub else [None] * 5)])
    vals = [r.energetics[a] for a in r.animals if a in r.energetics]
    if vals:
        col = lambda key: _pm(*_mean_sd(v.get(key) for v in vals))  # noqa: E731
        ratios = [v["c2"] / v["c1"] for v in vals if _num(v.get("c1")) and _num(v.get("c2")) is not None]
        rows.append(["mean ± s.d.", col("c1"), col("c2"), col("c3"), _pm(*_mean_sd(ratios)),
                     col("rmse_pct"), col("rmse_w_per_kg"), col("force_rmse_rel_pct"),
                     col("rmse_bleb_pct")])
        p = PUBLISHED
        art = _article_mean_row("article mean ± s.d. (9 animals; c1, c2 in J kg⁻¹ m⁻¹)",
                                lemaire2025.TABLE5, range(3), lambda j, v: fmt(v, 3))
        ratio = [row[1] / row[0] for row in lemaire2025.TABLE5.values()]
        rows.append(art + [f"{fmt(float(np.mean(ratio)))} ± {fmt(float(np.std(ratio, ddof=1)), 2)}",
                           f"{p['met_rmse_pct'][0]} ± {p['met_rmse_pct'][1]}",
                           fmt(p["met_rmse_w"]),
                           _pm(*_mean_sd(row[4] for row in lemaire2025.TABLE5.values())),
                           fmt(p["bleb_rmse_pct"])])
    return heads, rows, csv_rows


def conditions_table(r: Results) -> tuple[list, list]:
    """Per condition, across animals: measured and predicted power, activation fraction and
    efficiency (:func:`huxley_casadi.energetics_report.across_animals`)."""
    from .energetics_report import across_animals

    res = [r.energetics[a] for a in r.animals if a in r.energetics]
    if not res:
        return [], []
    heads = ["condition", "animals", "measured [W/kg]", "predicted [W/kg]",
             "activation fraction (model)", "activation fraction (measured)",
             "efficiency (model)", "article"]
    rows = []
    p = PUBLISHED
    for c in across_animals(res):
        lab = c["condition"]
        art = ""
        if lab == "con 0.25 mm 2 Hz":
            art = (f"act. fraction {p['activation_fraction_con'][0]} ± "
                   f"{p['activation_fraction_con'][1]} (2019); efficiency {p['efficiency_con']}")
        elif lab == "ecc 0.25 mm 2 Hz":
            art = (f"act. fraction {p['activation_fraction_ecc'][0]} ± "
                   f"{p['activation_fraction_ecc'][1]} (2019); efficiency {p['efficiency_ecc']}")
        rows.append([lab, c["n_animals"], _pm(c["measured"], c["measured_sd"]),
                     _pm(c["predicted"], c["predicted_sd"]),
                     _pm(c["activation_fraction"], c["activation_fraction_sd"]),
                     _pm(c["activation_fraction_measured"], c["activation_fraction_measured_sd"]),
                     _pm(c["efficiency"], c["efficiency_sd"]), art])
    return heads, rows


def summary_table(r: Results) -> tuple[list, list]:
    """This study's summary numbers beside the article's (MODEL.md §10)."""
    p = PUBLISHED
    ids = [r.identification[a] for a in r.animals if a in r.identification]
    ens = [r.energetics[a] for a in r.animals if a in r.energetics]
    rows = [
        ["force–length fit RMSE [% F_max]", _pm(*_mean_sd(d.get("static_rmse") for d in ids)),
         f"{p['static_rmse'][0]} ± {p['static_rmse'][1]}"],
        ["dynamic fit RMSE_rel [%]", _pm(*_mean_sd(d.get("rmse_rel") for d in ids)),
         f"{p['dynamic_rmse'][0]} ± {p['dynamic_rmse'][1]}"],
    ]
    cv = r.crossval
    rows.append(["cross-validation RMSE_rel, off-diagonal [%]",
                 _pm(cv.get("off_diagonal_mean"), cv.get("off_diagonal_sd")) if cv else
                 "– (needs ≥ 2 animals)", f"{p['crossval'][0]} ± {p['crossval'][1]}"])
    rows.append(["metabolic RMSE [% of measured]", _pm(*_mean_sd(e.get("rmse_pct") for e in ens)),
                 f"{p['met_rmse_pct'][0]} ± {p['met_rmse_pct'][1]}"])
    rows.append(["metabolic RMSE [W/kg]", _pm(*_mean_sd(e.get("rmse_w_per_kg") for e in ens)),
                 fmt(p["met_rmse_w"])])
    rows.append(["post-blebbistatin RMSE [%] / [W/kg]",
                 f"{_pm(*_mean_sd(e.get('rmse_bleb_pct') for e in ens))} / "
                 f"{_pm(*_mean_sd(e.get('rmse_bleb_w_per_kg') for e in ens))}",
                 f"{p['bleb_rmse_pct']} / {p['bleb_rmse_w']}"])
    rows.append(["force RMSE_rel of the metabolic trials [%]",
                 _pm(*_mean_sd(e.get("force_rmse_rel_pct") for e in ens)),
                 _pm(*_mean_sd(v[4] for v in lemaire2025.TABLE5.values()))])
    if ens:
        from .energetics_report import across_animals

        cond = {c["condition"]: c for c in across_animals(ens)}
        for ph, lab in (("con", "concentric"), ("ecc", "eccentric")):
            c = cond.get(f"{ph} 0.25 mm 2 Hz")
            if c is None:
                continue
            af = p[f"activation_fraction_{ph}"]
            rows.append([f"activation fraction, {lab} 0.25 mm 2 Hz (model / measured)",
                         f"{_pm(c['activation_fraction'], c['activation_fraction_sd'])} / "
                         f"{_pm(c['activation_fraction_measured'], c['activation_fraction_measured_sd'])}",
                         f"{af[0]} ± {af[1]} (measured, Lemaire et al. 2019)"])
            rows.append([f"mechanical efficiency, {lab} 0.25 mm 2 Hz (model)",
                         _pm(c["efficiency"], c["efficiency_sd"]),
                         fmt(p[f"efficiency_{ph}"])])
    return ["quantity", "this study", "article"], rows


# ---------------------------------------------------------------------------------------
# the report
# ---------------------------------------------------------------------------------------
def _copy(src: Path, dst: Path) -> bool:
    if not src.exists():
        return False
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, dst)
    return True


def _mode_text(r: Results) -> str:
    o = r.state.get("options") or {}
    if not o:
        return "Options unknown (no study.json)."
    mode = "**quick** (reduced: a subset of the trials, fewer starts)" if o.get("quick") else "full"
    return (f"Mode: {mode}; animals {', '.join(r.animals)}; identification with "
            f"{o.get('starts')} dynamic and {o.get('static_starts')} static start(s), at most "
            f"{o.get('max_rounds')} static/dynamic rounds, {_procedure_text(o)}, "
            f"seed {o.get('seed')}; "
            f"{'Dask scheduler ' + str(o['scheduler']) if o.get('scheduler') else str(o.get('workers')) + ' worker process(es)'}.")


def _procedure_text(o: dict) -> str:
    """How the identification ended (the joint fit or the alternation alone) and its
    stage 2's steps, from the study's options (those of earlier studies lack some)."""
    spp = o.get("samples_per_step") or 1
    steps = (f"stage 2's sensitivity passes over up to {spp} samples per step" if spp > 1
             else "one collocation step per sample")
    from problems.dynamic import joint_options      # (what the identification applied)

    joint, dxi, single_pass = joint_options(o.get("joint", False), o.get("joint_dxi"),
                                            o.get("max_rounds") or 0,
                                            o.get("joint_single_pass", False))
    if not joint:
        return f"the alternation alone, {steps}"
    if dxi is None:
        how = "on the default grid"
    elif single_pass:
        how = f"in one pass on Δξ = {dxi:g} h ({o.get('refine_solver') or 'ipopt'})"
    else:
        how = f"then again on Δξ = {dxi:g} h ({o.get('refine_solver') or 'ipopt'})"
    return f"then the joint fit of all parameters {how}, {steps}"


def build(r: Results, fig_dir: Path, tab_dir: Path) -> tuple[list[Block], list[Path], list[Path]]:
    """The report's blocks, and the figure and table files written for it."""
    figs, tabs = [], []
    rel = lambda p: str(Path(p).relative_to(r.out))  # noqa: E731
    st = r.state
    b: list[Block] = [H(1, "Huxley MTC model: study report")]
    prov = st.get("provenance") or {}
    b.append(P(f"Data: `{st.get('data', '?')}`"
               + (f" (the study ran on its subset `{st['work_data']}`)"
                  if st.get("work_data") and st.get("work_data") != st.get("data") else "")
               + f". Written {time.strftime('%Y-%m-%d %H:%M')} by huxley_casadi "
               f"{prov.get('package_version', '?')} (CasADi {prov.get('casadi_version', '?')})."))
    b.append(P(_mode_text(r)))
    if (st.get("options") or {}).get("quick"):
        b.append(P("This is the **quick** study: it runs the whole pipeline on a subset of each "
                   "animal's trials with one start per fit. Its numbers show the pipeline "
                   "works; they are not the article's procedure (fewer trials constrain the "
                   "dynamic parameters less). Run without `--quick` for the full study."))
    if r.virtual:
        dp = r.data_provenance
        b.append(P(f"Virtual data: generated by {dp.get('generator', '?')} "
                   f"{dp.get('generator_version', '')} (seed {dp.get('seed', '?')}), so the "
                   f"truth parameters are known and the recovered ones are set against them. "
                   f"The virtual animals' dynamic parameters are the article's Table 3, so "
                   f"'article' rows are also the truth there."))
    errs = st.get("errors") or []
    if errs:
        b.append(H(2, "Failures"))
        b.append(L(f"{'animal ' + str(e['animal']) + ': ' if e.get('animal') else ''}"
                   f"{e['stage']} ({e['kind']}): {e['message']}" for e in errs))

    b.append(H(2, "Summary: this study against the article"))
    h, rows = summary_table(r)
    b.append(T(h, rows))

    # -- Table 2, Fig. 2
    b.append(H(2, "Static parameters (the article's Table 2) and Fig. 2"))
    if r.identification:
        h, rows, csv_rows = table2(r)
        b.append(T(h, rows, "Static parameters per animal (MODEL.md §8 step 1); RMSE of the "
                            "passive and active window means in % of F_max."))
        tabs.append(_write_csv(tab_dir / "table2_static.csv",
                               ["animal"] + [f"{n} [{SI_UNIT[n]}]" for n in STATIC]
                               + ["RMSE [% F_max]"] + [f"truth {n} [{SI_UNIT[n]}]" for n in STATIC],
                               csv_rows))
    if r.checks:
        figs.append(figure2(r.checks, fig_dir / "fig2_force_length.png"))
        b.append(F(rel(figs[-1]), "Fig. 2: force–length data (symbols) and the fitted model "
                                  "(lines) of every animal."))

    # -- Table 3 and identifiability
    b.append(H(2, "Dynamic parameters (the article's Table 3)"))
    if r.identification:
        h, rows, csv_rows = table3(r)
        b.append(T(h, rows, "Dynamic parameters per animal (MODEL.md §8 step 2) beside the "
                            "article's values; RMSE_rel of Eqn 14 over the sinusoid and "
                            "force–frequency trials."))
        tabs.append(_write_csv(tab_dir / "table3_dynamic.csv",
                               ["animal"] + [f"{n} [{SI_UNIT[n]}]" for n in DYNAMIC]
                               + ["RMSE_rel [%]"] + [f"article {n} [{SI_UNIT[n]}]" for n in DYNAMIC]
                               + ["article RMSE [%]"], csv_rows))
        starts = []
        for a in r.animals:
            d = r.identification.get(a)
            if d is None:
                continue
            ss = d.get("starts") or []
            nf = sum(bool(s.get("failed")) for s in ss)
            parts = [f"animal {a}: {len(ss)} dynamic start(s), {nf} failed"]
            parts += [f"{s.get('status')} ({s.get('iterations')} it, RMSE "
                      f"{fmt(s.get('rmse_rel'))} %)" for s in ss]
            parts.append(f"wall time {fmt((d.get('provenance') or {}).get('wall_time'), 3)} s")
            starts.append("; ".join(parts))
        b.append(H(3, "Starts"))
        b.append(L(starts))
        weak = weak_directions(r)
        b.append(H(3, "Identifiability (Fisher information at the optimum)"))
        b.append(P("Combinations of log-parameters whose standard error exceeds 0.1 (about "
                   "10 %): the data determine them poorly (the article suspects an "
                   "f1–τ_act–κ redundancy)." if weak else
                   "No parameter combination has a standard error above 0.1 in log units."))
        if weak:
            b.append(L(weak))
    if r.virtual and r.identification:
        b.append(H(3, "Recovered against truth (virtual data)"))
        h, rows, csv_rows = recovery_table(r)
        b.append(T(h, rows, f"Recovered / truth − 1 in %, with the relative standard error "
                            f"from the Fisher information in brackets; bold: outside "
                            f"{100 * TOL_STATIC:.0f} % (static) or {100 * TOL_DYNAMIC:.0f} % "
                            f"(dynamic). 'RMSE_rel truth': the truth parameters on the same "
                            f"trials (the noise floor; the fit should be within "
                            f"{TOL_RMSE_PP} percentage points)."))
        tabs.append(_write_csv(tab_dir / "recovery.csv",
                               ["animal"] + [f"{n} rel. error [1]" for n in (*STATIC, *DYNAMIC)]
                               + ["RMSE_rel fit [%]", "RMSE_rel truth [%]", "verdict"], csv_rows))

    # -- Table 4
    b.append(H(2, "Cross-validation (the article's Table 4)"))
    if r.crossval:
        h, rows, csv_rows = table4(r.crossval)
        b.append(T(h, rows, "RMSE_rel [% of the target's F_max] of each animal's dynamic trials "
                            "(rows) simulated with each animal's dynamic parameters (columns), "
                            "the target's static parameters kept; the diagonal is the own fit."))
        b.append(P(f"Off-diagonal mean {fmt(r.crossval.get('off_diagonal_mean'))} % (s.d. "
                   f"{fmt(r.crossval.get('off_diagonal_sd'))} %); article: "
                   f"{PUBLISHED['crossval'][0]} % (s.d. {PUBLISHED['crossval'][1]} %)."))
        if r.crossval.get("failures"):
            b.append(L(r.crossval["failures"]))
        if r.crossval.get("warnings"):
            b.append(P("The simulations warned:"))
            b.append(L(r.crossval["warnings"]))
        tabs.append(_write_csv(tab_dir / "table4_crossval.csv", h, csv_rows))
        figs.append(figure_crossval(r.crossval, fig_dir / "table4_crossval.png"))
        b.append(F(rel(figs[-1]), "Table 4 as a heatmap."))
    else:
        b.append(P("Not run: cross-validation needs at least two identified animals."))

    # -- Table 5, Fig. 3, Fig. 4
    b.append(H(2, "Energetics (the article's Table 5), Fig. 3 and Fig. 4"))
    if r.energetics:
        h, rows, csv_rows = table5(r)
        b.append(T(h, rows, "c1, c2 [J kg⁻¹ per unit normalised flux], c3 [W kg⁻¹] ± standard "
                            "error (c ≥ 0; the unconstrained Moore–Penrose value in brackets "
                            "where c2 sits at 0); P_met RMSE over the pre-blebbistatin trials. "
                            "The article's c1, c2 use another normalisation: compare c2/c1 "
                            "and c3."))
        tabs.append(_write_csv(tab_dir / "table5_energetics.csv",
                               ["animal", "c1 [J/kg]", "c1 s.e.", "c2 [J/kg]", "c2 s.e.",
                                "c3 [W/kg]", "c3 s.e.", "P_met RMSE [%]", "P_met RMSE [W/kg]",
                                "force RMSE_rel [%]", "post-bleb. RMSE [%]",
                                "post-bleb. RMSE [W/kg]", "article c1 [J/kg/m]",
                                "article c2 [J/kg/m]", "article c3 [W/kg]",
                                "article P_met RMSE [%]", "article force RMSE [%]"], csv_rows))
        h, rows = conditions_table(r)
        if rows:
            b.append(T(h, rows, "Per condition, across animals (mean ± s.d. of the within-animal "
                                "means); efficiency = net work / metabolic energy of the first "
                                "cycle."))
        from .energetics_figures import figure4

        res = [r.energetics[a] for a in r.animals if a in r.energetics]
        figs.append(figure4(res, fig_dir / "fig4_metabolic.png",
                            title="Fig. 4: predicted against measured metabolic power"))
        b.append(F(rel(figs[-1]), "Fig. 4: predicted against measured mean metabolic power, a "
                                  "symbol per condition, a colour per animal (open: after "
                                  "blebbistatin), the identity line, per-animal RMSE."))
        for a in r.animals:
            src = r.out / "energetics" / f"energetics_{a}_fig3.png"
            dst = fig_dir / f"fig3_animal_{a}.png"
            if _copy(src, dst):
                figs.append(dst)
                b.append(F(rel(dst), f"Fig. 3, animal {a}: length, measured and modelled force, "
                                     f"and the modelled metabolic power (cross-bridges dashed, "
                                     f"activation solid)."))
    else:
        b.append(P("Not run: no energetics results (an animal needs metabolic trials with "
                   "blebbistatin ones)."))

    # -- provenance
    b.append(H(2, "Provenance and files"))
    tm = st.get("timings") or {}
    items = [f"options: `{json.dumps(st.get('options') or {}, sort_keys=True)}`",
             f"versions: huxley_casadi {prov.get('package_version', '?')}, CasADi "
             f"{prov.get('casadi_version', '?')}, NumPy {prov.get('numpy_version', '?')}, SciPy "
             f"{prov.get('scipy_version', '?')}, Python {prov.get('python_version', '?')}"]
    if tm:
        items.append("wall time: " + ", ".join(f"{k} {fmt(v, 4)} s" for k, v in tm.items()))
    for a, t in sorted((st.get("tasks") or {}).items(), key=lambda kv: _akey(kv[0])):
        items.append(f"animal {a}: " + ", ".join(
            f"{k} {v.get('status')} ({fmt(v.get('wall_time'), 3)} s)"
            for k, v in (t.get("stages") or {}).items()))
    if r.virtual:
        dp = r.data_provenance
        items.append(f"virtual laboratory: seed {dp.get('seed')}, generator "
                     f"{dp.get('generator_version')}, package {dp.get('package_version')}, "
                     f"c1/c2 factor {dp.get('c12_factor')}")
    items.append("per-animal results: `identification/animal_K.json` (and CSV), "
                 "`energetics/energetics_K.json` (and tables, Fig. 3, work loops), "
                 "`checks/checks_K.json`, `crossval/`; progress logs in `logs/`")
    items.append("tables of this report (CSV, SI units): "
                 + ", ".join(f"`{rel(p)}`" for p in tabs))
    b.append(L(items))
    return b, figs, tabs


def write_report(out) -> dict:
    """Write ``report.md``, ``report.html``, ``figures/`` and ``tables/`` in the study
    directory ``out``; returns ``dict(markdown, html, figures, tables)`` (paths)."""
    r = load_results(out)
    fig_dir, tab_dir = r.out / "figures", r.out / "tables"
    fig_dir.mkdir(exist_ok=True)
    tab_dir.mkdir(exist_ok=True)
    blocks, figs, tabs = build(r, fig_dir, tab_dir)
    md = r.out / "report.md"
    md.write_text(to_markdown(blocks))
    page = r.out / "report.html"
    page.write_text(to_html(blocks, "Huxley MTC model: study report"))
    return dict(markdown=md, html=page, figures=[Path(p) for p in figs],
                tables=[Path(p) for p in tabs])
