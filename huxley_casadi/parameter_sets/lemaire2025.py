"""Lemaire et al. (2025) J Exp Biol 228: jeb249242 — published and virtual-animal values.

``TABLE3`` and ``TABLE5`` are the article's per-animal numbers (docs/model.md §10, article
units). ``VIRTUAL_STATIC`` is the static table of docs/experiment.md (not published; chosen
plausible). All dictionaries returned by :func:`virtual_animal` are in SI units.
"""
from __future__ import annotations

ANIMALS = tuple(range(1, 10))

#: Table 3: f1 [1/s], g2 [1/s], g3 [1/s], tau_act [s], tau_deact [s], kappa [-], RMSE [%]
TABLE3 = {
    1: (3.4e2, 1.6e4, 5.3e2, 0.036, 0.079, 0.26, 4.3),
    2: (1.4e3, 1.9e4, 3.9e3, 0.090, 0.053, 0.15, 5.5),
    3: (5.2e2, 7.8e4, 4.8e2, 0.034, 0.083, 0.40, 3.2),
    4: (7.2e2, 1.3e4, 4.6e2, 0.028, 0.070, 0.34, 6.2),
    5: (1.2e3, 1.6e3, 1.3e2, 0.022, 0.066, 0.79, 4.8),
    6: (5.3e2, 1.4e5, 6.2e2, 0.024, 0.083, 0.41, 8.7),
    7: (7.8e2, 1.1e4, 4.3e2, 0.024, 0.075, 0.35, 5.1),
    8: (6.4e2, 1.0e4, 4.9e2, 0.033, 0.064, 0.35, 4.1),
    9: (6.7e2, 1.2e4, 4.0e2, 0.032, 0.063, 0.40, 4.0),
}

#: Table 5: c1, c2 (article units, J kg⁻¹ m⁻¹), c3 [W/kg], P_met RMSE [%], force RMSE [%]
TABLE5 = {
    1: (0.16, 0.031, 159, 8.4, 4.4),
    2: (0.16, 0.13, 340, 3.7, 5.8),
    3: (0.19, 0.23, 93, 21.1, 8.9),
    4: (0.10, 0.060, 56, 20.8, 6.1),
    5: (0.38, 0.013, 48, 32.4, 10.7),
    6: (0.18, 0.037, 48, 5.6, 6.3),
    7: (0.14, 0.0030, 56, 9.1, 6.5),
    8: (0.18, 0.073, 53, 13.8, 7.3),
    9: (0.086, 0.13, 61, 41.3, 5.7),
}

#: docs/experiment.md static table: F_max [mN], l_CE,opt [mm], l_SEE,0 [mm], eps_PEE, fibre length at rest [mm]
VIRTUAL_STATIC = {
    1: (24, 6.1, 1.8, 0.55, 6.0),
    2: (21, 6.4, 2.2, 0.60, 6.5),
    3: (27, 5.9, 1.6, 0.50, 6.0),
    4: (19, 6.6, 2.5, 0.70, 6.4),
    5: (30, 6.0, 2.0, 0.45, 6.1),
    6: (23, 6.3, 1.9, 0.65, 6.2),
    7: (26, 6.2, 2.3, 0.50, 6.3),
    8: (22, 5.8, 1.7, 0.60, 5.9),
    9: (25, 6.5, 2.1, 0.55, 6.6),
}

#: Common factor applied to the published c1, c2 for the virtual animals (docs/experiment.md:
#: chosen so that the mean total metabolic power in the concentric 0.25 mm, 2 Hz condition
#: is about 20 W/kg: 20.004 W/kg noise-free at r_F = 0.7). Determined by
#: ``huxley-casadi lab --calibrate`` (scripts/make_virtual_lab.py) from the published values
#: and recorded in ``data/virtual_lab.h5``; see docs/data_format.md (virtual laboratory).
C12_FACTOR = 15.95


def _check(k: int) -> None:
    if k not in ANIMALS:
        raise ValueError(f"virtual animal {k!r}: must be one of 1..9")


def fibre_length_at_rest(k: int) -> float:
    """Fibre length at rest of virtual animal k [m]."""
    _check(k)
    return VIRTUAL_STATIC[k][4] * 1e-3


def virtual_animal(k: int, c12_factor: float | None = None) -> dict[str, float]:
    """Parameter values of virtual animal k in SI units (docs/experiment.md)."""
    _check(k)
    f1, g2, g3, ta, td, kappa, _ = TABLE3[k]
    fmax, lce, lsee, epee, _ = VIRTUAL_STATIC[k]
    c1, c2, c3, _, _ = TABLE5[k]
    factor = C12_FACTOR if c12_factor is None else c12_factor
    return dict(
        f1=f1, g2=g2, g3=g3, tau_act=ta, tau_deact=td, kappa=kappa,
        F_max=fmax * 1e-3, l_ce_opt=lce * 1e-3, l_see_slack=lsee * 1e-3, eps_pee=epee,
        l_pee_slack=lce * 1e-3,
        c1=c1 * factor, c2=c2 * factor, c3=float(c3),
    )
