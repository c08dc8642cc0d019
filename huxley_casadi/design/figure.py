"""The design figure: predicted standard errors of the log-parameters before and after the
recommended trials, and those trials' length and stimulus traces."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np


def design_figure(path, names: Sequence[str], se_before, se_after, trials, l_mtc_opt: float,
                  pulse_width: float, title: str = "") -> Path:
    """Write the figure to ``path`` (PNG or PDF by suffix): a bar chart of the predicted
    s.e. of each log-parameter (≈ relative s.e.) before and after, on a log scale, and per
    recommended trial its length change l_MTC − l_MTC,opt [mm] with the stimulus."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(trials)
    fig = plt.figure(figsize=(10, 3.2 + 1.9 * n))
    gs = fig.add_gridspec(1 + n, 1, height_ratios=[2.2] + [1.4] * n)
    ax = fig.add_subplot(gs[0])
    x = np.arange(len(names))
    ax.bar(x - 0.2, se_before, 0.4, label="before")
    ax.bar(x + 0.2, se_after, 0.4, label=f"after the {n} recommended trial(s)")
    ax.set_yscale("log")
    ax.set_xticks(x, [f"log {m}" for m in names], rotation=30, ha="right")
    ax.set_ylabel("predicted s.e. (log units)")
    ax.axhline(0.1, color="0.5", lw=0.8, ls=":")
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    for i, tr in enumerate(trials):
        a = fig.add_subplot(gs[1 + i])
        a.plot(tr.t, (tr.l_mtc - l_mtc_opt) * 1e3, color="C0", lw=1.2)
        a.set_ylabel("Δl_MTC [mm]", color="C0", fontsize=8)
        b = a.twinx()
        b.fill_between(tr.t, 0, tr.stim_at(tr.t, pulse_width), step="post", color="C3",
                       alpha=0.35, lw=0)
        b.set_ylim(0, 4)
        b.set_yticks([])
        a.set_title(f"{i + 1}. {tr.name}", fontsize=9, loc="left")
        a.set_xlim(tr.t[0], tr.t[-1])
        if i == n - 1:
            a.set_xlabel("t [s]")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
