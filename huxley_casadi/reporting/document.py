"""The study report: ``report.md`` and ``report.html`` with figures and tables.

:func:`write_report` reads a study directory (:func:`.results.load_results`) and writes,
next to ``report.md``:

* ``figures/`` — Fig. 2 (force–length data and fit), the Table 4 heatmap
  (cross-validation), Fig. 3 (force traces and metabolic power, per animal, drawn by the
  energetics stage) and Fig. 4 (predicted against measured metabolic power), as PNG, in
  the article's order (each animal's work loops stay in ``energetics/``);
* ``tables/`` — the article's Tables 2 (static parameters), 3 (dynamic), 4 (cross-
  validation) and 5 (energetics), the starts and the recovery as CSV in SI units (units in
  the headers).

The report is built (:func:`build`) as a list of blocks (:mod:`.markup`: heading, text,
table, figure), one section after the other, rendered to Markdown and to one
self-contained HTML page (inline style, the figures embedded as base64 PNG, links to the
CSV files). Its first lines say in words what was fitted, how well, and, on virtual data,
whether each fit recovered the truth (:mod:`.recovery`); its comparisons with the article
name the article's source of each number (:mod:`.article`).

Every file is written atomically (a temporary file renamed over the old one,
:func:`huxley_casadi.records.atomic_write_text`), so an interrupted report leaves the
previous one whole. Result files that could not be read (:attr:`.results.Results.unreadable`)
are listed at the top of the report: what they held is missing from it.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path
from typing import Callable

from ..problems.settings import IdentifySettings
from ..records import atomic_write_text
from . import tables as tb
from ..parameters import Parameters
from .article import ARTICLE, crossval_spread
from .energetics_figures import figure4
from .figures import figure2, figure_crossval
from .formatting import animal_key, fmt, mean_sd, pm, write_csv
from .markup import Block, F, H, L, P, T, to_html, to_markdown
from .recovery import TOL_DYNAMIC, TOL_RMSE_PP, TOL_STATIC, WEAK_SE
from .results import Results, load_results

TITLE = "Huxley MTC model: study report"


def _atomic(path: Path, write: Callable[[Path], object]) -> Path:
    """``write(tmp)`` to a temporary file beside ``path`` (same suffix, so that
    Matplotlib's format follows it), then renamed to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _copy(src: Path, dst: Path) -> bool:
    if not src.exists():
        return False
    _atomic(dst, lambda tmp: shutil.copyfile(src, tmp))
    return True


def _mode_text(r: Results) -> str:
    o = r.state.get("options") or {}
    if not o:
        return "Options unknown (no study.json)."
    mode = "**quick** (reduced: a subset of the trials, fewer starts)" if o.get("quick") else "full"
    workers = (f"Dask scheduler {o['scheduler']}" if o.get("scheduler")
               else f"{o.get('workers')} worker process(es)")
    return (f"Mode: {mode}; animals {', '.join(r.animals)}; identification with "
            f"{o.get('starts')} dynamic and {o.get('static_starts')} static start(s), at most "
            f"{o.get('max_rounds')} static/dynamic rounds, {_procedure_text(o)}, "
            f"seed {o.get('seed')}; {workers}.")


def _procedure_text(o: dict) -> str:
    """How the identification ended (the joint fit or the alternation alone) and its
    stage 2's steps, from the study's options, as the identification applies them
    (:meth:`IdentifySettings.applied`; a study's options may lack the newer keys)."""
    spp = o.get("samples_per_step") or 1
    steps = (f"stage 2's sensitivity passes over up to {spp} samples per step" if spp > 1
             else "one collocation step per sample")
    a = IdentifySettings(joint=bool(o.get("joint", False)), joint_dxi=o.get("joint_dxi"),
                         max_rounds=o.get("max_rounds") or 0,
                         joint_single_pass=bool(o.get("joint_single_pass", False)),
                         refine_solver=o.get("refine_solver") or "ipopt").applied()
    if not a.joint:
        return f"the alternation alone, {steps}"
    if a.joint_dxi is None:
        how = "on the default grid"
    elif a.joint_single_pass:
        how = f"in one pass on Δξ = {a.joint_dxi:g} h ({a.refine_solver})"
    else:
        how = f"then again on Δξ = {a.joint_dxi:g} h ({a.refine_solver})"
    return f"then the joint fit of all parameters {how}, {steps}"


class _Report:
    """The blocks of a report being built, and the figure and table files written for it."""

    def __init__(self, r: Results, fig_dir: Path, tab_dir: Path):
        self.r, self.fig_dir, self.tab_dir = r, fig_dir, tab_dir
        self.blocks: list[Block] = []
        self.figs: list[Path] = []
        self.tabs: list[Path] = []

    def rel(self, p) -> str:
        return str(Path(p).relative_to(self.r.out))

    def add(self, *blocks: Block) -> None:
        self.blocks += blocks

    def figure(self, path: Path, caption: str) -> None:
        self.figs.append(Path(path))
        self.add(F(self.rel(path), caption))

    def table(self, table: tuple, caption: str, csv_name: str, csv_header=None) -> None:
        """A table ``(headers, rows, csv rows)`` of :mod:`.tables`: its block, and its CSV
        file ``tables/csv_name`` (``csv_header``, by default the table's headers)."""
        h, rows, csv_rows = table
        path = write_csv(self.tab_dir / csv_name, h if csv_header is None else csv_header,
                         csv_rows)
        self.tabs.append(path)
        self.add(T(h, rows, caption), P(f"CSV (SI units, full precision): {self.link(path)}"))

    def link(self, p) -> str:
        """A Markdown link to the file ``p`` of the study directory."""
        return f"[{self.rel(p)}]({self.rel(p)})"


def _cite(key: str) -> str:
    """An article number of :data:`.article.ARTICLE` in running text: ``5.1 ± 1.6 %, Table 3``."""
    return f"{ARTICLE[key].value()} %, {ARTICLE[key].source}"


def _in_brief(r: Results) -> list[str]:
    """The report's first lines, in plain words: what was fitted, how well, and (virtual
    data) whether the fits recovered the truth."""
    ids = [d for _, d in r.ordered(r.identification)]
    ens = [e for _, e in r.ordered(r.energetics)]
    n = len(ids)
    if not n:
        return ["No animal was identified in this study: there is nothing to report beyond "
                "the failures below."]
    lines = [f"Fitted: the model's static parameters (F_max, l_CE,opt, l_SEE,0, ε_PEE) of "
             f"{n} animal{'s' if n > 1 else ''} to their isometric force–length trials, then "
             f"its dynamic parameters (f1, g2, g3, τ_act, τ_deact, κ) to their sinusoid and "
             f"force–frequency trials (and ramps, where recorded)"
             + (", then the energy costs c1–c3 to the metabolic trials." if ens else ".")]
    how = (f"How well: the dynamic fits reproduce the measured force to RMSE_rel "
           f"{pm(*mean_sd(d.get('rmse_rel') for d in ids))} % of F_max (mean ± s.d. over the "
           f"animals, Eqn 14; the article: {_cite('dynamic_rmse')})")
    if ens:
        how += (f"; the metabolic power to {pm(*mean_sd(e.get('rmse_pct') for e in ens))} % "
                f"of the measured value (the article: {_cite('met_rmse_pct')})")
    lines.append(how + ".")
    ver = tb.verdicts(r)
    if ver:
        floor = [v.rmse_truth for _, _, v in ver if v.rmse_truth is not None]
        good = [a for a, _, v in ver if v.recovered]
        bad = [f"animal {a}, {v.text()}" for a, _, v in ver if not v.recovered]
        truth = (f"Virtual truth: the truth parameters fit the same trials to RMSE_rel "
                 f"{pm(*mean_sd(floor))} % (the noise floor). ")
        if not bad:
            truth += (f"Every fit recovered the truth: "
                      f"{'both animals' if len(good) == 2 else f'all {len(good)} animals' if len(good) > 2 else f'animal {good[0]}'} "
                      f"within {TOL_RMSE_PP:g} percentage points of the noise floor, static "
                      f"parameters within {100 * TOL_STATIC:g} %, dynamic within "
                      f"{100 * TOL_DYNAMIC:g} % of the truth (or along a weak direction the "
                      f"Fisher information names, see below).")
            lines.append("**" + truth + "**")
        else:
            truth += (f"{len(good)} of {len(ver)} fits recovered the truth. "
                      + "; ".join(bad)[0].upper() + "; ".join(bad)[1:] + ".")
            lines.append("**" + truth + "**")
    return lines


def _intro(b: _Report) -> None:
    r, st = b.r, b.r.state
    prov = st.get("provenance") or {}
    b.add(H(1, TITLE))
    b.add(*(P(line) for line in _in_brief(r)))
    b.add(P(f"Data: `{st.get('data', '?')}`"
            + (f" (the study ran on its subset `{st['work_data']}`)"
               if st.get("work_data") and st.get("work_data") != st.get("data") else "")
            + f". Written {time.strftime('%Y-%m-%d %H:%M')} by huxley_casadi "
            f"{prov.get('package_version', '?')} (CasADi {prov.get('casadi_version', '?')})."))
    b.add(P(_mode_text(r)))
    if (st.get("options") or {}).get("quick"):
        b.add(P("This is the **quick** study: the default procedure with one start per fit, "
                "on a subset of each animal's trials. Fewer trials constrain the dynamic "
                "parameters less than the whole recording (g2 the most, along the weak "
                "directions the verdicts name). Run without `--quick` for the full study."))
    if r.virtual:
        dp = r.data_provenance
        b.add(P(f"Virtual data: generated by {dp.get('generator', '?')} "
                f"{dp.get('generator_version', '')} (seed {dp.get('seed', '?')}), so the "
                f"truth parameters are known and the recovered ones are set against them. "
                f"The virtual animals' dynamic parameters are the article's Table 3, so "
                f"'article' rows are also the truth there."))
    if r.unreadable:
        b.add(H(2, "Unreadable result files"))
        b.add(P("These files could not be read; what they hold is missing from this report "
                "(rerun the study to redo them):"), L(r.unreadable))
    errs = st.get("errors") or []
    if errs:
        b.add(H(2, "Failures"))
        b.add(L(f"{'animal ' + str(e['animal']) + ': ' if e.get('animal') else ''}"
                f"{e['stage']} ({e['kind']}): {e['message']}" for e in errs))
    b.add(H(2, "Summary: this study against the article"))
    b.add(T(*tb.summary_table(r), "Each number is computed as the article computes it; the "
            "last column names where the article prints it (text or table: where the two "
            "differ, the table, whose column holds the animals' values). The within-animal "
            "repeat variation of the measured power is the yardstick of the metabolic RMSE: "
            "a model that predicts repeated trials alike cannot fit them closer."))


def _fig2_parameters(r: Results) -> tuple[dict, dict]:
    """The final parameters of each animal with checks, and the truth's (virtual data)."""
    params = {a: Parameters.from_dict(d["parameters"]) for a, d in r.identification.items()
              if a in r.checks and d.get("parameters")}
    truth = {}
    for a, t in r.truth.items():
        try:
            truth[a] = Parameters(**{k: float(v) for k, v in t.items() if k in Parameters.NAMES
                                     and v is not None})
        except (TypeError, ValueError):
            continue
    return params, truth


def _static(b: _Report) -> None:
    """Table 2 and Fig. 2."""
    r = b.r
    b.add(H(2, "Static parameters (the article's Table 2) and Fig. 2"))
    if r.identification:
        b.table(tb.table2(r), "Static parameters per animal (docs/model.md §8 step 1). RMSE "
                "of the passive and active window means in % of F_max: of the static fit "
                "(stage 1, the article's measure), and of the final parameters after the "
                "dynamic fit (those Fig. 2 draws). The article's Table 2 values are not in the "
                "copy of the article this package holds (docs/model.md §10).", "table2_static.csv", tb.TABLE2_CSV_HEADER)
    params, truth = _fig2_parameters(r)
    checks = {a: c for a, c in r.checks.items() if a in params}
    if checks:
        b.figure(_atomic(b.fig_dir / "fig2_force_length.png",
                         lambda p: figure2(checks, p, params, truth)),
                 "Fig. 2: isometric force–length data (filled circles: active, at the end "
                 "of the 100-Hz tetanus; open squares: passive, before the first pulse) and "
                 "the model with each animal's final parameters (the last RMSE column of "
                 "Table 2): its steady isometric force over a dense grid of lengths (solid), "
                 "with the simulated window means at the recorded lengths (open circles)"
                 + ("; dashed: the truth's model" if truth else "") + ".")


def _dynamic(b: _Report) -> None:
    """Table 3, the starts, identifiability and, on virtual data, the recovery."""
    r = b.r
    b.add(H(2, "Dynamic parameters (the article's Table 3)"))
    if r.identification:
        b.table(tb.table3(r), "Dynamic parameters per animal (docs/model.md §8 step 2) beside "
                "the article's values; RMSE_rel of Eqn 14 over the sinusoid and "
                "force–frequency trials (and ramps, where recorded).", "table3_dynamic.csv", tb.TABLE3_CSV_HEADER)
        b.add(H(3, "Starts"))
        b.table(tb.starts_table(r), "Each dynamic start: how its solver stopped (accepted "
                "and flagged: stopped before the convergence test, the result is used), "
                "iterations, RMSE_rel and wall time; the CSV keeps the solver's status code "
                "and message.", "starts.csv", tb.STARTS_CSV_HEADER)
        weak = tb.weak_directions(r)
        b.add(H(3, "Identifiability (Fisher information at the optimum)"))
        b.add(P("Combinations of log-parameters whose standard error exceeds 0.1 (about "
                "10 %): the data determine them poorly (the article suspects an "
                "f1–τ_act–κ redundancy)." if weak else
                "No parameter combination has a standard error above 0.1 in log units."))
        if weak:
            b.add(L(weak))
    if r.virtual and r.identification:
        b.add(H(3, "Recovered against truth (virtual data)"))
        b.table(tb.recovery_table(r), f"Recovered / truth − 1 in %, with the relative "
                f"standard error from the Fisher information in brackets. Acceptance: static "
                f"within {100 * TOL_STATIC:g} %, dynamic within {100 * TOL_DYNAMIC:g} % "
                f"(bold: outside; italic: outside, but along a weak direction of the Fisher "
                f"information and within {WEAK_SE:g} standard errors, which the verdict "
                f"names), and RMSE_rel within {TOL_RMSE_PP:g} percentage points of the "
                f"truth parameters' on the same trials ('RMSE_rel truth', the noise floor).",
                "recovery.csv", tb.RECOVERY_CSV_HEADER)
        b.add(P("Verdicts:"), L(f"animal {a}: {v.text()}" for a, _, v in tb.verdicts(r)))


def _crossval(b: _Report) -> None:
    """Table 4 and its heatmap."""
    cv = b.r.crossval
    b.add(H(2, "Cross-validation (the article's Table 4)"))
    if not cv:
        b.add(P("Not run: cross-validation needs at least two identified animals."
                if len(b.r.identification) < 2 else
                "Not run: no cross-validation result (`crossval/crossval.json`) in this "
                "study directory; rerun the study without --report-only to make it."))
        return
    sp = crossval_spread(cv["matrix"])
    b.table(tb.table4(cv), "RMSE_rel [% of the data animal's F_max] of each animal's dynamic "
            "trials (columns) simulated with each animal's dynamic parameters (rows), the "
            "data animal's static parameters kept; the diagonal is the own fit. Laid out as "
            "the article's Table 4; the last column is each parameter set's mean over the "
            "other animals' data.", "table4_crossval.csv")
    b.add(P(f"Mean over the parameter sets of these per-set means: {pm(sp['mean'], sp['sd'])} % "
            f"(mean ± s.d.); the article: {ARTICLE['crossval'].mean:g} % (s.d. "
            f"{ARTICLE['crossval'].sd:g} %), computed the same way (on its Table 4 this "
            f"gives 11.4 ± 2.8). For contrast, the s.d. over all off-diagonal entries is "
            f"{fmt(sp['entries_sd'])} % here (5.24 % on the article's Table 4)."))
    if cv.get("failures"):
        b.add(L(cv["failures"]))
    if cv.get("warnings"):
        b.add(P("The simulations warned:"), L(cv["warnings"]))
    b.figure(_atomic(b.fig_dir / "table4_crossval.png", lambda p: figure_crossval(cv, p)),
             "Table 4 as a heatmap: rows the parameter sets, columns the data.")


def _energetics(b: _Report) -> None:
    """Table 5, the per-condition table, each animal's Fig. 3, then Fig. 4."""
    r = b.r
    b.add(H(2, "Energetics (the article's Table 5), Fig. 3 and Fig. 4"))
    if not r.energetics:
        b.add(P("Not run: no energetics results (an animal needs metabolic trials with "
                "blebbistatin ones)."))
        return
    b.table(tb.table5(r), "c1, c2 [J kg⁻¹ per unit normalised flux], c3 [W kg⁻¹] ± standard "
            "error (c ≥ 0; the unconstrained value in brackets where c2 sits at 0); P_met "
            "RMSE over the pre-blebbistatin trials (as the article's Table 5). The article's "
            "c1, c2 use another normalisation: compare c2/c1 and c3.",
            "table5_energetics.csv", tb.TABLE5_CSV_HEADER)
    h, rows = tb.conditions_table(r)
    if rows:
        b.add(T(h, rows, "Per condition, across animals (mean ± s.d. of the within-animal "
                         "means); efficiency = net work / metabolic energy of the first "
                         "cycle."))
    for a in r.animals:
        dst = b.fig_dir / f"fig3_animal_{a}.png"
        if _copy(r.out / "energetics" / f"energetics_{a}_fig3.png", dst):
            b.figure(dst, f"Fig. 3, animal {a}: per trial, the MTC length change "
                          f"(Δl_MTC = l_MTC − l_MTC,opt), the measured and modelled force "
                          f"with the stimulus pulses, and the modelled metabolic power: total, "
                          f"cross-bridge cycling (Eqn 11) and (de)activation (Eqn 12). Each "
                          f"panel gives the trial's RMSE_rel, the share E_act/E_met of the "
                          f"modelled metabolic energy spent on (de)activation and, for "
                          f"cycles, the mechanical efficiency (net work / metabolic energy).")
    res = [e for _, e in r.ordered(r.energetics)]
    b.figure(_atomic(b.fig_dir / "fig4_metabolic.png", lambda p: figure4(
                 res, p, title="Fig. 4: predicted against measured metabolic power")),
             "Fig. 4: predicted against measured mean metabolic power of each metabolic "
             "trial; symbol: condition (after blebbistatin: a plus and a cross), "
             "colour: animal, with each animal's P_met RMSE (% of measured, "
             "pre-blebbistatin; Table 5) in its legend; large black symbols: the mean over "
             "animals per condition of the within-animal means, error bars the s.d. across "
             "animals of measured (horizontal) and predicted (vertical) power; the line is "
             "the identity.")


def _provenance(b: _Report) -> None:
    """Options, versions, wall times and where the files are."""
    r, st = b.r, b.r.state
    prov = st.get("provenance") or {}
    b.add(H(2, "Provenance and files"))
    tm = st.get("timings") or {}
    items = [f"options: `{json.dumps(st.get('options') or {}, sort_keys=True)}`",
             f"versions: huxley_casadi {prov.get('package_version', '?')}, CasADi "
             f"{prov.get('casadi_version', '?')}, NumPy {prov.get('numpy_version', '?')}, SciPy "
             f"{prov.get('scipy_version', '?')}, Python {prov.get('python_version', '?')}"]
    if tm:
        items.append("wall time: " + ", ".join(f"{k} {fmt(v, 4)} s" for k, v in tm.items()))
    for a, t in sorted((st.get("tasks") or {}).items(), key=lambda kv: animal_key(kv[0])):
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
                 + ", ".join(b.link(p) for p in b.tabs))
    b.add(L(items))


