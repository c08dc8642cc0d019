"""Cross-bridge attachment and detachment rates f(x), g(x) (docs/model.md §5).

The piecewise-linear shapes of Huxley (1957), with the extra detachment rate ``g3`` for
``x > 1``, convolved with a Gaussian of standard deviation ``sigma``; the closed forms below
are those of docs/model.md §5. Every function accepts CasADi symbols or numpy arrays. Rates are in
s⁻¹ for the bond length ``x`` normalised by ``h``.
"""
from __future__ import annotations

import numpy as np

from ._math import Phi, phi


def normals(x, sigma):
    """(Φ(a), Φ(b), φ(a), φ(b)) with a = x/σ, b = (x − 1)/σ: the pieces of both rates."""
    a = x / sigma
    b = (x - 1.0) / sigma
    return Phi(a), Phi(b), phi(a), phi(b)


def rates_from_normals(x, nrm, f1, g1, g2, g3, sigma):
    """f(x), g(x) of docs/model.md §5 from precomputed ``normals(x, sigma)``.

        f(x) = f1 · [x (Φ(a) − Φ(b)) + σ (φ(a) − φ(b))]
        g(x) = g2 (1 − Φ(a)) + g1 (x Φ(a) + σ φ(a)) + g3 Φ(b)

    Splitting the normals out lets an integrator that knows some of them are exactly 0 or
    1 (far from the kinks at x = 0 and x = 1) skip their evaluation.
    """
    Pa, Pb, pa, pb = nrm
    f = f1 * (x * (Pa - Pb) + sigma * (pa - pb))
    g = g2 * (1.0 - Pa) + g1 * (x * Pa + sigma * pa) + g3 * Pb
    return f, g


def smoothed_rates(x, f1, g1, g2, g3, sigma):
    """(f(x), g(x)) [s⁻¹], the smoothed rates of docs/model.md §5 sharing one set of normals."""
    return rates_from_normals(x, normals(x, sigma), f1, g1, g2, g3, sigma)


def attachment_rate(x, f1, sigma):
    """Smoothed attachment rate f(x) [s⁻¹] (docs/model.md §5)."""
    return rates_from_normals(x, normals(x, sigma), f1, 0.0, 0.0, 0.0, sigma)[0]


def detachment_rate(x, g1, g2, g3, sigma):
    """Smoothed detachment rate g(x) [s⁻¹] (docs/model.md §5)."""
    return rates_from_normals(x, normals(x, sigma), 0.0, g1, g2, g3, sigma)[1]


def attachment_rate_pw(x, f1):
    """Unsmoothed (Huxley 1957) attachment rate: f1·x on [0, 1], 0 elsewhere."""
    x = np.asarray(x, dtype=float)
    return np.where((x >= 0) & (x <= 1), f1 * x, 0.0)


def detachment_rate_pw(x, g1, g2, g3):
    """Unsmoothed detachment rate: g2 for x<0, g1·x on [0, 1], g1·x + g3 for x>1."""
    x = np.asarray(x, dtype=float)
    return np.where(x < 0, g2, np.where(x <= 1, g1 * x, g1 * x + g3))


def split_weight(x, x_split, sigma):
    """Smoothed indicator of x > x_split, w = Φ((x − x_split)/σ) (docs/model.md §7)."""
    return Phi((x - x_split) / sigma)
