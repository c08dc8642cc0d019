"""Cross-bridge attachment and detachment rates f(x), g(x) (MODEL.md §5).

The piecewise-linear shapes of Huxley (1957), with the extra detachment rate ``g3`` for
``x > 1``, convolved with a Gaussian of standard deviation ``sigma``; the closed forms below
are those of MODEL.md §5. Every function accepts CasADi symbols or numpy arrays. Rates are in
s⁻¹ for the bond length ``x`` normalised by ``h``.
"""
from __future__ import annotations

import numpy as np

from ._math import Phi, phi


def attachment_rate(x, f1, sigma):
    """Smoothed attachment rate f(x) [s⁻¹] (MODEL.md §5).

    f(x) = f1 · [x (Φ(a) − Φ(b)) + σ (φ(a) − φ(b))],  a = x/σ, b = (x − 1)/σ.
    """
    a = x / sigma
    b = (x - 1.0) / sigma
    return f1 * (x * (Phi(a) - Phi(b)) + sigma * (phi(a) - phi(b)))


def detachment_rate(x, g1, g2, g3, sigma):
    """Smoothed detachment rate g(x) [s⁻¹] (MODEL.md §5).

    g(x) = g2 (1 − Φ(a)) + g1 (x Φ(a) + σ φ(a)) + g3 Φ(b).
    """
    a = x / sigma
    b = (x - 1.0) / sigma
    return g2 * (1.0 - Phi(a)) + g1 * (x * Phi(a) + sigma * phi(a)) + g3 * Phi(b)


def attachment_rate_pw(x, f1):
    """Unsmoothed (Huxley 1957) attachment rate: f1·x on [0, 1], 0 elsewhere."""
    x = np.asarray(x, dtype=float)
    return np.where((x >= 0) & (x <= 1), f1 * x, 0.0)


def detachment_rate_pw(x, g1, g2, g3):
    """Unsmoothed detachment rate: g2 for x<0, g1·x on [0, 1], g1·x + g3 for x>1."""
    x = np.asarray(x, dtype=float)
    return np.where(x < 0, g2, np.where(x <= 1, g1 * x, g1 * x + g3))


def split_weight(x, x_split, sigma):
    """Smoothed indicator of x > x_split, w = Φ((x − x_split)/σ) (MODEL.md §7)."""
    return Phi((x - x_split) / sigma)
