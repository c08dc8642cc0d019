"""The article's summary numbers, each with where it is printed, and ours computed the same way.

Lemaire et al. (2025) print some numbers twice, and not always alike: the metabolic RMSE
is 20.3 % (s.d. 12.6 %) in the text but 17.4 ± 12.8 % as the mean ± s.d. of Table 5's
column. A comparison therefore names its source (:class:`Published`: ``"text"`` or
``"Table N"``) and uses one source per quantity; where a table holds the animals' values,
the table is the source (the force RMSE and the metabolic RMSE both come from Table 5).

Computed as the article computes them:

* cross-validation (Table 4; docs/model.md §10): for each parameter set, the mean RMSE_rel
  over the *other* animals' data; then the mean and s.d. of these nine means
  (:func:`crossval_spread`) — the article's "11.4 % (s.d. 2.8 %)", which
  :data:`TABLE4` reproduces (11.43, 2.77). The s.d. over all 72 off-diagonal entries is
  another, larger number (5.24 on Table 4);
* within-animal repeat variation of the measured metabolic power (:func:`repeat_variation`):
  per animal, the RMS difference of the repeated trials from their mean, for the concentric
  0.25 mm, 2 Hz condition and for the post-blebbistatin trials (concentric and eccentric
  pooled, as the model does not distinguish them); then the mean and s.d. across animals
  with repeats: the article's 1.8 (s.d. 1.7) and 1.2 (s.d. 0.7) W kg⁻¹, the yardstick of
  the metabolic RMSE.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

from ..parameter_sets import lemaire2025
from .formatting import fmt, mean_sd, num, pm


@dataclass(frozen=True)
class Published:
    """One published number: ``mean`` (s.d. ``sd``), printed in ``source``."""

    mean: float
    sd: float | None
    source: str             # "text", "Table 5", "Lemaire et al. 2019", ...
    n: int | None = None    # animals behind it, where the article says
    digits: int | None = None   # computed from a table: shown to these digits

    def value(self) -> str:
        """``mean ± s.d.`` as printed (a number of the text) or to :attr:`digits`."""
        if self.digits is not None:
            return pm(self.mean, self.sd, self.digits)
        m = fmt(self.mean, len(f"{abs(self.mean):g}".replace(".", "").lstrip("0")) or 1)
        return m if self.sd is None else f"{m} ± {self.sd:g}"

    def text(self) -> str:
        """:meth:`value`, then its source in brackets."""
        return f"{self.value()} ({self.source})"


def _column(table: Mapping, j: int, source: str, digits: int) -> Published:
    """Mean ± s.d. over the article's animals of column ``j`` of one of its tables."""
    m, s = mean_sd(row[j] for row in table.values())
    return Published(m, s, source, n=len(table), digits=digits)


#: the article's Table 4: RMSE_rel [%] of each parameter set (rows, animals 1–9) on each
#: animal's data (columns)
TABLE4 = np.array([
    [4.3, 9.4, 3.5, 11.4, 16.0, 12.4, 10.6, 6.3, 6.9],
    [8.5, 5.5, 7.4, 15.0, 14.8, 16.6, 13.6, 5.7, 6.5],
    [4.7, 8.4, 3.2, 11.9, 14.6, 13.6, 11.5, 5.2, 5.7],
    [10.3, 13.3, 10.0, 6.2, 22.6, 9.0, 5.1, 10.7, 11.7],
    [15.5, 14.4, 12.4, 24.6, 4.8, 27.1, 25.1, 14.2, 12.0],
    [9.6, 13.6, 9.5, 7.1, 22.2, 8.7, 5.3, 10.6, 11.6],
    [11.5, 14.6, 11.3, 6.7, 23.6, 8.9, 5.1, 12.2, 13.1],
    [6.2, 6.6, 4.6, 12.8, 13.8, 15.0, 12.5, 4.1, 4.2],
    [6.7, 6.6, 4.9, 13.2, 13.2, 15.7, 13.2, 4.2, 4.0],
])

