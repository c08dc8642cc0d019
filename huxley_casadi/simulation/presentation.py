"""A :class:`~.result.SimulationResult` for people: its one-line summary, a table (pandas
data frame, CSV file with the units in the header) and a figure of length, force,
activation and metabolic power against time.

The functions take the result's columns (:meth:`SimulationResult.columns`) and units
(:data:`.result.FIELDS`), so a field added to the result appears in the table and the CSV
without a change here. matplotlib and pandas are imported inside the functions that use
them: importing the package stays fast, and pandas stays optional (the ``dataframe``
extra).
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from ..records import write_csv

#: the printf format of a CSV cell: 10 significant digits, so a value read back is within
#: 5e-10 relative of the simulated one (far below the simulation's own accuracy), where
#: ``%.18e`` would write 25 characters of rounding noise per value
CSV_FORMAT = "%.10g"
#: the install hint of the optional pandas dependency
PANDAS_HINT = 'pip install "huxley_casadi[dataframe]"'


def header(name: str, unit: str) -> str:
    """A column's name with its unit, as the CSV header and ``to_dataframe(units=True)``
    write it: ``force [N]``."""
    return f"{name} [{unit}]"


def _si(value: float, unit: str) -> str:
    """``value`` [unit] with an SI prefix that keeps 1 to 3 digits before the point."""
    for factor, prefix in ((1e3, "k"), (1.0, ""), (1e-3, "m"), (1e-6, "µ"), (1e-9, "n")):
        if abs(value) >= factor:
            return f"{value / factor:.4g} {prefix}{unit}"
    return f"{value:.3g} {unit}"


def summary(trial: str, method: str, t: np.ndarray, force: np.ndarray) -> str:
    """The result's repr: trial, method, samples, duration and peak force (no arrays)."""
    n = int(np.size(t))
    duration = float(t[-1] - t[0]) if n else 0.0
    finite = force[np.isfinite(force)] if n else force
    peak = _si(float(np.max(finite)), "N") if np.size(finite) else "none"
    return (f"SimulationResult(trial={trial!r}, method={method!r}, samples={n}, "
            f"duration={_si(duration, 's') if duration else '0 s'}, peak force={peak})")


def dataframe(columns: Mapping[str, np.ndarray], units: Mapping[str, str], *,
              with_units: bool = False, attrs: Mapping | None = None):
    """A pandas DataFrame of ``columns`` (one row per sample); the units in
    ``DataFrame.attrs["units"]``, and in the column names if ``with_units``."""
    try:
        import pandas as pd     # (lazily: pandas is an optional dependency)
    except ImportError:
        raise ImportError(f"SimulationResult.to_dataframe needs pandas: {PANDAS_HINT}") from None
    names = {k: header(k, units[k]) if with_units else k for k in columns}
    df = pd.DataFrame({names[k]: np.asarray(v) for k, v in columns.items()})
    df.attrs.update(dict(attrs or {}), units={names[k]: units[k] for k in columns})
    return df


def write_table(path, columns: Mapping[str, np.ndarray], units: Mapping[str, str]) -> Path:
    """Write ``columns`` as CSV (header ``name [unit]``, cells :data:`CSV_FORMAT`)
    atomically, through :func:`records.write_csv`."""
    data = np.column_stack([np.asarray(v, dtype=float) for v in columns.values()])
    return write_csv(path, [header(k, units[k]) for k in columns], data.tolist(),
                     cell=lambda x: CSV_FORMAT % x)


def _min_span(ax, values: np.ndarray, span: float) -> None:
    """Widen the y range of ``ax`` to at least ``span`` around ``values``: a length held
    constant to within micrometres is drawn flat, not autoscaled into a signal."""
    lo, hi = float(np.nanmin(values)), float(np.nanmax(values))
    if hi - lo < span:
        mid = 0.5 * (lo + hi)
        ax.set_ylim(mid - 0.5 * span, mid + 0.5 * span)


def plot(r, trial=None):
    """A figure of ``r`` against time in four panels: CE length [mm]; force [mN] (F_SEE,
    F_CE, F_PEE; the measured force of ``trial`` if given); free Ca²⁺ γ and active state q
    (docs/model.md Eqns 5, 6; the stimulus pulses of ``trial`` if given); metabolic power
    [W kg⁻¹] (P_tot, P_cb, P_act, Eqns 11–13). Returns the matplotlib Figure (made with
    pyplot, so ``plt.show()`` and notebooks show it)."""
    import matplotlib.pyplot as plt     # (lazily: importing the package stays fast)

    fig, (ax_l, ax_f, ax_a, ax_p) = plt.subplots(4, 1, sharex=True, figsize=(8.5, 8.0),
                                                 layout="constrained")
    t = r.t
    ax_l.plot(t, r.l_ce * 1e3, color="C2", lw=1.0)
    _min_span(ax_l, r.l_ce * 1e3, 0.01 * float(np.nanmean(r.l_ce)) * 1e3)
    ax_l.ticklabel_format(axis="y", useOffset=False)
    ax_l.set_ylabel(r"$l_\mathrm{CE}$ [mm]")

    if trial is not None and trial.force is not None:
        ax_f.plot(trial.t, trial.force * 1e3, color="0.6", lw=0.8, label="measured")
    ax_f.plot(t, r.force * 1e3, color="C0", lw=1.2, label=r"$F_\mathrm{SEE}$ (model)")
    ax_f.plot(t, r.f_ce * 1e3, color="C1", lw=0.9, ls="--", label=r"$F_\mathrm{CE}$")
    ax_f.plot(t, r.f_pee * 1e3, color="C4", lw=0.9, ls=":", label=r"$F_\mathrm{PEE}$")
    ax_f.set_ylabel(r"$F$ [mN]")

    ax_a.plot(t, r.gamma, color="C3", lw=1.0, label=r"$\gamma$ (free Ca$^{2+}$)")
    ax_a.plot(t, r.q, color="C5", lw=1.0, ls="--", label=r"$q$ (active state)")
    if trial is not None and np.size(trial.pulse_times):
        # (ticks at the panel's foot, a tenth of its height whatever γ reaches)
        ax_a.vlines(trial.pulse_times, 0.0, 0.1, transform=ax_a.get_xaxis_transform(),
                    color="k", lw=0.6, label="stimulus pulses")
    ax_a.set_ylim(bottom=0.0)
    ax_a.set_ylabel(r"$\gamma$, $q$ [1]")

    ax_p.plot(t, r.p_tot, color="k", lw=1.2, label=r"$P_\mathrm{tot}$")
    ax_p.plot(t, r.p_cb, color="C0", lw=0.9, ls="--", label=r"$P_\mathrm{cb}$ (cross-bridges)")
    ax_p.plot(t, r.p_act, color="C3", lw=0.9, ls=":", label=r"$P_\mathrm{act}$ (Ca$^{2+}$ pumps)")
    ax_p.set_ylabel(r"$P_\mathrm{met}$ [W kg$^{-1}$]")
    ax_p.set_xlabel(r"$t$ [s]")
    for ax in (ax_f, ax_a, ax_p):
        # (beside the panel, never over the traces)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.suptitle(f"{r.trial} ({r.method})")
    return fig
