"""Figures of the energetics (docs/model.md §7): the article's Fig. 3 and Fig. 4, and work loops.

* :func:`figure3` — for a few trials (by default :func:`figure3_trials`: isometric at a low
  and a high stimulation rate, a concentric and an eccentric sinusoid), the MTC length
  change, the measured and modelled force (normalised by F_max) and the modelled metabolic
  power split into cross-bridge (Eqn 11, dashed) and activation (Eqn 12, solid) parts;
  crosses mark the stimulus pulses.
* :func:`figure4` — predicted against measured mean metabolic power of the metabolic
  trials: a symbol per condition, a colour per animal, the across-animal mean per
  condition in black with error bars (s.d. across animals of the within-animal means),
  the identity line and each animal's RMSE (% of measured, pre-blebbistatin).
* :func:`work_loops` — force against MTC length over the first cycle of each metabolic
  condition, measured and modelled.

Drawn with matplotlib's Agg canvas (:func:`.figures.agg_figure`: no display, no global
backend switch) to PNG. Axes show mm and mN; the data stay SI.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..cost import rmse_rel
from ..parameters import Parameters
from ..simulation import simulate
from ..trial import Trial
from .energetics_tables import condition_label, condition_of
from .figures import agg_figure, agg_grid

MARKERS = ("o", "s", "v", "^", "D", "<", ">", "p", "h", "P", "X", "*")


# -- Fig. 3 ----------------------------------------------------------------------------------
def _nearest(trials: Sequence[Trial], key: str, target: float) -> Trial | None:
    have = [tr for tr in trials if tr.meta.get(key) is not None]
    if not have:
        return None
    return min(have, key=lambda tr: (abs(float(tr.meta[key]) - target), tr.name))


def figure3_trials(trials: Sequence[Trial]) -> list[Trial]:
    """The default trials of Fig. 3 from an animal's recordings.

    Isometric: the force–frequency trials with the stimulation rate nearest 30 Hz (low) and
    100 Hz (high; the protocol's standard rate). Dynamic: the concentric and eccentric
    sinusoid (mechanics-only) trials nearest 0.25 mm, 2 Hz — like the article, trials not
    used to fit c1–c3; without sinusoids, the pre-blebbistatin metabolic ones. Missing
    kinds are skipped; duplicates removed.
    """
    ff = [tr for tr in trials if tr.kind == "force_frequency"]
    picks = [_nearest(ff, "pulse_rate", 30.0), _nearest(ff, "pulse_rate", 100.0)]
    cyc = [tr for tr in trials if tr.kind == "sinusoid"] or \
        [tr for tr in trials if tr.kind == "metabolic" and not tr.blebbistatin]
    for phase in ("con", "ecc"):
        cand = [tr for tr in cyc if tr.meta.get("phase") == phase
                and tr.meta.get("amplitude") is not None and tr.meta.get("frequency") is not None]
        if cand:
            picks.append(min(cand, key=lambda tr: (abs(float(tr.meta["amplitude"]) - 0.25e-3) / 0.25e-3
                                                   + abs(float(tr.meta["frequency"]) - 2.0) / 2.0,
                                                   tr.name)))
    out, seen = [], set()
    for tr in picks:
        if tr is not None and tr.name not in seen:
            out.append(tr)
            seen.add(tr.name)
    return out


def _trapz(y, t) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def figure3(params: Parameters, trials: Sequence[Trial], out, *, mass: float | None = None,
            method: str = "collocation", title: str | None = None, dpi: int = 120) -> list[dict]:
    """Draw Fig. 3 for ``trials`` simulated with ``params`` (costs c1–c3 included) to ``out``.

    Parameters
    ----------
    params : the animal's parameters with the fitted costs.
    trials : the trials to show, one column each (see :func:`figure3_trials`).
    out : PNG path.
    mass : bundle mass [kg] for the efficiency (default ``params.mass``).
    method : integrator.

    Returns
    -------
    One dict per panel: trial, rmse_rel (Eqn 14 of the trial, % of F_max; None without
    measured force), activation_fraction (activation energy / total metabolic energy over
    the trial), efficiency (net work −∫F dl_MTC over the metabolic energy; None for
    isometric trials), metabolic_energy [J/kg].
    """
    if not trials:
        raise ValueError("figure3: no trials to draw")
    mass = params.mass if mass is None else float(mass)
    fig = agg_figure((3.6 * len(trials), 7.0))
    gs = fig.add_gridspec(3, len(trials), height_ratios=(0.6, 1.4, 1.0))
    stats = []
    for j, tr in enumerate(trials):
        r = simulate(params, tr, method)
        t = tr.t
        ax_l = fig.add_subplot(gs[0, j])
        ax_f = fig.add_subplot(gs[1, j], sharex=ax_l)
        ax_p = fig.add_subplot(gs[2, j], sharex=ax_l)
        ax_l.plot(t, (tr.l_mtc - params.l_mtc_opt) * 1e3, color="0.3", lw=0.9)
        ax_l.set_ylabel("l_MTC − l_MTC,opt [mm]" if j == 0 else "")
        if tr.force is not None:
            ax_f.plot(t, tr.force / params.F_max, color="0.65", lw=0.8, label="measured")
        ax_f.plot(t, r.force / params.F_max, color="k", lw=1.1, label="model")
        top = max(np.max(r.force), np.max(tr.force) if tr.force is not None else 0) / params.F_max
        ax_f.plot(tr.pulse_times, np.full(tr.pulse_times.shape, 1.05 * top + 0.02), "x",
                  color="k", ms=3, mew=0.8)
        ax_f.set_ylabel("F / F_max [-]" if j == 0 else "")
        p_cb = np.zeros_like(t) if tr.blebbistatin else r.p_cb
        ax_p.plot(t, p_cb, "k--", lw=1.0, label="cross-bridges")
        ax_p.plot(t, r.p_act, "k-", lw=1.0, label="(de)activation")
        ax_p.set_ylabel("P_met [W/kg]" if j == 0 else "")
        ax_p.set_xlabel("time [s]")
        for ax in (ax_l, ax_f):
            ax.tick_params(labelbottom=False)
        e_cb, e_act = _trapz(p_cb, t), _trapz(r.p_act, t)
        e_tot = e_cb + e_act
        cyclic = np.ptp(tr.l_mtc) > 1e-6
        work = -_trapz(r.force, tr.l_mtc) if cyclic else None
        eff = (work / mass / e_tot) if (cyclic and e_tot > 0) else None
        rm = rmse_rel([t], [r.force], [tr.force], params.F_max) if tr.force is not None else None
        frac = e_act / e_tot if e_tot > 0 else None
        stats.append(dict(trial=tr.name, rmse_rel=rm, activation_fraction=frac, efficiency=eff,
                          metabolic_energy=e_tot))
        head = f"{chr(65 + j)}: {tr.name}"
        sub = []
        if rm is not None:
            sub.append(f"RMSE {rm:.1f} %")
        if frac is not None:
            sub.append(f"act. {100 * frac:.0f} %")
        if eff is not None:
            sub.append(f"eff. {eff:.2f}")
        ax_l.set_title(head + "\n" + ", ".join(sub), fontsize=9)
        if j == 0:
            ax_f.legend(fontsize=7, loc="upper right")
            ax_p.legend(fontsize=7, loc="upper right")
    fig.suptitle(title or "Force and metabolic power (model)")
    fig.savefig(Path(out), dpi=dpi)
    return stats


# -- Fig. 4 ----------------------------------------------------------------------------------
def figure4(results: Sequence[Mapping], out, *, include_blebbistatin: bool = True,
            title: str | None = None, dpi: int = 120) -> Path:
    """Predicted against measured mean metabolic power (the article's Fig. 4) to ``out``.

    ``results`` are result dicts (``energetics_K.json``), one per animal. Each small symbol
    is one trial (symbol: condition, colour: animal; open after blebbistatin); with two or
    more animals, black symbols are the across-animal means per condition of the
    within-animal means, with horizontal/vertical error bars the
    s.d. across animals of measured/predicted; the coloured numbers are each animal's
    RMSE (% of measured, pre-blebbistatin trials; Table 5).
    """
    if not results:
        raise ValueError("figure4: no results to draw")
    # matplotlib is imported on the first figure: importing the package stays fast
    from matplotlib.lines import Line2D

    fig = agg_figure((7.5, 6.5))
    ax = fig.add_subplot(1, 1, 1)
    cmap = [f"C{i}" for i in range(10)]
    conds: dict[tuple, str] = {}
    per_cond: dict[tuple, list[tuple[float, float]]] = {}
    lo, hi = np.inf, -np.inf
    for i, res in enumerate(results):
        colour = cmap[i % len(cmap)]
        animal_means: dict[tuple, list[tuple[float, float]]] = {}
        for row in res.get("trials", []):
            if row.get("measured") is None or row.get("predicted") is None:
                continue
            if row.get("blebbistatin") and not include_blebbistatin:
                continue
            key = condition_of(row)
            if key not in conds:
                conds[key] = MARKERS[len(conds) % len(MARKERS)]
            m, p = float(row["measured"]), float(row["predicted"])
            ax.plot(m, p, conds[key], color=colour, ms=5, alpha=0.8,
                    mfc="none" if key[0] else colour)
            animal_means.setdefault(key, []).append((m, p))
            lo, hi = min(lo, m, p), max(hi, m, p)
        for key, v in animal_means.items():
            per_cond.setdefault(key, []).append(tuple(np.mean(np.array(v), axis=0)))
    for key, v in per_cond.items():
        if len(v) < 2:
            continue          # one animal: its own symbols say it all
        a = np.array(v)
        ax.errorbar(a[:, 0].mean(), a[:, 1].mean(), xerr=np.std(a[:, 0], ddof=1),
                    yerr=np.std(a[:, 1], ddof=1), fmt=conds[key], color="k", ms=9, capsize=2,
                    lw=0.8, zorder=5, mfc="white" if key[0] else "k")
    span = hi - lo if np.isfinite(hi - lo) and hi > lo else 1.0
    lims = (max(0.0, lo - 0.08 * span), hi + 0.08 * span)
    ax.plot(lims, lims, "k-", lw=0.8)
    ax.set_xlim(lims)
    ax.set_ylim(lims)
    ax.set_aspect("equal")
    ax.set_xlabel("measured P_met [W/kg]")
    ax.set_ylabel("predicted P_met [W/kg]")
    for i, res in enumerate(results):
        v = res.get("rmse_pct")
        txt = f"{res.get('animal')}: {v:.1f} %" if v is not None else f"{res.get('animal')}: –"
        ax.text(0.03, 0.97 - 0.045 * i, txt, transform=ax.transAxes, color=cmap[i % len(cmap)],
                fontsize=8, va="top")
    handles = [Line2D([], [], ls="none", marker=mk, color="k", mfc="none" if key[0] else "k",
                      label=condition_label(key)) for key, mk in conds.items()]
    ax.legend(handles=handles, loc="lower right", fontsize=7, title="condition",
              title_fontsize=7)
    ax.set_title(title or "Predicted against measured metabolic power", fontsize=10)
    out = Path(out)
    fig.savefig(out, dpi=dpi)
    return out


# -- work loops --------------------------------------------------------------------------------
def work_loops(result: Mapping, traces: Sequence, l_mtc_opt: float, out, *,
               title: str | None = None, dpi: int = 120) -> Path:
    """Force against MTC length over the first cycle, one panel per metabolic condition.

    ``result`` is the animal's result dict (for the conditions and work), ``traces`` the
    matching ``problems.energetics.CycleTrace`` list (same trials, same order); the first
    trial of each condition is drawn, measured in grey, model in black. Work per cycle is
    in µJ (positive: done by the muscle).
    """
    rows = result.get("trials", [])
    if len(rows) != len(traces) or any(r["name"] != c.trial for r, c in zip(rows, traces)):
        raise ValueError("work_loops: traces are not of the result's trials, in order")
    first: dict[tuple, int] = {}
    for i, r in enumerate(rows):
        first.setdefault(condition_of(r), i)
    fig, nrow, ncol = agg_grid(len(first), 4, (3.2, 3.0))
    for j, (key, i) in enumerate(first.items()):
        ax = fig.add_subplot(nrow, ncol, j + 1)
        c, r = traces[i], rows[i]
        x = (c.l_mtc - l_mtc_opt) * 1e3
        if c.force_measured is not None:
            ax.plot(x, c.force_measured * 1e3, color="0.65", lw=0.8, label="measured")
        ax.plot(x, c.force_model * 1e3, color="k", lw=1.1, label="model")
        ax.plot(x[0], c.force_model[0] * 1e3, "o", color="k", ms=3)
        w = c.work(c.force_model)
        txt = f"W model {w * 1e6:.2f} µJ"
        if c.force_measured is not None:
            txt += f"\nW measured {c.work(c.force_measured) * 1e6:.2f} µJ"
        ax.text(0.03, 0.97, txt, transform=ax.transAxes, fontsize=7, va="top")
        ax.set_title(condition_label(key), fontsize=9)
        ax.set_xlabel("l_MTC − l_MTC,opt [mm]")
        ax.set_ylabel("force [mN]")
        if j == 0:
            ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(title or f"Work loops, first cycle (animal {result.get('animal')})")
    out = Path(out)
    fig.savefig(out, dpi=dpi)
    return out