#: the article's numbers the report holds its own against
ARTICLE = dict(
    static_rmse=Published(2.3, 0.8, "text", 9),
    dynamic_rmse=_column(lemaire2025.TABLE3, 6, "Table 3", 2),
    crossval=Published(11.4, 2.8, "text; Table 4 by the same computation", 9),
    met_rmse_pct=_column(lemaire2025.TABLE5, 3, "Table 5", 3),
    met_rmse_pct_text=Published(20.3, 12.6, "text", 9),
    met_rmse_w=Published(4.3, 2.6, "text", 9),
    force_rmse_metabolic=_column(lemaire2025.TABLE5, 4, "Table 5", 2),
    bleb_rmse_pct=Published(27.0, 14.0, "text", 9),
    bleb_rmse_w=Published(1.7, 0.7, "text", 9),
    repeat_con=Published(1.8, 1.7, "text", 7),
    repeat_bleb=Published(1.2, 0.7, "text", 9),
    activation_fraction_con=Published(0.37, 0.07, "Lemaire et al. 2019, measured"),
    activation_fraction_ecc=Published(0.56, 0.17, "Lemaire et al. 2019, measured"),
    efficiency_con=Published(0.15, None, "text, Fig. 3"),
    efficiency_ecc=Published(-0.13, None, "text, Fig. 3"),
    activation_share_isometric_low=Published(0.37, None, "text, Fig. 3A"),
    activation_share_isometric_high=Published(0.30, None, "text, Fig. 3B"),
)


def crossval_spread(matrix, parameters_in_columns: bool = True) -> dict:
    """The article's cross-validation summary of a square RMSE_rel matrix: per parameter
    set, the mean over the other animals' data (off-diagonal; NaN entries left out); then
    the mean and sample s.d. of these means. Also the mean and s.d. over all off-diagonal
    entries, for contrast.

    ``parameters_in_columns``: the study's ``crossval.json`` has the data in rows and the
    parameter sets in columns; the article's Table 4 has them the other way round.
    """
    m = np.array(matrix, dtype=float)
    if not parameters_in_columns:
        m = m.T
    n = m.shape[0]
    off = ~np.eye(n, dtype=bool)
    per_set = [float(np.nanmean(m[:, j][off[:, j]])) for j in range(n)
               if np.isfinite(m[:, j][off[:, j]]).any()]
    vals = m[off][np.isfinite(m[off])]
    return dict(per_set=per_set,
                mean=float(np.mean(per_set)) if per_set else None,
                sd=float(np.std(per_set, ddof=1)) if len(per_set) > 1 else None,
                entries_mean=float(np.mean(vals)) if vals.size else None,
                entries_sd=float(np.std(vals, ddof=1)) if vals.size > 1 else None)


def _rms_from_mean(values: Sequence[float]) -> float | None:
    v = np.array([x for x in (num(u) for u in values) if x is not None])
    return float(np.sqrt(np.mean((v - v.mean()) ** 2))) if v.size >= 2 else None


def _is_reference_con(row: Mapping) -> bool:
    c = row.get("condition") or {}
    return (not row.get("blebbistatin") and c.get("phase") == "con"
            and num(c.get("amplitude")) is not None and abs(float(c["amplitude"]) - 0.25e-3) < 1e-9
            and num(c.get("frequency")) is not None and abs(float(c["frequency"]) - 2.0) < 1e-9)


def repeat_variation(result: Mapping) -> dict:
    """One animal's within-animal variation of the measured metabolic power [W kg⁻¹]: the
    RMS difference from their mean of its concentric 0.25 mm, 2 Hz trials (``con``) and of
    its post-blebbistatin trials (``bleb``); None without two such trials."""
    rows = result.get("trials") or []
    con = [r.get("measured") for r in rows if _is_reference_con(r)]
    bleb = [r.get("measured") for r in rows if r.get("blebbistatin")]
    return dict(con=_rms_from_mean(con), bleb=_rms_from_mean(bleb),
                n_con=len(con), n_bleb=len(bleb))


def repeat_summary(results: Iterable[Mapping]) -> dict:
    """Across animals: mean, s.d. and number of animals of :func:`repeat_variation`'s
    ``con`` and ``bleb`` (the animals with repeats)."""
    per = [repeat_variation(r) for r in results]
    out = {}
    for k in ("con", "bleb"):
        v = [p[k] for p in per if p[k] is not None]
        m, s = mean_sd(v)
        out[k] = dict(mean=m, sd=s, n=len(v))
    return out
