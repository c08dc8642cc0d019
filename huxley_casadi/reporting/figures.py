"""The study report's own figures: Fig. 2 (force–length data and fit) and the Table 4 heatmap.

Drawn with matplotlib's Agg canvas (:func:`agg_figure`: no display, no global backend
switch) to PNG; the energetics figures (:mod:`.energetics_figures`) and the quick look
(:mod:`.quick_look`) draw on the same canvas. Axes show mm and mN; the data stay SI.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping

import numpy as np

from ..problems import crossval
from .formatting import animal_key


def agg_figure(size):
    """A matplotlib figure of ``size`` inches on its own Agg canvas (constrained layout)."""
    # matplotlib is imported on the first figure: importing the package stays fast
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def agg_grid(n: int, max_cols: int, panel: tuple[float, float]):
    """A figure for ``n`` panels of ``panel`` inches, at most ``max_cols`` to a row:
    ``(figure, rows, columns)``."""
    ncol = min(max_cols, n)
    nrow = int(math.ceil(n / ncol))
    return agg_figure((panel[0] * ncol, panel[1] * nrow)), nrow, ncol


def figure2(checks: Mapping[str, Mapping], path, dpi: int = 110) -> Path:
    """Fig. 2: per animal, passive and active isometric force [mN] against the MTC length
    relative to the fitted l_MTC,opt [mm]: data (symbols) and the fitted model (lines;
    dashed: the truth model, on virtual data)."""
    animals = sorted(checks, key=animal_key)
    if not animals:
        raise ValueError("figure2: no force–length checks to draw")
    fig, nrow, ncol = agg_grid(len(animals), 3, (3.4, 2.8))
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
    m = np.array([[np.nan if v is None else float(v) for v in row] for row in cv["matrix"]])
    obj = crossval.CrossValidation(animals=list(cv["animals"]), matrix=m,
                                   failures=list(cv.get("failures") or []))
    return crossval.heatmap(obj, path)
