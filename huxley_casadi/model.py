"""The Huxley MTC model as symbolic CasADi functions (docs/model.md §1–7).

:class:`HuxleyModel` holds, for one :class:`~huxley_casadi.grid.BondGrid` size, the SX
expressions of the DAE

    differential  x = [n_0 … n_{N−1}, γ]           (Eqn 7, Eqn 6)
    algebraic     z = l̃_CE = l_CE / l_CE,opt       (force balance, Eqn 2)

with every numeric parameter an input (``p``, order of :data:`Parameters.NAMES`), so a
built model is re-solved with new values without being rebuilt. The force balance
(:meth:`HuxleyModel.force_balance`) is written once here and used by every integrator and
by the export. The algebraic variable is scaled by l_CE,opt and the residual by F_max so
that integrator tolerances mean the same for every animal.
"""
from __future__ import annotations

from functools import cached_property

import casadi as ca
import numpy as np

from . import elements, rates
from .grid import BondGrid
from ._version import MODEL_REVISION as _MODEL_REVISION
from .parameters import Parameters

PARAM_NAMES = Parameters.NAMES

#: revision of the discretised model (defined in ``_version``: see there)
MODEL_REVISION = _MODEL_REVISION


def param_symbols(p: ca.SX) -> dict[str, ca.SX]:
    """Name → symbol for the entries of the parameter vector ``p``."""
    return {name: p[i] for i, name in enumerate(PARAM_NAMES)}


def isometric_moment(f, g, x, dxi: float):
    """M₀ = Δξ Σ_j n_iso(x_j) x_j, n_iso = f/(f+g), at the points' current bond lengths.

    docs/model.md Eqn 10: M₀ is the force sum of the steady isometric distribution "computed
    with the same quadrature", so it is summed over the same material points as the force,
    where they are now. Why not once on a fixed lattice: the points drift to any sub-cell
    phase φ as the CE moves, and n_iso rises over σ/2.5 ≈ 0.02 h just above x = 0, below
    the grid spacing; M₀ of the phase-0 lattice then differs from the sum at phase φ by up
    to 5e-4 of itself on Δξ = 0.05 h, a one-cell ripple in force against CE length that
    biased the static fit (docs/identification.md §5). Summed at the current points, a
    steady fused isometric contraction at optimum gives F_CE = F_max at every phase.

    ``f``, ``g``: rates at ``x`` (numpy arrays, or SX vectors; entries of f that are
    structurally zero — the collocation's pruned points — add nothing and are left out).
    """
    if isinstance(f, ca.SX):
        terms = [f[j] / (f[j] + g[j]) * x[j] for j in range(f.numel()) if not f[j].is_zero()]
        return dxi * (ca.sum1(ca.vertcat(*terms)) if terms else ca.SX(0))
    f, g, x = (np.asarray(v, dtype=float) for v in (f, g, x))
    return dxi * float(np.dot(f / (f + g), x))


