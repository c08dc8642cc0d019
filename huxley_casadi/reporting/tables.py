"""The study report's tables: the article's Tables 2–5 beside this study's numbers.

Each table function takes the study's :class:`~.results.Results` and returns the
Markdown headers and rows (strings, display units) and, where the report writes one, the
CSV rows (SI units, full precision; the headers are ``*_CSV_HEADER``). Every table puts
the article's published numbers (docs/model.md §10;
:mod:`huxley_casadi.parameter_sets.lemaire2025`) beside ours; on virtual data the
recovered parameters are also set against the truth (:func:`recovery_table`).

Display units: mN, mm, s⁻¹, s, W kg⁻¹; c1, c2 in J kg⁻¹ per unit normalised flux (the
article's c1, c2 are in another normalisation, so only their ratio compares, docs/model.md §7).
"""
from __future__ import annotations

from typing import Callable, Mapping, Sequence

import numpy as np

from ..parameter_sets import lemaire2025
from ..parameters import DYNAMIC, STATIC
from .energetics_tables import across_animals
from .formatting import fmt, mean_sd, num, pm
from .results import Results

#: the article's summary numbers (docs/model.md §10)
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
#: the acceptance of a recovery on virtual data: static within 2 %, dynamic within 10 % of
#: the truth, dynamic RMSE_rel within 0.3 percentage points of the truth's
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

#: the CSV headers of the tables the report writes (SI units)
TABLE2_CSV_HEADER = (["animal"] + [f"{n} [{SI_UNIT[n]}]" for n in STATIC] + ["RMSE [% F_max]"]
                     + [f"truth {n} [{SI_UNIT[n]}]" for n in STATIC])
TABLE3_CSV_HEADER = (["animal"] + [f"{n} [{SI_UNIT[n]}]" for n in DYNAMIC] + ["RMSE_rel [%]"]
                     + [f"article {n} [{SI_UNIT[n]}]" for n in DYNAMIC] + ["article RMSE [%]"])
RECOVERY_CSV_HEADER = (["animal"] + [f"{n} rel. error [1]" for n in (*STATIC, *DYNAMIC)]
                       + ["RMSE_rel fit [%]", "RMSE_rel truth [%]", "verdict"])
TABLE5_CSV_HEADER = ["animal", "c1 [J/kg]", "c1 s.e.", "c2 [J/kg]", "c2 s.e.", "c3 [W/kg]",
                     "c3 s.e.", "P_met RMSE [%]", "P_met RMSE [W/kg]", "force RMSE_rel [%]",
                     "post-bleb. RMSE [%]", "post-bleb. RMSE [W/kg]", "article c1 [J/kg/m]",
                     "article c2 [J/kg/m]", "article c3 [W/kg]", "article P_met RMSE [%]",
                     "article force RMSE [%]"]


def published_pm(key: str) -> str:
    """The article's ``mean ± s.d.`` of :data:`PUBLISHED` ``[key]``, as published."""
    m, s = PUBLISHED[key]
    return f"{m} ± {s}"


def _published(table: Mapping, r: Results, a):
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
    return num((ident.get(sec) or {}).get(name))


def _shown(name: str, v) -> str:
    head, factor, digits = SHOW[name]
    return fmt(None if v is None else v * factor, digits)


def _parameter_row(label: str, names: Sequence[str], vals: Sequence, last: str) -> list[str]:
    """A Markdown row of parameter values in display units, then ``last`` (an RMSE)."""
    return [label] + [_shown(n, v) for n, v in zip(names, vals)] + [last]


def _parameter_tables(r: Results, names: Sequence[str], rmse_key: str,
                      extra: Callable[[str, Sequence], tuple[list[list[str]], list]]):
    """The per-animal rows of Table 2 or 3: the identified values and RMSE (``rmse_key``),
    then the rows and CSV columns ``extra(animal, values)`` adds (truth, article)."""
    heads = ["animal"] + [SHOW[n][0] for n in names]
    rows, csv_rows = [], []
    for a, d in r.ordered(r.identification):
        vals = [_val(d, n) for n in names]
        rows.append(_parameter_row(a, names, vals, fmt(d.get(rmse_key))))
        more_rows, more_csv = extra(a, vals)
        rows += more_rows
        csv_rows.append([a] + vals + [num(d.get(rmse_key))] + more_csv)
    return heads, rows, csv_rows


