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
from .article import ARTICLE, crossval_spread, repeat_summary
from .energetics_tables import across_animals
from .formatting import fixed, fmt, mean_sd, num, pm, status_words
from .recovery import SYMBOL, TOL_DYNAMIC, TOL_RMSE_PP, TOL_STATIC, judge
from .results import Results

__all__ = ["ARTICLE", "SHOW", "SI_UNIT", "TOL_STATIC", "TOL_DYNAMIC", "TOL_RMSE_PP",
           "table2", "table3", "table4", "table5", "recovery_table", "starts_table",
           "conditions_table", "summary_table", "weak_directions", "static_rmse_final"]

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
TABLE2_CSV_HEADER.insert(len(STATIC) + 2, "RMSE final parameters [% F_max]")
RECOVERY_CSV_HEADER = (["animal"] + [f"{n} rel. error [1]" for n in (*STATIC, *DYNAMIC)]
                       + ["RMSE_rel fit [%]", "RMSE_rel truth [%]", "recovered", "verdict"])
STARTS_CSV_HEADER = ["animal", "start", "status", "status (words)", "accepted", "failed",
                     "iterations", "RMSE_rel [%]", "wall time [s]", "message"]
TABLE5_CSV_HEADER = ["animal", "c1 [J/kg]", "c1 s.e.", "c2 [J/kg]", "c2 s.e.", "c3 [W/kg]",
                     "c3 s.e.", "P_met RMSE [%]", "P_met RMSE [W/kg]", "force RMSE_rel [%]",
                     "post-bleb. RMSE [%]", "post-bleb. RMSE [W/kg]", "article c1 [J/kg/m]",
                     "article c2 [J/kg/m]", "article c3 [W/kg]", "article P_met RMSE [%]",
                     "article force RMSE [%]"]


def published(key: str) -> str:
    """The article's number :data:`ARTICLE` ``[key]`` as a cell, with its source."""
    return ARTICLE[key].text()


def _published(table: Mapping, r: Results, a):
    """The article's row for animal ``a`` — only on virtual-lab data, whose animals are the
    article's (a recording's animal 3 is not the article's animal 3)."""
    if not r.virtual or not str(a).isdigit():
        return None
    return table.get(int(a))


def _article_mean_row(label: str, table: Mapping, cols: Sequence[int], scale) -> list[str]:
    """Mean ± s.d. over the article's animals of the given columns of one of its tables
    (each column's values times ``scale(j)``)."""
    out = [label]
    for j in cols:
        out.append(pm(*mean_sd(row[j] * scale(j) for row in table.values())))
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


def static_rmse_final(r: Results, a) -> float | None:
    """RMSE [% F_max] of the passive and active window means of animal ``a``'s
    force–length trials with its final parameters (the points of Fig. 2, ``checks_K.json``),
    the static fit's measure (:class:`huxley_casadi.cost.WindowResidual`)."""
    pts = (r.checks.get(a) or {}).get("force_length") or []
    F_max = _val(r.identification.get(a) or {}, "F_max")
    d = [p[f"{k}_model"] - p[f"{k}_measured"] for p in pts for k in ("passive", "active")
         if num(p.get(f"{k}_model")) is not None and num(p.get(f"{k}_measured")) is not None]
    if not d or not F_max:
        return None
    return float(100.0 * np.sqrt(np.mean(np.square(d))) / F_max)


def _mean_row(label: str, names: Sequence[str], vals: Sequence[Sequence], extra) -> list[str]:
    """``mean ± s.d.`` over the animals of each parameter (display units), then the cells
    ``extra``."""
    cells = [label]
    for j, n in enumerate(names):
        cells.append(pm(*mean_sd(None if v[j] is None else v[j] * SHOW[n][1] for v in vals),
                        SHOW[n][2]))
    return cells + list(extra)


def table2(r: Results) -> tuple[list, list, list]:
    """Static parameters per animal (+ truth on virtual data), the RMSE of the static fit
    and that of the final parameters (Fig. 2): (md headers, md rows, csv rows)."""
    names = list(STATIC)
    heads = ["animal"] + [SHOW[n][0] for n in names] + ["RMSE, static fit [% F_max]",
                                                         "RMSE, final parameters [% F_max]"]
    rows, csv_rows, vals, fits, finals = [], [], [], [], []
    for a, d in r.ordered(r.identification):
        v = [_val(d, n) for n in names]
        fin = static_rmse_final(r, a)
        vals.append(v)
        fits.append(num(d.get("static_rmse")))
        finals.append(fin)
        rows.append(_parameter_row(a, names, v, fmt(d.get("static_rmse"))) + [fmt(fin)])
        t = r.truth.get(a)
        tv = [num(t.get(n)) for n in names] if t else [None] * len(names)
        if t:
            rows.append(_parameter_row(f"{a} (truth)", names, tv, "") + [""])
        csv_rows.append([a] + v + [num(d.get("static_rmse")), fin] + tv)
    if len(vals) >= 2:
        rows.append(_mean_row("mean ± s.d.", names, vals, [pm(*mean_sd(fits)),
                                                           pm(*mean_sd(finals))]))
    rows.append(["article"] + ["–"] * len(names) + [published("static_rmse"), ""])
    return heads, rows, csv_rows