class HuxleyModel:
    """Symbolic functions of the model on a grid of ``grid.n_points`` material points.

    Parameters
    ----------
    grid : BondGrid
        Only ``n_points`` and ``dxi`` are structural; where the grid sits is the anchor
        input ``c``.
    """

    def __init__(self, grid: BondGrid):
        self.grid = grid
        self.N = grid.n_points
        N = self.N
        self.n = ca.SX.sym("n", N)
        self.gamma = ca.SX.sym("gamma")
        self.z = ca.SX.sym("l_ce_rel")          # l_CE / l_CE,opt
        self.l_mtc = ca.SX.sym("l_mtc")         # [m]
        self.v_mtc = ca.SX.sym("v_mtc")         # [m/s] (only for export: dl_MTC/dt)
        self.stim = ca.SX.sym("stim")
        self.xb = ca.SX.sym("xb")               # 1: cross-bridges cycle; 0: blebbistatin
        self.c = ca.SX.sym("anchor")            # grid anchor, units of h
        self.p = ca.SX.sym("p", len(PARAM_NAMES))
        self.P = param_symbols(self.p)
        P = self.P
        self.l_ce = self.z * P["l_ce_opt"]
        self.x_per_m = P["s_opt"] / (2.0 * P["h"] * P["l_ce_opt"])
        # Eqn 9: bond length of every material point
        self.xj = ca.DM(grid.offsets) + self.x_per_m * self.l_ce - self.c
        # rates at the points, shared by Eqn 7 and M₀ of Eqn 10
        self.fg = self.rates_at(self.xj)

    @property
    def param_names(self) -> tuple[str, ...]:
        return PARAM_NAMES

    # -- the pieces, each once ----------------------------------------------------------
    def rates_at(self, x, nrm=None):
        """(f, g) at bond lengths ``x``; ``nrm`` optionally the precomputed normals."""
        P = self.P
        if nrm is None:
            nrm = rates.normals(x, P["sigma"])
        return rates.rates_from_normals(x, nrm, P["f1"], P["g1"], P["g2"], P["g3"], P["sigma"])

    def ce_force(self, n, x, moment=0.0, fg=None):
        """F_CE = F_max Σ n_j x_j Δξ / M₀ (Eqn 10), M₀ at the same points (:func:`isometric_moment`).

        ``moment``: Σ n x Δξ of attached bridges kept outside the grid (the collocation's
        reservoir of bridges that left the window at small x), added to the sum.
        ``fg``: the rates (f, g) at ``x`` when already computed.
        """
        f, g = self.rates_at(x) if fg is None else fg
        M0 = isometric_moment(f, g, x, self.grid.dxi)
        return self.ce_force_from_sums(self.grid.dxi * ca.dot(n, x), M0, moment)

    def ce_force_from_sums(self, nx, M0, moment=0.0):
        """Eqn 10 from its two sums over the points, ``nx`` = Δξ Σ n_j x_j and ``M0`` =
        Δξ Σ n_iso(x_j) x_j (:func:`isometric_moment`); ``moment`` as in :meth:`ce_force`."""
        return self.P["F_max"] * (nx + moment) / M0

    def force_balance(self, n, l_ce, l_mtc, x, moment=0.0, fg=None, f_ce=None):
        """The algebraic equation of the DAE, scaled by F_max (docs/model.md §6, Eqn 2):

            0 = [F_SEE(l_MTC − l_CE) − F_PEE(l_CE) − F_CE(n, l_CE) − F_reg(l_CE)] / F_max
        """
        P = self.P
        f_see = elements.see_force(l_mtc - l_ce, P["F_max"], P["l_see_slack"], P["eps_see"])
        f_pee = elements.pee_force(l_ce, P["F_max"], P["l_pee_slack"], P["eps_pee"])
        f_reg = elements.reg_force(l_ce, P["F_max"], P["l_ce_opt"], P["eps_reg"])
        if f_ce is None:      # (given when the caller has it: M₀ is a sum over the grid)
            f_ce = self.ce_force(n, x, moment, fg)
        return (f_see - f_pee - f_ce - f_reg) / P["F_max"]

    def n_rate(self, n, q, fiso, x, fg=None):
        """dn_j/dt = q f_isom f(x_j) − (f(x_j) + g(x_j)) n_j (Eqn 7)."""
        f, g = self.rates_at(x) if fg is None else fg
        return q * fiso * f - (f + g) * n

    def activation(self, gamma, l_ce):
        P = self.P
        q = elements.active_state(gamma, P["kappa"], P["n_coop"])
        fiso = elements.f_isom(l_ce, P["l_ce_opt"], P["width"])
        return q, fiso

    def energetics(self, n, gamma, x, g=None, w=None, flux_below=0.0):
        """J1, J2 (detachment fluxes split at x_split), P_cb, P_act, P_tot (Eqns 11–13).

        ``g`` (detachment rates at x) and ``w`` (split weights) may be passed precomputed.
        """
        P = self.P
        if g is None:
            _, g = self.rates_at(x)
        if w is None:
            w = rates.split_weight(x, P["x_split"], P["sigma"])
        flux = g * n * self.grid.dxi
        return self.energetics_from_fluxes(ca.sum1(flux), ca.dot(w, flux), gamma, flux_below)

    def energetics_from_fluxes(self, flux, flux_split, gamma, flux_below=0.0):
        """:meth:`energetics` from its two sums over the points, ``flux`` = Δξ Σ g_j n_j
        and ``flux_split`` = Δξ Σ w_j g_j n_j (Eqn 11)."""
        P = self.P
        j2 = flux_split
        j1 = flux - j2 + flux_below               # flux of bridges kept below the grid
        p_cb = P["c1"] * j1 + P["c2"] * j2        # Eqn 11
        p_act = P["c3"] * gamma                   # Eqn 12
        return j1, j2, p_cb, p_act, p_cb + p_act  # Eqn 13

    # -- assembled expressions --------------------------------------------------------------
    @cached_property
    def ode_expr(self):
        q, fiso = self.activation(self.gamma, self.l_ce)
        P = self.P
        dn = self.n_rate(self.n, q * self.xb, fiso, self.xj, self.fg)
        dgamma = elements.gamma_rate(self.gamma, self.stim, P["tau_act"], P["tau_deact"])
        return ca.vertcat(dn, dgamma)

    @cached_property
    def alg_expr(self):
        return self.force_balance(self.n, self.l_ce, self.l_mtc, self.xj, fg=self.fg)

    def outputs_from(self, n, gamma, l_ce, l_mtc, x, fg=None, w=None, moment=0.0,
                     flux_below=0.0) -> dict:
        """Every reported quantity at one instant (docs/model.md §6–7), from the state.

        ``fg``, ``w``: rates (f, g) and split weights at ``x``, when already computed;
        ``moment``, ``flux_below``: force moment and detachment flux of bridges kept
        outside the grid below it (see collocation.py).
        """
        if fg is None:
            fg = self.rates_at(x)
        energetics = self.energetics(n, gamma, x, g=fg[1], w=w, flux_below=flux_below)
        return self._outputs(gamma, l_ce, l_mtc, self.ce_force(n, x, moment, fg), energetics,
                             ca.fmax(ca.fabs(n[0]), ca.fabs(n[-1])))

    def outputs_from_sums(self, gamma, l_ce, l_mtc, nx, M0, flux, flux_split, moment=0.0,
                          flux_below=0.0, n_edge=0.0) -> dict:
        """:meth:`outputs_from` with the sums over the points given: ``nx``, ``M0`` of
        :meth:`ce_force_from_sums` (Eqn 10), ``flux``, ``flux_split`` of
        :meth:`energetics_from_fluxes` (Eqn 11); ``n_edge`` as the caller finds it."""
        return self._outputs(gamma, l_ce, l_mtc, self.ce_force_from_sums(nx, M0, moment),
                             self.energetics_from_fluxes(flux, flux_split, gamma, flux_below),
                             n_edge)

    def _outputs(self, gamma, l_ce, l_mtc, f_ce, energetics, n_edge) -> dict:
        P = self.P
        q, _ = self.activation(gamma, l_ce)
        f_see = elements.see_force(l_mtc - l_ce, P["F_max"], P["l_see_slack"], P["eps_see"])
        f_pee = elements.pee_force(l_ce, P["F_max"], P["l_pee_slack"], P["eps_pee"])
        j1, j2, p_cb, p_act, p_tot = energetics
        return dict(
            force=f_see, f_ce=f_ce, f_pee=f_pee,
            l_ce=l_ce, gamma=gamma, q=q, j1=j1, j2=j2,
            p_cb=p_cb, p_act=p_act, p_tot=p_tot,
            residual=self.force_balance(None, l_ce, l_mtc, None, f_ce=f_ce) * P["F_max"],
            n_edge=n_edge,
        )

    @cached_property
    def output_expr(self) -> dict[str, ca.SX]:
        return self.outputs_from(self.n, self.gamma, self.l_ce, self.l_mtc, self.xj, self.fg)

    OUTPUTS = ("force", "f_ce", "f_pee", "l_ce", "gamma", "q", "j1", "j2",
               "p_cb", "p_act", "p_tot", "residual", "n_edge")

    @cached_property
    def activation_outputs(self) -> ca.Function:
        """(γ, J1, J2, p) → (q, P_cb, P_act, P_tot): the outputs that follow from γ and
        the detachment fluxes alone (Eqns 5, 11–13; a row of values per input)."""
        g, j1, j2 = ca.SX.sym("gamma"), ca.SX.sym("j1"), ca.SX.sym("j2")
        q, _ = self.activation(g, self.P["l_ce_opt"])
        _, _, p_cb, p_act, p_tot = self.energetics_from_fluxes(j1 + j2, j2, g)
        return ca.Function("activation_outputs", [g, j1, j2, self.p], [q, p_cb, p_act, p_tot],
                           ["gamma", "j1", "j2", "p"], ["q", "p_cb", "p_act", "p_tot"])

    @cached_property
    def output_function(self) -> ca.Function:
        """(x, z, l_mtc, c, p) → every output of a simulation (one column per sample)."""
        x = ca.vertcat(self.n, self.gamma)
        out = self.output_expr
        return ca.Function("outputs", [x, self.z, self.l_mtc, self.c, self.p],
                           [ca.vertcat(*[out[k] for k in self.OUTPUTS])],
                           ["x", "z", "l_mtc", "anchor", "p"], ["y"])

    @cached_property
    def rest_residual(self) -> ca.Function:
        """Passive force balance at rest (n = 0): (z, l_mtc, p) → residual / F_max (§6)."""
        zero = ca.DM.zeros(self.N)
        r = ca.substitute(self.force_balance(zero, self.l_ce, self.l_mtc, self.xj, fg=self.fg),
                         self.c, 0)
        return ca.Function("rest_residual", [self.z, self.l_mtc, self.p], [r])

    def dae_functions(self) -> tuple[ca.Function, ca.Function]:
        """(ode, alg) as Functions of (x, z, stim, xb, l_mtc, anchor, p) — for the export."""
        x = ca.vertcat(self.n, self.gamma)
        args = [x, self.z, self.stim, self.xb, self.l_mtc, self.c, self.p]
        names = ["x", "z", "stim", "xb", "l_mtc", "anchor", "p"]
        return (ca.Function("ode", args, [self.ode_expr], names, ["ode"]),
                ca.Function("alg", args, [self.alg_expr], names, ["alg"]))