def table2(r: Results) -> tuple[list, list, list]:
    """Static parameters per animal (+ truth on virtual data): (md headers, md rows, csv rows)."""
    names = list(STATIC)

    def truth(a, vals):
        t = r.truth.get(a)
        if not t:
            return [], [None] * len(names)
        tv = [num(t.get(n)) for n in names]
        return [_parameter_row(f"{a} (truth)", names, tv, "–")], tv

    heads, rows, csv_rows = _parameter_tables(r, names, "static_rmse", truth)
    vals = [[_val(d, n) for n in names] + [num(d.get("static_rmse"))]
            for _, d in r.ordered(r.identification)]
    if len(vals) >= 2:
        arr = np.array([[np.nan if v is None else v for v in row] for row in vals])
        m, s = np.nanmean(arr, 0), np.nanstd(arr, 0, ddof=1)
        rows.append(["mean ± s.d."] + [f"{_shown(n, m[j])} ± {fmt(s[j] * SHOW[n][1], 2)}"
                                       for j, n in enumerate(names)]
                    + [f"{fmt(m[-1])} ± {fmt(s[-1], 2)}"])
    rows.append(["article"] + ["(not published)"] * len(names) + [published_pm("static_rmse")])
    return heads + ["RMSE [% F_max]"], rows, csv_rows


def table3(r: Results) -> tuple[list, list, list]:
    """Dynamic parameters per animal beside the article's Table 3."""
    names = list(DYNAMIC)

    def article(a, vals):
        pub = _published(lemaire2025.TABLE3, r, a)
        if not pub:
            return [], [None] * 7
        return [_parameter_row(f"{a} (article)", names, pub[:6], fmt(pub[6]))], list(pub)

    heads, rows, csv_rows = _parameter_tables(r, names, "rmse_rel", article)
    m, s = mean_sd(d.get("rmse_rel") for _, d in r.ordered(r.identification))
    rows.append(["mean ± s.d."] + [""] * len(names) + [pm(m, s)])
    art = _article_mean_row("article mean ± s.d. (9 animals)", lemaire2025.TABLE3, range(6),
                            lambda j, v: _shown(names[j], v))
    rows.append(art + [published_pm("dynamic_rmse")])
    return heads + ["RMSE_rel [%]"], rows, csv_rows


def recovery_table(r: Results) -> tuple[list, list, list]:
    """Virtual data: recovered/truth − 1 [%] of every static and dynamic parameter, with
    the relative standard error of the dynamic ones (identifiability), the fit's RMSE_rel
    against the truth's on the same data, and the verdict of the acceptance
    (:data:`TOL_STATIC`, :data:`TOL_DYNAMIC`, :data:`TOL_RMSE_PP`)."""
    names = list(STATIC) + list(DYNAMIC)
    heads = (["animal"] + [f"{n} [%]" for n in names]
             + ["RMSE_rel fit [%]", "RMSE_rel truth [%]", "within tolerance"])
    rows, csv_rows = [], []
    for a in r.animals:
        d, t = r.identification.get(a), r.truth.get(a)
        if d is None or t is None:
            continue
        fim = d.get("fim") or {}
        se = {n: num(s) for n, s in zip(fim.get("names") or [], fim.get("se_log") or [])}
        errs, cells, ok = [], [], []
        for n in names:
            v, tv = _val(d, n), num(t.get(n))
            e = None if v is None or not tv else v / tv - 1.0
            errs.append(e)
            tol = TOL_STATIC if n in STATIC else TOL_DYNAMIC
            good = e is not None and abs(e) <= tol
            ok.append(good)
            c = fmt(None if e is None else 100 * e, 2)
            if se.get(n) is not None:
                c += f" (±{fmt(100 * se[n], 2)})"
            cells.append(c if good else f"**{c}**")
        chk = r.checks.get(a) or {}
        tr = num((chk.get("truth_dynamic") or {}).get("rmse_rel"))
        fit = num(d.get("rmse_rel"))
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
    """The cross-validation matrix (``crossval.json``): data (rows) against parameters."""
    animals = list(cv["animals"])
    heads = ["data \\ parameters"] + animals
    rows = [[a] + [fmt(v, 3) for v in row] for a, row in zip(animals, cv["matrix"])]
    csv_rows = [[a] + [num(v) for v in row] for a, row in zip(animals, cv["matrix"])]
    return heads, rows, csv_rows