def table3(r: Results) -> tuple[list, list, list]:
    """Dynamic parameters per animal beside the article's Table 3, with the mean ± s.d.
    over the animals of each, and the article's."""
    names = list(DYNAMIC)

    def article(a, vals):
        pub = _published(lemaire2025.TABLE3, r, a)
        if not pub:
            return [], [None] * 7
        return [_parameter_row(f"{a} (article)", names, pub[:6], fmt(pub[6], 2))], list(pub)

    heads, rows, csv_rows = _parameter_tables(r, names, "rmse_rel", article)
    vals = [[_val(d, n) for n in names] for _, d in r.ordered(r.identification)]
    if len(vals) >= 2:
        rows.append(_mean_row("mean ± s.d.", names, vals,
                              [pm(*mean_sd(d.get("rmse_rel")
                                           for _, d in r.ordered(r.identification)))]))
    art = _article_mean_row(f"article, mean ± s.d. ({len(lemaire2025.TABLE3)} animals)",
                            lemaire2025.TABLE3, range(6), lambda j: SHOW[names[j]][1])
    rows.append(art + [published("dynamic_rmse")])
    return heads + ["RMSE_rel [%]"], rows, csv_rows


def recovery_table(r: Results) -> tuple[list, list, list]:
    """Virtual data: recovered/truth − 1 [%] of every static and dynamic parameter, with
    the relative standard error from the Fisher information in brackets, the fit's
    RMSE_rel against the truth's on the same trials, and the verdict
    (:func:`.recovery.judge`: "recovered" or "not recovered: …")."""
    names = list(STATIC) + list(DYNAMIC)
    heads = (["animal"] + [f"{SYMBOL[n]} [%]" for n in names]
             + ["RMSE_rel fit [%]", "RMSE_rel truth [%]", "verdict"])
    rows, csv_rows = [], []
    for a, d, v in verdicts(r):
        cells = []
        for c in v.checks:
            cell = "–" if c.error is None else fmt(100 * c.error, 2)
            if c.se_log is not None:
                cell += f" (±{fmt(100 * c.se_log, 2)})"
            cells.append(cell if c.ok else (f"*{cell}*" if c.weak else f"**{cell}**"))
        short = ("not recovered" if not v.recovered else
                 "recovered (weak direction)" if any(c.weak and not c.ok for c in v.checks)
                 else "recovered")
        rows.append([a] + cells + [fmt(v.rmse_fit), fmt(v.rmse_truth), short])
        csv_rows.append([a] + [c.error for c in v.checks]
                        + [v.rmse_fit, v.rmse_truth, v.recovered, v.text()])
    return heads, rows, csv_rows


def verdicts(r: Results) -> list[tuple]:
    """``(animal, identification, Verdict)`` of every animal with a truth (virtual data)."""
    out = []
    for a in r.animals:
        d, t = r.identification.get(a), r.truth.get(a)
        if d is None or t is None:
            continue
        tr = ((r.checks.get(a) or {}).get("truth_dynamic") or {}).get("rmse_rel")
        out.append((a, d, judge(d, t, tr)))
    return out


def starts_table(r: Results) -> tuple[list, list, list]:
    """Every dynamic start of every animal: its status in words, iterations, RMSE_rel and
    wall time (the CSV keeps the solver's status code and message)."""
    heads = ["animal", "start", "status", "iterations", "RMSE_rel [%]", "wall time [s]"]
    rows, csv_rows = [], []
    for a, d in r.ordered(r.identification):
        for s in d.get("starts") or []:
            rows.append([a, s.get("index", "–"), status_words(s.get("status")),
                         s.get("iterations", "–"), fmt(s.get("rmse_rel")),
                         fmt(s.get("wall_time"), 2)])
            csv_rows.append([a, s.get("index"), s.get("status"), status_words(s.get("status")),
                             s.get("accepted"), s.get("failed"), s.get("iterations"),
                             num(s.get("rmse_rel")), num(s.get("wall_time")), s.get("message")])
    return heads, rows, csv_rows


