"""Figures of the energetics (docs/model.md §7): the article's Fig. 3 and Fig. 4, and work loops.

* :func:`figure3` — for a few trials (by default :func:`figure3_trials`: isometric at a low
  and a high stimulation rate, a concentric and an eccentric sinusoid), titled in words,
  the MTC length change, the measured and modelled force (normalised by F_max) with the
  stimulus pulses, and the modelled metabolic power: total, cross-bridge (Eqn 11, dashed)
  and activation (Eqn 12) parts; each panel gives the trial's RMSE_rel, the activation
  share E_act/E_met of its metabolic energy and, for cycles, the efficiency.
* :func:`figure4` — predicted against measured mean metabolic power of the metabolic
  trials: a symbol per condition, a colour per animal (its legend gives each one's RMSE, %
  of measured, pre-blebbistatin), the across-animal mean per condition in black with error
  bars (s.d. across animals of the within-animal means), the identity line.
* :func:`work_loops` — force against MTC length over the first cycle of each metabolic
  condition, measured and modelled, the work per cycle in each panel's title.

Each has a ``draw_*`` function returning the Figure (the tests measure its text); Fig. 3's
simulations are apart (:func:`figure3_panels`). Drawn with matplotlib's Agg canvas
(:func:`.figures.agg_figure`) to PNG. Axes show mm and mN; the data stay SI.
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
from .figures import DPI, LARGE, MAX_WIDTH_IN, SMALL, TITLE, style_axes, agg_figure, agg_grid, save
from .formatting import fixed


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


def trial_title(tr: Trial) -> str:
    """A trial in words: ``isometric, 30-Hz stimulation``, ``concentric sinusoid,
    0.25 mm, 2 Hz``, ``metabolic, eccentric, 0.25 mm, 2 Hz, blebbistatin``,
    ``shortening ramp, 1 mm, 40 mm/s``."""
    m = tr.meta
    bleb = ", blebbistatin" if tr.blebbistatin else ""
    if tr.kind == "ramp" and m.get("distance") is not None and m.get("speed") is not None:
        d = float(m["distance"])
        return (f"{'shortening' if d < 0 else 'lengthening'} ramp, {abs(d) * 1e3:g} mm, "
                f"{float(m['speed']) * 1e3:g} mm/s{bleb}")
    if tr.kind == "force_frequency" or (np.ptp(tr.l_mtc) < 1e-6 and m.get("pulse_rate")):
        return f"isometric, {float(m.get('pulse_rate', 0)):g}-Hz stimulation"
    phase = {"con": "concentric", "ecc": "eccentric"}.get(m.get("phase"), m.get("phase") or "")
    parts = []
    if m.get("amplitude") is not None:
        parts.append(f"{1e3 * float(m['amplitude']):g} mm")
    if m.get("frequency") is not None:
        parts.append(f"{float(m['frequency']):g} Hz")
    head = {"sinusoid": f"{phase} sinusoid", "metabolic": f"metabolic, {phase}"}.get(
        tr.kind, f"{tr.kind} {phase}".strip())
    return ", ".join([head] + parts) + bleb


def figure3_panels(params: Parameters, trials: Sequence[Trial], *, mass: float | None = None,
                   method: str = "collocation") -> list[dict]:
    """Simulate ``trials`` with ``params`` (costs c1–c3 included) for Fig. 3: one dict per
    trial with the traces (t [s], length change [mm], measured and modelled F/F_max,
    P_cb and P_act [W kg⁻¹], pulse times [s]), its title in words and its numbers (see
    :func:`figure3`)."""
    mass = params.mass if mass is None else float(mass)
    out = []
    for tr in trials:
        r = simulate(params, tr, method)
        t = tr.t
        p_cb = np.zeros_like(t) if tr.blebbistatin else np.asarray(r.p_cb)
        p_act = np.asarray(r.p_act)
        e_cb, e_act = _trapz(p_cb, t), _trapz(p_act, t)
        e_tot = e_cb + e_act
        cyclic = np.ptp(tr.l_mtc) > 1e-6
        work = -_trapz(r.force, tr.l_mtc) if cyclic else None
        eff = (work / mass / e_tot) if (cyclic and e_tot > 0) else None
        rm = rmse_rel([t], [r.force], [tr.force], params.F_max) if tr.force is not None else None
        out.append(dict(
            trial=tr.name, title=trial_title(tr), t=t,
            length=(tr.l_mtc - params.l_mtc_opt) * 1e3,
            force_measured=None if tr.force is None else tr.force / params.F_max,
            force_model=np.asarray(r.force) / params.F_max, p_cb=p_cb, p_act=p_act,
            pulse_times=np.asarray(tr.pulse_times),
            stats=dict(trial=tr.name, rmse_rel=rm,
                       activation_fraction=e_act / e_tot if e_tot > 0 else None,
                       efficiency=eff, metabolic_energy=e_tot)))
    return out


def _length_axis(ax, y) -> None:
    """The length panel: an isometric trace gets a fixed ±0.1 mm window around its value
    rounded to 0.1 mm (a 5-µm offset must not look like a signal), and no offset notation."""
    ax.ticklabel_format(axis="y", useOffset=False, style="plain")
    if np.ptp(y) < 0.01:
        c = float(np.round(np.mean(y), 1)) + 0.0
        ax.set_ylim(c - 0.1, c + 0.1)
        ax.set_yticks([c - 0.1, c, c + 0.1], [f"{v + 0.0:.1f}" for v in (c - 0.1, c, c + 0.1)])


def draw_figure3(panels: Sequence[Mapping], title: str | None = None):
    """Fig. 3 as a Figure from :func:`figure3_panels`: per trial (A, B, …; at most two to
    a row), the MTC length change, the measured and modelled normalised force with the
    stimulus pulses, and the modelled metabolic power (total, cross-bridge, activation)."""
    from matplotlib.lines import Line2D

    if not panels:
        raise ValueError("figure3: no trials to draw")
    n = len(panels)
    ncol = 1 if n == 1 else 2
    nrow = int(np.ceil(n / ncol))
    fig = agg_figure((5.4 if ncol == 1 else MAX_WIDTH_IN, 4.3 * nrow + 0.9))
    subs = np.atleast_1d(fig.subfigures(nrow, ncol, squeeze=False).ravel())
    for j, (p, sub) in enumerate(zip(panels, subs)):
        gs = sub.add_gridspec(3, 1, height_ratios=(0.7, 1.4, 1.1))
        ax_l = sub.add_subplot(gs[0])
        ax_f = sub.add_subplot(gs[1], sharex=ax_l)
        ax_p = sub.add_subplot(gs[2], sharex=ax_l)
        t = p["t"]
        ax_l.plot(t, p["length"], color="0.3", lw=0.9)
        _length_axis(ax_l, np.asarray(p["length"]))
        ax_l.set_ylabel(r"$\Delta l_\mathrm{MTC}$ [mm]")
        if p["force_measured"] is not None:
            ax_f.plot(t, p["force_measured"], color="0.65", lw=0.8)
        ax_f.plot(t, p["force_model"], color="k", lw=1.1)
        top = max(np.max(p["force_model"]),
                  np.max(p["force_measured"]) if p["force_measured"] is not None else 0.0)
        ax_f.plot(p["pulse_times"], np.full(p["pulse_times"].shape, 1.06 * top + 0.02), "|",
                  color="C3", ms=5, mew=0.9)
        ax_f.set_ylabel(r"$F\,/\,F_\mathrm{max}$")
        ax_p.plot(t, p["p_cb"] + p["p_act"], color="k", lw=1.2)
        ax_p.plot(t, p["p_cb"], "--", color="C0", lw=1.0)
        ax_p.plot(t, p["p_act"], "-", color="C1", lw=0.9)
        ax_p.set_ylabel(r"$P_\mathrm{met}$ [W kg$^{-1}$]")
        ax_p.set_xlabel("time [s]")
        for ax in (ax_l, ax_f):
            ax.tick_params(labelbottom=False)
        for ax in (ax_l, ax_f, ax_p):
            style_axes(ax)
        st = p["stats"]
        sub_txt = []
        if st.get("rmse_rel") is not None:
            sub_txt.append(rf"$\mathrm{{RMSE_{{rel}}}}$ {st['rmse_rel']:.1f} %")
        if st.get("activation_fraction") is not None:
            sub_txt.append(rf"$E_\mathrm{{act}}/E_\mathrm{{met}}$ {100 * st['activation_fraction']:.0f} %")
        if st.get("efficiency") is not None:
            sub_txt.append(f"efficiency {fixed(st['efficiency'], 2)}")
        sub.suptitle(f"{chr(65 + j)}: {p['title']}\n" + ", ".join(sub_txt), fontsize=LARGE)
    handles = [Line2D([], [], color="0.65", lw=0.8, label="force, measured"),
               Line2D([], [], color="k", lw=1.1, label="force, model"),
               Line2D([], [], ls="none", marker="|", color="C3", ms=6, mew=0.9,
                      label="stimulus pulses"),
               Line2D([], [], color="k", lw=1.2, label=r"$P_\mathrm{met}$, total (model)"),
               Line2D([], [], ls="--", color="C0", lw=1.0, label="cross-bridge cycling (Eqn 11)"),
               Line2D([], [], color="C1", lw=0.9, label="(de)activation (Eqn 12)")]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=SMALL,
               frameon=False)
    fig.suptitle(title or "Fig. 3: force and metabolic power (model)", fontsize=TITLE)
    return fig


def figure3(params: Parameters, trials: Sequence[Trial], out, *, mass: float | None = None,
            method: str = "collocation", title: str | None = None, dpi: int = DPI) -> list[dict]:
    """Draw Fig. 3 for ``trials`` simulated with ``params`` (costs c1–c3 included) to ``out``.

    Parameters
    ----------
    params : the animal's parameters with the fitted costs.
    trials : the trials to show, one block each (see :func:`figure3_trials`).
    out : PNG path.
    mass : bundle mass [kg] for the efficiency (default ``params.mass``).
    method : integrator.

    Returns
    -------
    One dict per panel: trial, rmse_rel (Eqn 14 of the trial, % of F_max; None without
    measured force), activation_fraction (activation energy / total metabolic energy over
    the trial, E_act/E_met), efficiency (net work −∫F dl_MTC over the metabolic energy; None
    for isometric trials), metabolic_energy [J/kg].
    """
    if not trials:
        raise ValueError("figure3: no trials to draw")
    panels = figure3_panels(params, trials, mass=mass, method=method)
    save(draw_figure3(panels, title), out, dpi)
    return [p["stats"] for p in panels]


# -- Fig. 4 ----------------------------------------------------------------------------------
#: Fig. 4's symbols: before blebbistatin round and angular shapes, after it a plus and a
#: cross, which none of those resembles
MARKERS_PRE = ("o", "s", "v", "^", "D", "p", "h", "<", ">")
MARKERS_BLEB = ("P", "X", "*", "d")


def _markers(results: Sequence[Mapping], include_blebbistatin: bool) -> dict[tuple, str]:
    """The symbol of every condition of ``results``, in first-appearance order."""
    conds: dict[tuple, str] = {}
    n_pre = n_bleb = 0
    for res in results:
        for row in res.get("trials", []):
            key = condition_of(row)
            if key in conds or (key[0] and not include_blebbistatin):
                continue
            if key[0]:
                conds[key] = MARKERS_BLEB[n_bleb % len(MARKERS_BLEB)]
                n_bleb += 1
            else:
                conds[key] = MARKERS_PRE[n_pre % len(MARKERS_PRE)]
                n_pre += 1
    return conds


def draw_figure4(results: Sequence[Mapping], *, include_blebbistatin: bool = True,
                 title: str | None = None):
    """Fig. 4 as a Figure (see :func:`figure4`)."""
    from matplotlib.lines import Line2D

    if not results:
        raise ValueError("figure4: no results to draw")
    fig = agg_figure((9.0, 6.6))
    gs = fig.add_gridspec(1, 2, width_ratios=(3.0, 1.25))
    ax = fig.add_subplot(gs[0])
    ax_key = fig.add_subplot(gs[1])
    ax_key.axis("off")
    colours = [f"C{i % 10}" for i in range(len(results))]
    conds = _markers(results, include_blebbistatin)
    per_cond: dict[tuple, list[tuple[float, float]]] = {}
    lo, hi = np.inf, -np.inf
    for res, colour in zip(results, colours):
        animal_means: dict[tuple, list[tuple[float, float]]] = {}
        for row in res.get("trials", []):
            key = condition_of(row)
            if row.get("measured") is None or row.get("predicted") is None or key not in conds:
                continue
            m, p = float(row["measured"]), float(row["predicted"])
            ax.plot(m, p, conds[key], color=colour, ms=6.5, alpha=0.85, mew=0.5,
                    mec="white" if not key[0] else colour)
            animal_means.setdefault(key, []).append((m, p))
            lo, hi = min(lo, m, p), max(hi, m, p)
        for key, v in animal_means.items():
            per_cond.setdefault(key, []).append(tuple(np.mean(np.array(v), axis=0)))
    means = False
    for key, v in per_cond.items():
        if len(v) < 2:
            continue          # one animal: its own symbols say it all
        means = True
        a = np.array(v)
        ax.errorbar(a[:, 0].mean(), a[:, 1].mean(), xerr=np.std(a[:, 0], ddof=1),
                    yerr=np.std(a[:, 1], ddof=1), fmt=conds[key], color="k", ms=10, capsize=2,
                    lw=0.8, zorder=5, mfc="k", mec="k" if key[0] else "white", mew=0.8)
    span = hi - lo if np.isfinite(hi - lo) and hi > lo else 1.0
    lims = (max(0.0, lo - 0.08 * span), hi + 0.08 * span)
    ax.plot(lims, lims, "k-", lw=0.8)
    ax.set_xlim(lims)
    ax.set_ylim(lims)
    ax.set_aspect("equal")
    ax.set_xlabel(r"measured $P_\mathrm{met}$ [W kg$^{-1}$]")
    ax.set_ylabel(r"predicted $P_\mathrm{met}$ [W kg$^{-1}$]")
    style_axes(ax)
    cond_handles = [Line2D([], [], ls="none", marker=mk, color="0.35", ms=6,
                           label=condition_label(key)) for key, mk in conds.items()]
    cond_handles.append(Line2D([], [], color="k", lw=0.8, label="identity"))
    if means:
        cond_handles.append(Line2D([], [], ls="-", marker="o", color="k", ms=8, lw=0.8,
                                   label="mean over animals ± s.d.\n(of the within-animal means)"))
    animal_handles = []
    for res, colour in zip(results, colours):
        v = res.get("rmse_pct")
        animal_handles.append(Line2D([], [], ls="none", marker="o", color=colour, ms=6,
                                     label=f"animal {res.get('animal')}: "
                                           f"{'–' if v is None else f'{v:.1f} %'}"))
    key = ax_key.legend(handles=cond_handles, loc="upper left", fontsize=SMALL,
                        title="condition", title_fontsize=SMALL, frameon=False,
                        alignment="left")
    ax_key.add_artist(key)
    ax_key.legend(handles=animal_handles, loc="lower left", fontsize=SMALL, alignment="left",
               title="animal: $P_\\mathrm{met}$ RMSE, % of\nmeasured (pre-blebbistatin)",
               title_fontsize=SMALL, frameon=False)
    ax.set_title(title or "Predicted against measured metabolic power", fontsize=TITLE)
    return fig


def figure4(results: Sequence[Mapping], out, *, include_blebbistatin: bool = True,
            title: str | None = None, dpi: int = DPI) -> Path:
    """Predicted against measured mean metabolic power (the article's Fig. 4) to ``out``.

    ``results`` are result dicts (``energetics_K.json``), one per animal. Each small symbol
    is one trial (symbol: condition, a plus and a cross after blebbistatin;
    colour: animal); with two or more animals, large black symbols are the across-animal
    means per condition of the within-animal means, with horizontal/vertical error bars the
    s.d. across animals of measured/predicted; the animals' legend gives each one's RMSE
    (% of measured, pre-blebbistatin trials; Table 5).
    """
    return save(draw_figure4(results, include_blebbistatin=include_blebbistatin, title=title),
                out, dpi)


# -- work loops --------------------------------------------------------------------------------
def _work_text(w) -> str:
    """Work per cycle [J] in µJ to 0.01 µJ (no "−0.00")."""
    return "–" if w is None else f"{fixed(w * 1e6, 2)} µJ"


def draw_work_loops(result: Mapping, traces: Sequence, l_mtc_opt: float,
                    title: str | None = None):
    """The work loops as a Figure (see :func:`work_loops`)."""
    from matplotlib.lines import Line2D

    rows = result.get("trials", [])
    if len(rows) != len(traces) or any(r["name"] != c.trial for r, c in zip(rows, traces)):
        raise ValueError("work_loops: traces are not of the result's trials, in order")
    first: dict[tuple, int] = {}
    for i, r in enumerate(rows):
        first.setdefault(condition_of(r), i)
    fig, nrow, ncol = agg_grid(len(first), 4, (2.6, 2.7) if len(first) > 1 else (4.0, 3.6))
    for j, (key, i) in enumerate(first.items()):
        ax = fig.add_subplot(nrow, ncol, j + 1)
        c = traces[i]
        x = (c.l_mtc - l_mtc_opt) * 1e3
        if c.force_measured is not None:
            ax.plot(x, c.force_measured * 1e3, color="0.65", lw=0.8)
        ax.plot(x, c.force_model * 1e3, color="k", lw=1.1)
        ax.plot(x[0], c.force_model[0] * 1e3, "o", color="k", ms=3)
        if key[0]:
            w_txt = "no cross-bridges (blebbistatin)"
        else:
            w_txt = f"W model {_work_text(c.work(c.force_model))}"
            if c.force_measured is not None:
                w_txt += f",\nmeasured {_work_text(c.work(c.force_measured))}"
        ax.set_title(f"{condition_label(key)}\n{w_txt}", fontsize=SMALL + 0.5)
        ax.set_xlabel(r"$\Delta l_\mathrm{MTC}$ [mm]")
        ax.set_ylabel(r"$F_\mathrm{SEE}$ [mN]")
        style_axes(ax)
    handles = [Line2D([], [], color="0.65", lw=0.8, label="measured"),
               Line2D([], [], color="k", lw=1.1, label="model"),
               Line2D([], [], ls="none", marker="o", color="k", ms=3, label="start of the cycle")]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=SMALL,
               frameon=False)
    fig.suptitle(title or f"Work loops, first cycle (animal {result.get('animal')}); "
                          f"W > 0: work done by the muscle", fontsize=TITLE)
    return fig


def work_loops(result: Mapping, traces: Sequence, l_mtc_opt: float, out, *,
               title: str | None = None, dpi: int = DPI) -> Path:
    """Force against MTC length over the first cycle, one panel per metabolic condition.

    ``result`` is the animal's result dict (for the conditions and work), ``traces`` the
    matching ``problems.energetics.CycleTrace`` list (same trials, same order); the first
    trial of each condition is drawn, measured in grey, model in black. Work per cycle is
    in µJ (positive: done by the muscle), in each panel's title.
    """
    return save(draw_work_loops(result, traces, l_mtc_opt, title), out, dpi)