def _table5_rows(a: str, e: Mapping, et: Mapping | None, t: Mapping | None, pub) -> list[list]:
    """Animal ``a``'s Markdown rows of Table 5: the fit ``e``, then the fit with the truth
    parameters ``et``, the truth costs ``t`` and the article's row ``pub`` where known."""
    ratio = (e["c2"] / e["c1"]) if num(e.get("c1")) else None
    unc = e.get("unconstrained") or {}
    c2 = fmt(e.get("c2"), 3)
    if (e.get("at_bound") or {}).get("c2"):
        c2 += f" (unconstr. {fmt(unc.get('c2'), 3)})"

    def se(k):
        return f" ± {fmt(e[k + '_se'], 2)}" if num(e.get(k + "_se")) is not None else ""

    rows = [[a, f"{fmt(e.get('c1'), 3)}{se('c1')}", f"{c2}{se('c2')}",
             f"{fmt(e.get('c3'), 3)}{se('c3')}", fmt(ratio),
             fmt(e.get("rmse_pct")), fmt(e.get("rmse_w_per_kg")),
             fmt(e.get("force_rmse_rel_pct")), fmt(e.get("rmse_bleb_pct"))]]
    if et is not None:
        ratio_t = (et["c2"] / et["c1"]) if num(et.get("c1")) else None
        rows.append([f"{a} (truth parameters)", fmt(et.get("c1")), fmt(et.get("c2")),
                     fmt(et.get("c3")), fmt(ratio_t), fmt(et.get("rmse_pct")),
                     fmt(et.get("rmse_w_per_kg")), fmt(et.get("force_rmse_rel_pct")),
                     fmt(et.get("rmse_bleb_pct"))])
    if t is not None and all(k in t for k in ("c1", "c2", "c3")):
        rows.append([f"{a} (truth costs)", fmt(t["c1"]), fmt(t["c2"]), fmt(t["c3"]),
                     fmt(t["c2"] / t["c1"] if t["c1"] else None), "", "", "", ""])
    if pub:
        rows.append([f"{a} (article; c1, c2 in J kg⁻¹ m⁻¹)", fmt(pub[0]), fmt(pub[1]),
                     fmt(pub[2]), fmt(pub[1] / pub[0]), fmt(pub[3]), "", fmt(pub[4]), ""])
    return rows


def table5(r: Results) -> tuple[list, list, list]:
    """Energetics per animal beside the article's Table 5 (and, on virtual data, the truth
    costs and the fit made with the truth parameters)."""
    heads = ["animal", "c1 [J/kg]", "c2 [J/kg]", "c3 [W/kg]", "c2/c1", "P_met RMSE [%]",
             "P_met RMSE [W/kg]", "force RMSE_rel [%]", "post-bleb. RMSE [%]"]
    rows, csv_rows = [], []
    for a, e in r.ordered(r.energetics):
        pub = _published(lemaire2025.TABLE5, r, a)
        rows += _table5_rows(a, e, r.energetics_truth.get(a), r.truth.get(a), pub)
        csv_rows.append([a] + [num(e.get(k)) for k in (
            "c1", "c1_se", "c2", "c2_se", "c3", "c3_se", "rmse_pct", "rmse_w_per_kg",
            "force_rmse_rel_pct", "rmse_bleb_pct", "rmse_bleb_w_per_kg")]
            + (list(pub[:5]) if pub else [None] * 5))
    vals = [e for _, e in r.ordered(r.energetics)]
    if vals:
        col = lambda key: pm(*mean_sd(v.get(key) for v in vals))  # noqa: E731
        ratios = [v["c2"] / v["c1"] for v in vals
                  if num(v.get("c1")) and num(v.get("c2")) is not None]
        rows.append(["mean ± s.d.", col("c1"), col("c2"), col("c3"), pm(*mean_sd(ratios)),
                     col("rmse_pct"), col("rmse_w_per_kg"), col("force_rmse_rel_pct"),
                     col("rmse_bleb_pct")])
        art = _article_mean_row("article mean ± s.d. (9 animals; c1, c2 in J kg⁻¹ m⁻¹)",
                                lemaire2025.TABLE5, range(3), lambda j, v: fmt(v, 3))
        ratio = [row[1] / row[0] for row in lemaire2025.TABLE5.values()]
        rows.append(art + [f"{fmt(float(np.mean(ratio)))} ± {fmt(float(np.std(ratio, ddof=1)), 2)}",
                           published_pm("met_rmse_pct"), fmt(PUBLISHED["met_rmse_w"]),
                           pm(*mean_sd(row[4] for row in lemaire2025.TABLE5.values())),
                           fmt(PUBLISHED["bleb_rmse_pct"])])
    return heads, rows, csv_rows