def weak_directions(r: Results) -> list[str]:
    """The poorly determined parameter combinations at each animal's optimum (the static
    and the dynamic Fisher information; a direction both report is listed once)."""
    items = []
    for a in r.animals:
        d = r.identification.get(a) or {}
        seen = set()
        for key in ("static_fim", "fim"):
            for w in (d.get(key) or {}).get("weak_directions") or []:
                if (w.get("combination"), w.get("se")) in seen:
                    continue            # (the static and the dynamic FIM may be one)
                seen.add((w.get("combination"), w.get("se")))
                items.append(f"animal {a}: {w.get('combination')} determined to ± "
                             f"{fmt(w.get('se'), 2)} in log units (about ± "
                             f"{fmt(100 * (np.exp(num(w.get('se')) or 0.0) - 1), 2)} %)")
    return items


def table4(cv: Mapping) -> tuple[list, list, list]:
    """The cross-validation matrix in the article's layout (Table 4): each row one animal's
    parameter set, each column one animal's data, then the row's mean over the other
    animals' data (the article's per-set mean). ``crossval.json`` holds the transpose."""
    animals = list(cv["animals"])
    m = np.array([[np.nan if v is None else float(v) for v in row] for row in cv["matrix"]]).T
    spread = crossval_spread(m, parameters_in_columns=False)
    per_set = spread["per_set"] if len(spread["per_set"]) == len(animals) else [None] * len(animals)
    heads = ["parameters \\ data"] + animals + ["mean over the others' data"]
    rows = [[a] + [fixed(v, 2) for v in row] + [fixed(ps, 2)]
            for a, row, ps in zip(animals, m, per_set)]
    csv_rows = [[a] + [num(v) for v in row] + [num(ps)] for a, row, ps in zip(animals, m, per_set)]
    return heads, rows, csv_rows


