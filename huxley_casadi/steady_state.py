"""Steady states at constant filament velocity, and the force–velocity relation (docs/model.md §5).

At constant sliding velocity ``u`` (in h s⁻¹; u < 0 is shortening) with q = f_isom = 1,
Huxley's equation becomes the linear ODE in x

    u dn/dx = f(x) − (f(x) + g(x)) n,

integrated from the upstream side (x large for shortening, x small for lengthening, where
n = 0) with the exponential integrator for a linear ODE with coefficients frozen at cell
midpoints (second order in the cell width, unconditionally stable however stiff g/|u|).
Force is normalised by the same integral at u = 0, so ``force_rel(0) = 1``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import rates
from .parameters import Parameters


@dataclass
class SteadyState:
    u: float                 # filament velocity [h/s]
    force_rel: float         # F_CE / F_max
    j1: float                # detachment flux below x_split [1/s]
    j2: float                # detachment flux above x_split [1/s]
    x: np.ndarray            # bond lengths [h]
    n: np.ndarray            # attached fraction


def _distribution(params: Parameters, u: float, x: np.ndarray, smoothed: bool) -> np.ndarray:
    P = params
    if smoothed:
        f = rates.attachment_rate(x, P.f1, P.sigma)
        g = rates.detachment_rate(x, P.g1, P.g2, P.g3, P.sigma)
    else:
        f = rates.attachment_rate_pw(x, P.f1)
        g = rates.detachment_rate_pw(x, P.g1, P.g2, P.g3)
    if u == 0.0:
        return f / (f + g)
    # coefficients at midpoints, marched from the upstream end
    fm = 0.5 * (f[1:] + f[:-1])
    bm = 0.5 * (f[1:] + g[1:] + f[:-1] + g[:-1])
    neq = np.divide(fm, bm, out=np.zeros_like(fm), where=bm > 0)
    decay = np.exp(-bm * np.diff(x) / abs(u))
    n = np.zeros_like(x)
    if u < 0:      # flow towards smaller x: start at the right end
        for i in range(x.size - 2, -1, -1):
            n[i] = neq[i] + (n[i + 1] - neq[i]) * decay[i]
    else:
        for i in range(1, x.size):
            n[i] = neq[i - 1] + (n[i - 1] - neq[i - 1]) * decay[i - 1]
    return n


def _x_grid(u: float, params: Parameters, dx: float) -> np.ndarray:
    # upstream end where n = 0; downstream far enough for the tail to decay (15 decay
    # lengths: 5 left errors up to 1e-3 in force at |v| = 5 l_CE,opt/s, measured against
    # the export's independent force–velocity function)
    lo = -1.0 - 15.0 * max(0.0, -u) / max(params.g2, 1.0)
    hi = 1.5 + 10.0 * params.sigma + 15.0 * max(0.0, u) / max(params.g1 + params.g3, 1.0)
    return np.arange(lo, hi + dx, dx)


def steady_state(params: Parameters, u: float, *, dx: float = 2e-4,
                 smoothed: bool = True) -> SteadyState:
    """Steady distribution at constant filament velocity ``u`` [h/s] (q = f_isom = 1).

    Returns the force relative to F_max (normalised by the isometric moment, docs/model.md
    Eqn 10), the detachment fluxes J1, J2 (docs/model.md §7) and the distribution.
    ``smoothed=False`` uses the piecewise-linear rates of Huxley (1957).
    """
    u = float(u)
    if not np.isfinite(u):
        raise ValueError(f"steady_state: velocity u = {u!r} is not finite")
    x = _x_grid(u, params, dx)
    n = _distribution(params, u, x, smoothed)
    x0 = _x_grid(0.0, params, dx)
    n0 = _distribution(params, 0.0, x0, smoothed)
    m0 = np.trapezoid(n0 * x0, x0)
    g = (rates.detachment_rate(x, params.g1, params.g2, params.g3, params.sigma) if smoothed
         else rates.detachment_rate_pw(x, params.g1, params.g2, params.g3))
    w = rates.split_weight(x, params.x_split, params.sigma)
    flux = g * n
    j2 = float(np.trapezoid(w * flux, x))
    j1 = float(np.trapezoid(flux, x)) - j2
    return SteadyState(u=u, force_rel=float(np.trapezoid(n * x, x) / m0), j1=j1, j2=j2, x=x, n=n)


def velocity_to_u(params: Parameters, v_ce_rel):
    """CE velocity in l_CE,opt s⁻¹ → filament velocity in h s⁻¹ (docs/model.md §5)."""
    return np.asarray(v_ce_rel, dtype=float) * params.s_opt / (2.0 * params.h)


def force_velocity(params: Parameters, v_ce_rel, **kw) -> np.ndarray:
    """Steady CE force / F_max at CE velocities ``v_ce_rel`` [l_CE,opt s⁻¹] (< 0 shortening)."""
    us = np.atleast_1d(velocity_to_u(params, v_ce_rel))
    return np.array([steady_state(params, u, **kw).force_rel for u in us])


def huxley1957_force(params: Parameters, u: float) -> float:
    """Closed-form steady force of Huxley (1957), unsmoothed rates, shortening (u ≤ 0).

    F/F0 = 1 − (1 − e^{−φ}) (1/φ + 2 (v/g2)²),  φ = (f1 + g1)/(2v),  v = −u.
    """
    if u > 0:
        raise ValueError("huxley1957_force: the closed form is for shortening (u <= 0)")
    if u == 0:
        return 1.0
    v = -u
    phi_ = (params.f1 + params.g1) / (2.0 * v)
    return float(1.0 - (1.0 - np.exp(-phi_)) * (1.0 / phi_ + 2.0 * (v / params.g2) ** 2))