#: the report's sections, in order
SECTIONS = (_intro, _static, _dynamic, _crossval, _energetics, _provenance)


def build(r: Results, fig_dir: Path, tab_dir: Path) -> tuple[list[Block], list[Path], list[Path]]:
    """The report's blocks, and the figure and table files written for it."""
    b = _Report(r, fig_dir, tab_dir)
    for section in SECTIONS:
        section(b)
    return b.blocks, b.figs, b.tabs


def write_report(out) -> dict:
    """Write ``report.md``, ``report.html``, ``figures/`` and ``tables/`` in the study
    directory ``out``, each file atomically; returns ``dict(markdown, html, figures, tables,
    unreadable)`` (paths, and the result files left out as unreadable: ``"FILE: why"``)."""
    r = load_results(out)
    fig_dir, tab_dir = r.out / "figures", r.out / "tables"
    fig_dir.mkdir(exist_ok=True)
    tab_dir.mkdir(exist_ok=True)
    blocks, figs, tabs = build(r, fig_dir, tab_dir)
    md = atomic_write_text(r.out / "report.md", to_markdown(blocks))
    page = atomic_write_text(r.out / "report.html", to_html(blocks, TITLE, base=r.out))
    return dict(markdown=md, html=page, figures=[Path(p) for p in figs],
                tables=[Path(p) for p in tabs], unreadable=list(r.unreadable))