def _table5_rows(a: str, e: Mapping, et: Mapping | None, t: Mapping | None, pub) -> list[list]:
    """Animal ``a``'s Markdown rows of Table 5: the fit ``e``, then the fit with the truth
    parameters ``et``, the truth costs ``t`` and the article's row ``pub`` where known."""
    ratio = (e["c2"] / e["c1"]) if num(e.get("c1")) else None
    unc = e.get("unconstrained") or {}

    def cost(k):
        s = num(e.get(k + "_se"))
        cell = pm(e.get(k), s) if s is not None else fmt(e.get(k))
        if k == "c2" and (e.get("at_bound") or {}).get("c2"):
            cell += f" (at 0; unconstrained {fmt(unc.get('c2'))})"
        return cell

    rows = [[a, cost("c1"), cost("c2"), cost("c3"), fmt(ratio),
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
        rows.append([f"{a} (article; c1, c2 in J kg⁻¹ m⁻¹)", fmt(pub[0], 2), fmt(pub[1], 2),
                     fmt(pub[2]), fmt(pub[1] / pub[0], 2), fmt(pub[3]), "", fmt(pub[4], 2), ""])
    return rows


def table5(r: Results) -> tuple[list, list, list]:
    """Energetics per animal beside the article's Table 5 (and, on virtual data, the truth
    costs and the fit made with the truth parameters)."""
    heads = ["animal", "c1 [J kg⁻¹]", "c2 [J kg⁻¹]", "c3 [W kg⁻¹]", "c2/c1",
             "P_met RMSE [% of measured]", "P_met RMSE [W kg⁻¹]", "force RMSE_rel [%]",
             "post-blebbistatin P_met RMSE [%]"]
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
        art = _article_mean_row(f"article, mean ± s.d. of Table 5 ({len(lemaire2025.TABLE5)} "
                                f"animals; c1, c2 in J kg⁻¹ m⁻¹)", lemaire2025.TABLE5,
                                range(3), lambda j: 1.0)
        ratio = [row[1] / row[0] for row in lemaire2025.TABLE5.values()]
        rows.append(art + [pm(*mean_sd(ratio)), ARTICLE["met_rmse_pct"].value(),
                           published("met_rmse_w"), ARTICLE["force_rmse_metabolic"].value(),
                           published("bleb_rmse_pct")])
    return heads, rows, csv_rows


def _article_condition(phase: str) -> str:
    """The article's activation fraction (Lemaire et al. 2019) and efficiency of one phase."""
    af, ef = ARTICLE[f"activation_fraction_{phase}"], ARTICLE[f"efficiency_{phase}"]
    return (f"activation fraction {af.value()} (measured, Lemaire et al. 2019); "
            f"efficiency {ef.value()} (model, text)")


def conditions_table(r: Results) -> tuple[list, list]:
    """Per condition, across animals: measured and predicted power, activation fraction and
    efficiency (:func:`.energetics_tables.across_animals`)."""
    res = [e for _, e in r.ordered(r.energetics)]
    if not res:
        return [], []
    heads = ["condition", "animals", "measured [W kg⁻¹]", "predicted [W kg⁻¹]",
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


def _ours(results, key) -> str:
    return pm(*mean_sd(x.get(key) for x in results))


def _isometric_shares(ens: Sequence[Mapping]) -> tuple[str, str]:
    """Mean ± s.d. over animals of the activation share of the modelled metabolic energy
    in Fig. 3's isometric panels at the low and the high stimulation rate."""
    low, high = [], []
    for e in ens:
        iso = [p for p in e.get("figure3") or [] if p.get("efficiency") is None
               and not str(p.get("trial", "")).startswith("met_")]
        if len(iso) >= 2:
            low.append(iso[0].get("activation_fraction"))
            high.append(iso[1].get("activation_fraction"))
    return pm(*mean_sd(low)), pm(*mean_sd(high))


def summary_table(r: Results) -> tuple[list, list]:
    """This study's summary numbers beside the article's, each computed as the article
    computes it and naming the article's source (text or table; :mod:`.article`)."""
    ids = [d for _, d in r.ordered(r.identification)]
    ens = [e for _, e in r.ordered(r.energetics)]
    A = ARTICLE
    cv = r.crossval
    if cv:
        sp = crossval_spread(cv["matrix"])
        cv_cell = (f"{pm(sp['mean'], sp['sd'])} (s.d. over all off-diagonal entries: "
                   f"{fmt(sp['entries_sd'])})")
    else:
        cv_cell = "– (needs ≥ 2 animals)" if len(ids) < 2 else "– (not run)"
    rep = repeat_summary(ens)

    def rep_cell(k):
        x = rep[k]
        return (f"{pm(x['mean'], x['sd'])} ({x['n']} animal(s) with repeats)" if x["n"]
                else "– (no repeated trials)")

    rows = [
        ["force–length fit RMSE [% F_max], static fit", _ours(ids, "static_rmse"),
         published("static_rmse")],
        ["dynamic fit RMSE_rel [%]", _ours(ids, "rmse_rel"), published("dynamic_rmse")],
        ["cross-validation RMSE_rel [%]: mean ± s.d. over the parameter sets of each set's "
         "mean over the other animals' data", cv_cell, published("crossval")],
        ["metabolic RMSE [% of measured], pre-blebbistatin", _ours(ens, "rmse_pct"),
         f"{published('met_rmse_pct')}; the text says {A['met_rmse_pct_text'].mean:g} "
         f"(s.d. {A['met_rmse_pct_text'].sd:g})"],
        ["metabolic RMSE [W kg⁻¹], pre-blebbistatin", _ours(ens, "rmse_w_per_kg"),
         published("met_rmse_w")],
        ["within-animal repeat variation of the measured P_met [W kg⁻¹], concentric "
         "0.25 mm 2 Hz (RMS difference from the repeats' mean)", rep_cell("con"),
         f"{published('repeat_con')}, {A['repeat_con'].n} animals"],
        ["within-animal repeat variation of the measured P_met [W kg⁻¹], post-blebbistatin",
         rep_cell("bleb"), f"{published('repeat_bleb')}, {A['repeat_bleb'].n} animals"],
        ["post-blebbistatin metabolic RMSE [% of measured]", _ours(ens, "rmse_bleb_pct"),
         published("bleb_rmse_pct")],
        ["post-blebbistatin metabolic RMSE [W kg⁻¹]", _ours(ens, "rmse_bleb_w_per_kg"),
         published("bleb_rmse_w")],
        ["force RMSE_rel of the metabolic trials [%]", _ours(ens, "force_rmse_rel_pct"),
         published("force_rmse_metabolic")],
    ]
    cond = {c["condition"]: c for c in across_animals(ens)} if ens else {}
    for ph, lab in (("con", "concentric"), ("ecc", "eccentric")):
        c = cond.get(f"{ph} 0.25 mm 2 Hz")
        if c is None:
            continue
        rows.append([f"activation fraction, {lab} 0.25 mm 2 Hz (model / measured)",
                     f"{pm(c['activation_fraction'], c['activation_fraction_sd'])} / "
                     f"{pm(c['activation_fraction_measured'], c['activation_fraction_measured_sd'])}",
                     published(f"activation_fraction_{ph}")])
        rows.append([f"mechanical efficiency, {lab} 0.25 mm 2 Hz (model)",
                     pm(c["efficiency"], c["efficiency_sd"]), published(f"efficiency_{ph}")])
    low, high = _isometric_shares(ens)
    if low != "–":
        rows.append(["activation share of the modelled metabolic energy, isometric, low / "
                     "high stimulation rate (Fig. 3 A / B)", f"{low} / {high}",
                     f"{A['activation_share_isometric_low'].value()} / "
                     f"{A['activation_share_isometric_high'].value()} (text, Fig. 3)"])
    return ["quantity", "this study", "article (source)"], rows