def isometric_residual(P: Parameters, l_mtc, l_ce, q=0.0):
    """The force balance of a bundle in a steady isometric state [N] (docs/model.md Eqn 2
    with Eqns 1, 3, 4): F_SEE(l_MTC − l_CE) − q F_max f_isom(l_CE) − F_PEE(l_CE) −
    F_reg(l_CE), for the active state ``q`` (0: at rest). It falls strictly with l_CE, so
    its root is unique. Numbers or arrays."""
    return (elements.see_force(l_mtc - l_ce, P.F_max, P.l_see_slack, P.eps_see)
            - q * P.F_max * elements.f_isom(l_ce, P.l_ce_opt, P.width)
            - elements.pee_force(l_ce, P.F_max, P.l_pee_slack, P.eps_pee)
            - elements.reg_force(l_ce, P.F_max, P.l_ce_opt, P.eps_reg))


def rest_state(params: Parameters, l_mtc0: float) -> tuple[float, float]:
    """Consistent initial l̃_CE of the bundle at rest (docs/model.md §6), by a rootfinder.

    With n = 0 the balance is F_SEE(l_MTC − l_CE) = F_PEE(l_CE) + F_reg(l_CE)
    (:func:`isometric_residual` at q = 0), whose root is unique; it is bracketed and found
    with scipy's brentq (no reliance on IDAS calc_ic, CasADi #3481).
    Returns (l̃_CE, γ_rest).
    """
    from scipy.optimize import brentq      # (lazily: SciPy is slow to import)

    P = params

    def r(z):
        return isometric_residual(P, l_mtc0, z * P.l_ce_opt) / P.F_max

    lo, hi = 0.2, l_mtc0 / P.l_ce_opt
    if not (r(lo) > 0 > r(hi)):
        lo, hi = 1e-3, 5.0
    z = brentq(r, lo, hi, xtol=1e-15, rtol=1e-15, maxiter=200)
    return float(z), P.gamma_rest
