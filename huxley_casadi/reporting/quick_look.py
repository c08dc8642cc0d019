"""Quick look at one recording: force, length and stimulus against time, and the work loop.

Drawn with matplotlib's Agg canvas (:func:`.figures.agg_figure`: no display, no global
backend switch) to PNG.
Axes show mN and mm for readability; the data stay SI.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..trial import Trial
from .figures import agg_figure


def _stimulus_steps(trial: Trial, pulse_width: float) -> tuple[np.ndarray, np.ndarray]:
    """Step outline of the stimulus blocks (docs/model.md §1) over the trial."""
    xs, ys = [trial.t[0]], [0.0]
    for on, off in trial.stimulus_intervals(pulse_width):
        xs += [on, on, off, off]
        ys += [0.0, 1.0, 1.0, 0.0]
    xs.append(trial.t[-1])
    ys.append(0.0)
    return np.array(xs), np.array(ys)


def quick_look(trial: Trial, out, *, title: str | None = None, pulse_width: float = 4e-3,
               dpi: int = 120) -> Path:
    """Write a PNG of ``trial``: force, length, stimulus against time, and the work loop.

    Parameters
    ----------
    trial : the recording (``force`` may be None: that panel is then left empty).
    out : PNG path.
    title : figure title (default: the trial's name and kind).
    pulse_width : stimulus block width [s] for the stimulus trace.
    """
    out = Path(out)
    fig = agg_figure((10.0, 6.0))
    gs = fig.add_gridspec(3, 2, width_ratios=(1.6, 1.0))
    ax_f = fig.add_subplot(gs[0, 0])
    ax_l = fig.add_subplot(gs[1, 0], sharex=ax_f)
    ax_s = fig.add_subplot(gs[2, 0], sharex=ax_f)
    ax_w = fig.add_subplot(gs[:, 1])
    t = trial.t
    l_mm = trial.l_mtc * 1e3
    if trial.force is not None:
        f_mN = trial.force * 1e3
        ax_f.plot(t, f_mN, lw=0.8, color="C0")
        ax_w.plot(l_mm, f_mN, lw=0.8, color="C0")
        ax_w.plot(l_mm[0], f_mN[0], "o", color="C1", ms=4, label="start")
        ax_w.legend(loc="best", fontsize=8)
    ax_f.set_ylabel("force [mN]")
    ax_l.plot(t, l_mm, lw=0.8, color="C2")
    ax_l.set_ylabel(r"$l_\mathrm{MTC}$ [mm]")
    xs, ys = _stimulus_steps(trial, pulse_width)
    ax_s.plot(xs, ys, lw=0.8, color="C3")
    ax_s.set_ylim(-0.1, 1.1)
    ax_s.set_ylabel("stimulus")
    ax_s.set_xlabel("time [s]")
    for ax in (ax_f, ax_l):
        ax.tick_params(labelbottom=False)
    ax_w.set_xlabel(r"$l_\mathrm{MTC}$ [mm]")
    ax_w.set_ylabel("force [mN]")
    ax_w.set_title("work loop", fontsize=10)
    bleb = ", blebbistatin" if trial.blebbistatin else ""
    fig.suptitle(title or f"trial {trial.name} ({trial.kind}{bleb})")
    fig.savefig(out, dpi=dpi)
    return out
