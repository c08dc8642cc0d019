"""The passive elements, the CE force–length relation and the activation (docs/model.md §2–4, §6).

Every function accepts CasADi symbols or numpy arrays; lengths in m, forces in N.
"""
from __future__ import annotations

import numpy as np

from ._math import exp, fmax, pos


def see_force(l_see, F_max, l_see_slack, eps_see):
    """F_SEE = c_SEE · max(0, l_SEE − l_SEE,0)², c_SEE = F_max / (ε_SEE l_SEE,0)² (docs/model.md §2)."""
    c = F_max / (eps_see * l_see_slack) ** 2
    return c * pos(l_see - l_see_slack) ** 2


def see_length(force, F_max, l_see_slack, eps_see):
    """Inverse of :func:`see_force` for force ≥ 0: the SEE length carrying ``force`` [m]
    (numeric: NumPy, where the other element functions here are symbolic as well)."""
    return l_see_slack * (1.0 + eps_see * np.sqrt(np.maximum(force, 0.0) / F_max))


def pee_force(l_ce, F_max, l_pee_slack, eps_pee):
    """F_PEE = c_PEE · max(0, l_CE − l_PEE,0)², c_PEE = F_max / (ε_PEE l_PEE,0)² (docs/model.md §2)."""
    c = F_max / (eps_pee * l_pee_slack) ** 2
    return c * pos(l_ce - l_pee_slack) ** 2


def reg_force(l_ce, F_max, l_ce_opt, eps_reg):
    """Regularising parallel spring F_reg = ε_reg F_max (l_CE − l_CE,opt)/l_CE,opt (docs/model.md §6)."""
    return eps_reg * F_max * (l_ce - l_ce_opt) / l_ce_opt


#: lower clip of the force–length relation (docs/model.md §3: "a small positive value")
F_ISOM_MIN = 1e-3


def f_isom(l_ce, l_ce_opt, width):
    """CE isometric force–length relation 1 − ((l̃ − 1)/w)⁴, clipped below (docs/model.md Eqn 4)."""
    r = (l_ce / l_ce_opt - 1.0) / width
    return fmax(1.0 - r ** 4, F_ISOM_MIN)


def active_state(gamma, kappa, n_coop):
    """q(γ) = (1 + κⁿ) γⁿ / (γⁿ + κⁿ), so that q(1) = 1 (docs/model.md Eqn 5)."""
    kn = kappa ** n_coop
    gn = pos(gamma) ** n_coop
    return (1.0 + kn) * gn / (gn + kn)


def gamma_rate(gamma, stim, tau_act, tau_deact):
    """dγ/dt = (stim − γ)/τ, τ = τ_act while stim ≥ γ, else τ_deact (docs/model.md Eqn 6).

    The switch is written on ``stim`` alone (stim is 0 or 1 and γ ≤ 1): identical to the
    comparison stim ≥ γ for every reachable state, and free of a state-dependent kink.
    """
    return (stim - gamma) / activation_tau(stim, tau_act, tau_deact)


def activation_tau(stim, tau_act, tau_deact):
    """τ of Eqn 6 (docs/model.md): τ_act while stimulated (stim = 1), else τ_deact."""
    return tau_deact + (tau_act - tau_deact) * stim


def gamma_after(gamma, stim, t, tau):
    """γ a time ``t`` after the value ``gamma`` under a constant ``stim``, time constant
    ``tau`` (:func:`activation_tau`): Eqn 6's exact solution, stim + (γ − stim) e^{−t/τ}."""
    return stim + (gamma - stim) * exp(-t / tau)
