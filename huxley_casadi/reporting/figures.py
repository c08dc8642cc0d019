"""The study report's own figures: Fig. 2 (force–length data and fit) and the Table 4 heatmap.

Drawn with matplotlib's Agg canvas (:func:`agg_figure`: no display, no global backend
switch, constrained layout so that no label leaves the canvas) to PNG; the energetics
figures (:mod:`.energetics_figures`) and the quick look (:mod:`.quick_look`) draw on the
same canvas. Each figure has a ``draw_*`` function that returns the
:class:`matplotlib.figure.Figure` (the tests measure its text) and a writer that saves it.
Sizes: at most :data:`MAX_WIDTH_IN` inches at :data:`DPI`, so that the report's page
(72 rem, about 1150 px) shows the PNG at its own size and 8-point text stays legible.
Axes show mm and mN; the data stay SI.

Fig. 2's model lines are dense curves, not lines through the recorded lengths: the
isometric steady state of the model (docs/model.md Eqns 1–4: F_SEE(l_MTC − l_CE) =
q̄ F_max f_isom(l_CE) + F_PEE(l_CE) + F_reg(l_CE)) over a fine grid of MTC lengths, with
q̄ = 0 for the passive force and, for the active force, the mean active state q̄ of the
tetanus plateau that makes the curve meet the simulated window means at the recorded
lengths (least squares; drawn as open symbols, so any mismatch shows).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping

import numpy as np

from .. import elements
from ..model import isometric_residual
from ..parameters import Parameters
from .formatting import animal_key

#: the widest figure [in] and the resolution [dpi] of the report's PNG files
MAX_WIDTH_IN, DPI = 10.4, 110
#: font sizes [pt]: tick labels, axis labels, panel titles, figure title
SMALL, MEDIUM, LARGE, TITLE = 8, 9, 9.5, 10.5


def agg_figure(size):
    """A matplotlib figure of ``size`` inches on its own Agg canvas (constrained layout)."""
    # matplotlib is imported on the first figure: importing the package stays fast
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def agg_grid(n: int, max_cols: int, panel: tuple[float, float]):
    """A figure for ``n`` panels of ``panel`` inches, at most ``max_cols`` to a row and at
    most :data:`MAX_WIDTH_IN` wide: ``(figure, rows, columns)``."""
    ncol = max(1, min(max_cols, n))
    nrow = int(math.ceil(n / ncol))
    w = min(panel[0] * ncol, MAX_WIDTH_IN)
    return agg_figure((w, panel[1] * nrow * w / (panel[0] * ncol))), nrow, ncol


def save(fig, path, dpi: int = DPI) -> Path:
    """Save ``fig`` to ``path`` (PNG or PDF by suffix)."""
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    return path


def style_axes(ax) -> None:
    ax.tick_params(labelsize=SMALL)
    ax.xaxis.label.set_size(MEDIUM)
    ax.yaxis.label.set_size(MEDIUM)


# -- Fig. 2 ----------------------------------------------------------------------------------
def isometric_force(P: Parameters, l_mtc, q: float) -> np.ndarray:
    """The model's steady isometric MTC force [N] at MTC lengths ``l_mtc`` [m] and constant
    active state ``q`` (docs/model.md Eqns 1–4, §6): the CE length balancing
    F_SEE(l_MTC − l_CE) = q F_max f_isom(l_CE) + F_PEE(l_CE) + F_reg(l_CE)
    (:func:`~huxley_casadi.model.isometric_residual`), by bisection."""
    l_mtc = np.atleast_1d(np.asarray(l_mtc, dtype=float))

    def resid(l_ce):
        return isometric_residual(P, l_mtc, l_ce, q)

    hi = l_mtc - P.l_see_slack                       # SEE slack: resid <= 0
    lo = l_mtc - elements.see_length(3.0 * P.F_max, P.F_max, P.l_see_slack, P.eps_see)
    for _ in range(48):
        mid = 0.5 * (lo + hi)
        pos = resid(mid) > 0
        lo, hi = np.where(pos, mid, lo), np.where(pos, hi, mid)
    l_ce = 0.5 * (lo + hi)
    return elements.see_force(l_mtc - l_ce, P.F_max, P.l_see_slack, P.eps_see)


def _plateau_q(P: Parameters, pts) -> float:
    """The active state q̄ in [0, 1] whose steady isometric force meets the simulated
    active window means ``active_model`` at the recorded lengths on average."""
    l = np.array([p["l_mtc"] for p in pts])
    y = np.array([p["active_model"] for p in pts])
    lo, hi = 0.0, 1.0              # the force grows with q: bisect on the mean residual
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if np.mean(isometric_force(P, l, mid) - y) < 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _curves(P: Parameters, pts, x_ref: float, span) -> dict:
    """Dense passive and active model curves [mN] over ``span`` (MTC lengths [m]),
    abscissa relative to ``x_ref`` [mm]."""
    l = np.linspace(*span, 160)
    q = _plateau_q(P, pts)
    return dict(x=(l - x_ref) * 1e3, active=isometric_force(P, l, q) * 1e3,
                passive=isometric_force(P, l, 0.0) * 1e3, q=q)


def draw_figure2(checks: Mapping[str, Mapping], params: Mapping[str, Parameters],
                 truth: Mapping[str, Parameters] | None = None):
    """Fig. 2 as a Figure: per animal, passive and active isometric force [mN] against the
    MTC length relative to the fitted l_MTC,opt [mm]; data (filled: active, open squares:
    passive), the fitted model as dense curves (solid), the simulated window means at the
    recorded lengths (small open circles), and the truth's curves (dashed) on virtual data.
    ``params``: the final parameters per animal (those of the checks)."""
    animals = sorted(checks, key=animal_key)
    if not animals:
        raise ValueError("figure2: no force–length checks to draw")
    fig, nrow, ncol = agg_grid(len(animals), 3, (3.45, 2.9) if len(animals) > 1 else (5.0, 3.6))
    truth = truth or {}
    for j, a in enumerate(animals):
        ax = fig.add_subplot(nrow, ncol, j + 1)
        pts = sorted(checks[a]["force_length"], key=lambda p: p["offset"])
        P = params[a]
        x_ref = P.l_mtc_opt
        lm = np.array([p["l_mtc"] for p in pts])
        pad = 0.15 * max(np.ptp(lm), 0.2e-3)
        span = (lm.min() - pad, lm.max() + pad)
        x = (lm - x_ref) * 1e3
        c = _curves(P, pts, x_ref, span)
        ax.plot(c["x"], c["active"], "-", color="C0", lw=1.3, label="model, active (fitted)")
        ax.plot(c["x"], c["passive"], "-", color="C2", lw=1.3, label="model, passive (fitted)")
        ax.plot(x, [p["active_model"] * 1e3 for p in pts], "o", ms=6, mfc="none", mec="C0",
                mew=0.8, label="model, simulated window means")
        ax.plot(x, [p["active_measured"] * 1e3 for p in pts], "o", color="k", ms=3.5,
                label="measured, active (end of the 100-Hz tetanus)")
        ax.plot(x, [p["passive_measured"] * 1e3 for p in pts], "s", color="k", ms=3.5,
                mfc="none", label="measured, passive (before the first pulse)")
        if a in truth:
            t = _curves(truth[a], checks[a].get("force_length_truth") or pts, x_ref, span)
            ax.plot(t["x"], t["active"], "--", color="C3", lw=0.9, label="model, truth")
            ax.plot(t["x"], t["passive"], "--", color="C3", lw=0.9)
        ax.set_title(f"animal {a}", fontsize=LARGE)
        ax.set_xlabel(r"$l_\mathrm{MTC} - l_\mathrm{MTC,opt}$ [mm]")
        ax.set_ylabel(r"force $F_\mathrm{SEE}$ [mN]")
        ax.set_ylim(bottom=0)
        style_axes(ax)
    handles, labels = fig.axes[0].get_legend_handles_labels()
    for ax in fig.axes[1:]:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="outside lower center", ncol=min(ncol, 2), fontsize=SMALL,
               frameon=False)
    fig.suptitle("Fig. 2: isometric force–length relation", fontsize=TITLE)
    return fig


def figure2(checks: Mapping[str, Mapping], path, params: Mapping[str, Parameters],
            truth: Mapping[str, Parameters] | None = None, dpi: int = DPI) -> Path:
    """Write Fig. 2 (:func:`draw_figure2`) to ``path``."""
    return save(draw_figure2(checks, params, truth), path, dpi)


# -- the Table 4 heatmap ----------------------------------------------------------------------
def draw_crossval(cv: Mapping):
    """Table 4 as a heatmap in the article's layout: rows the parameter sets, columns the
    data, RMSE_rel [% of the data animal's F_max] in each cell (``crossval.json`` holds
    the transpose: data in rows)."""
    from .article import crossval_spread

    animals = [str(a) for a in cv["animals"]]
    m = np.array([[np.nan if v is None else float(v) for v in row] for row in cv["matrix"]])
    sp = crossval_spread(m)
    mt = m.T
    n = len(animals)
    side = min(1.6 + 0.55 * n, 7.5)
    fig = agg_figure((side + 1.6, side + 0.4))
    ax = fig.add_subplot(1, 1, 1)
    im = ax.imshow(mt, cmap="viridis")
    ax.set_xticks(range(n), animals)
    ax.set_yticks(range(n), animals)
    ax.set_xlabel("data of animal")
    ax.set_ylabel("dynamic parameters of animal")
    vmax = np.nanmax(mt) if np.isfinite(mt).any() else 1.0
    for i in range(n):
        for j in range(n):
            v = mt[i, j]
            ax.text(j, i, "–" if not np.isfinite(v) else f"{v:.1f}", ha="center", va="center",
                    fontsize=SMALL if n <= 6 else SMALL - 1,
                    color="white" if np.isfinite(v) and v < 0.6 * vmax else "black")
    cb = fig.colorbar(im, ax=ax, shrink=0.85)
    cb.set_label(r"$\mathrm{RMSE_{rel}}$ [% $F_\mathrm{max}$]", size=MEDIUM)
    cb.ax.tick_params(labelsize=SMALL)
    head = "Cross-validation (Table 4)"
    if sp["mean"] is not None:
        sd = f" ± {sp['sd']:.1f}" if sp["sd"] is not None else ""
        head += (f"\nper parameter set, mean over the\nothers' data: {sp['mean']:.1f}{sd} %")
    ax.set_title(head, fontsize=MEDIUM)
    style_axes(ax)
    return fig


def figure_crossval(cv: Mapping, path, dpi: int = DPI) -> Path:
    """Write the Table 4 heatmap (:func:`draw_crossval`) to ``path``."""
    return save(draw_crossval(cv), path, dpi)