def _article_condition(phase: str) -> str:
    """The article's activation fraction (Lemaire et al. 2019) and efficiency of one phase."""
    return (f"act. fraction {published_pm(f'activation_fraction_{phase}')} (2019); "
            f"efficiency {PUBLISHED[f'efficiency_{phase}']}")


def conditions_table(r: Results) -> tuple[list, list]:
    """Per condition, across animals: measured and predicted power, activation fraction and
    efficiency (:func:`.energetics_tables.across_animals`)."""
    res = [e for _, e in r.ordered(r.energetics)]
    if not res:
        return [], []
    heads = ["condition", "animals", "measured [W/kg]", "predicted [W/kg]",
             "activation fraction (model)", "activation fraction (measured)",
             "efficiency (model)", "article"]
    article = {f"{ph} 0.25 mm 2 Hz": _article_condition(ph) for ph in ("con", "ecc")}
    rows = []
    for c in across_animals(res):
        rows.append([c["condition"], c["n_animals"], pm(c["measured"], c["measured_sd"]),
                     pm(c["predicted"], c["predicted_sd"]),
                     pm(c["activation_fraction"], c["activation_fraction_sd"]),
                     pm(c["activation_fraction_measured"], c["activation_fraction_measured_sd"]),
                     pm(c["efficiency"], c["efficiency_sd"]), article.get(c["condition"], "")])
    return heads, rows


def summary_table(r: Results) -> tuple[list, list]:
    """This study's summary numbers beside the article's (docs/model.md §10)."""
    p = PUBLISHED
    ids = [d for _, d in r.ordered(r.identification)]
    ens = [e for _, e in r.ordered(r.energetics)]

    def ours(results, key):
        return pm(*mean_sd(x.get(key) for x in results))

    cv = r.crossval
    rows = [
        ["force–length fit RMSE [% F_max]", ours(ids, "static_rmse"), published_pm("static_rmse")],
        ["dynamic fit RMSE_rel [%]", ours(ids, "rmse_rel"), published_pm("dynamic_rmse")],
        ["cross-validation RMSE_rel, off-diagonal [%]",
         pm(cv.get("off_diagonal_mean"), cv.get("off_diagonal_sd")) if cv else
         "– (needs ≥ 2 animals)", published_pm("crossval")],
        ["metabolic RMSE [% of measured]", ours(ens, "rmse_pct"), published_pm("met_rmse_pct")],
        ["metabolic RMSE [W/kg]", ours(ens, "rmse_w_per_kg"), fmt(p["met_rmse_w"])],
        ["post-blebbistatin RMSE [%] / [W/kg]",
         f"{ours(ens, 'rmse_bleb_pct')} / {ours(ens, 'rmse_bleb_w_per_kg')}",
         f"{p['bleb_rmse_pct']} / {p['bleb_rmse_w']}"],
        ["force RMSE_rel of the metabolic trials [%]", ours(ens, "force_rmse_rel_pct"),
         pm(*mean_sd(v[4] for v in lemaire2025.TABLE5.values()))],
    ]
    cond = {c["condition"]: c for c in across_animals(ens)} if ens else {}
    for ph, lab in (("con", "concentric"), ("ecc", "eccentric")):
        c = cond.get(f"{ph} 0.25 mm 2 Hz")
        if c is None:
            continue
        rows.append([f"activation fraction, {lab} 0.25 mm 2 Hz (model / measured)",
                     f"{pm(c['activation_fraction'], c['activation_fraction_sd'])} / "
                     f"{pm(c['activation_fraction_measured'], c['activation_fraction_measured_sd'])}",
                     f"{published_pm(f'activation_fraction_{ph}')} (measured, Lemaire et al. 2019)"])
        rows.append([f"mechanical efficiency, {lab} 0.25 mm 2 Hz (model)",
                     pm(c["efficiency"], c["efficiency_sd"]), fmt(p[f"efficiency_{ph}"])])
    return ["quantity", "this study", "article"], rows
