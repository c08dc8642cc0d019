"""The bond-length grid of material points (docs/model.md §5, Eqn 9).

Material point ``j`` has bond length

    x_j = j·Δξ + k·l_CE − c,        k = s_opt / (2 h l_CE,opt)  [m⁻¹]

where ``c`` (the *anchor*, in units of h) fixes where the grid sits. Shifting the grid by
``m`` whole cells (point j takes the value of old point j − m, ``c → c + m·Δξ``) is exact:
it only relabels material points. Two uses:

* a **moving window** of fixed width ``[x_lo, x_hi]`` that the collocation integrator
  re-anchors by whole cells as the CE moves (few points, all of them where bridges live);
* a **fixed grid** covering the whole CE excursion of a trial (IDAS, and the reference in
  the convergence study): :meth:`BondGrid.covering`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Bridges live roughly on x ∈ [-0.5, 3] for the velocities of the experiments (docs/model.md §5),
#: but slow detachment beyond x = 1 (animal 5: g3 = 130 s⁻¹) carries them past 3.5 when
#: lengthening: x_hi = 3.5 gave 1.1e-2 F_max error, 4.5 gave 9.7e-4, 5.5 gives 5.5e-5
#: (sin 0.5 mm 3 Hz ecc). Below x_lo the collocation keeps leaving bridges exactly (its
#: reservoir), so x_lo only needs to lie below the kink at 0 (−8.5σ). Measured in
#: scripts/grid_convergence.py (docs/numerics.md, grid convergence).
DEFAULT_DXI = 0.05
DEFAULT_X_LO = -1.0
DEFAULT_X_HI = 5.5


@dataclass(frozen=True)
class BondGrid:
    """A uniform grid of ``n_points`` material points with spacing ``dxi`` (units of h).

    ``x_lo`` is the bond length of point 0 when the grid is anchored (``c = k l_CE − x_lo``).
    """

    dxi: float = DEFAULT_DXI
    x_lo: float = DEFAULT_X_LO
    x_hi: float = DEFAULT_X_HI

    def __post_init__(self):
        if not (self.dxi > 0 and math.isfinite(self.dxi)):
            raise ValueError(f"grid: dxi {self.dxi!r} must be a positive number")
        if not self.x_hi - self.x_lo >= 10 * self.dxi:
            raise ValueError(f"grid: extent [{self.x_lo}, {self.x_hi}] must span at least 10 cells")

    @property
    def n_points(self) -> int:
        return int(round((self.x_hi - self.x_lo) / self.dxi)) + 1

    @property
    def offsets(self) -> np.ndarray:
        """j·Δξ for j = 0 … n_points−1."""
        return self.dxi * np.arange(self.n_points)

    def anchor(self, l_ce: float, x_per_m: float) -> float:
        """The anchor c that puts point 0 at ``x_lo`` for CE length ``l_ce``."""
        return x_per_m * l_ce - self.x_lo

    @classmethod
    def covering(cls, l_ce_min: float, l_ce_max: float, x_per_m: float,
                 dxi: float = DEFAULT_DXI, x_lo: float = DEFAULT_X_LO,
                 x_hi: float = DEFAULT_X_HI) -> "BondGrid":
        """A fixed grid that keeps ``[x_lo, x_hi]`` covered for every l_CE in the range.

        Anchored at ``l_ce_max`` (point 0 at ``x_lo`` there); shortening moves the points to
        smaller x, so the grid extends to ``x_hi + k (l_ce_max − l_ce_min)``.
        """
        span = x_per_m * (l_ce_max - l_ce_min)
        n_cells = math.ceil((x_hi - x_lo + span) / dxi)
        return cls(dxi=dxi, x_lo=x_lo, x_hi=x_lo + n_cells * dxi)

