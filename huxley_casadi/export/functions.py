"""The model's export functions: the DAE, its Jacobians, the outputs and the steady
force–velocity relation as CasADi Functions (written out by :mod:`.writing`).

For users who embed the muscle in their own simulator or optimal-control tool (OpenSim
Moco, bioptim, hand-written C): the DAE of docs/model.md §6 written as functions of one uniform
argument list

    (x, z, stim, l_mtc, v_mtc, t, xb, anchor, p)

    x       differential state [n_0 … n_{N−1}, γ]      (Eqns 7, 6)
    z       algebraic state l_CE / l_CE,opt            (force balance, Eqn 2)
    stim    stimulation (0 or 1 during a 4 ms pulse)   (§1)
    l_mtc   MTC length [m]
    v_mtc   MTC velocity [m/s]  — unused: the model is autonomous in l_MTC
    t       time [s]            — unused: the model is autonomous
    xb      1: cross-bridges cycle; 0: blebbistatin (no attachment)
    anchor  grid anchor c [h]: x_j = j Δξ + k l_CE − c  (Eqn 9, huxley_casadi.grid)
    p       parameter vector, order of Parameters.NAMES (SI)

``v_mtc`` and ``t`` are kept so that the signature is the one such tools expect of a
dynamics function. A *parametric* set keeps ``p`` as the last input; a *fixed* set has the
values of one parameter set baked in and the same argument list without ``p``.

Functions of a set (``<prefix>`` is ``huxley`` for the parametric set):

    <prefix>_ode             → ode                      dx/dt
    <prefix>_alg             → alg                      force balance / F_max (0 on the DAE)
    <prefix>_ode_jac         → ode_x, ode_z, ode_p      sparse Jacobians of ode
    <prefix>_alg_jac         → alg_x, alg_z, alg_p      sparse Jacobians of alg
    <prefix>_outputs         → force, f_ce, … n_edge    HuxleyModel.OUTPUTS, one scalar each
    <prefix>_force_velocity  (v_ce_rel[, p]) → f_rel, j1, j2   steady force–velocity
    <prefix>_anchor          (l_ce_ref[, p]) → anchor   c that puts x_0 at x_lo at l_ce_ref

The steady force–velocity function solves Huxley's steady equation (docs/model.md §5 at constant
velocity, q = f_isom = 1) on a bond-length grid in closed form per cell, marched from the
upstream end with :meth:`casadi.Function.fold` (a loop in the generated C), with the
exponential tails beyond the grid added analytically; see :func:`force_velocity_function`.
:func:`export` writes both sets to a directory (docs/export.md has the layout and how to
call the functions from C and from CasADi).
"""
from __future__ import annotations

import math
import re

import casadi as ca
import numpy as np

from .. import rates
from ..errors import UserError
from ..grid import BondGrid
from ..model import HuxleyModel, param_symbols
from ..parameters import Parameters

#: the uniform argument list of the DAE functions (the fixed set drops the last one, p)
INPUTS = ("x", "z", "stim", "l_mtc", "v_mtc", "t", "xb", "anchor", "p")
#: what each set contains, in the order written
FUNCTIONS = ("ode", "alg", "ode_jac", "alg_jac", "outputs", "force_velocity", "anchor")
#: C compiler flags the generated code is warning-free with (tests/test_export.py)
CFLAGS = ("-std=c99", "-Wall", "-Werror", "-O2")
#: codegen options: standalone C with a header, double precision
CODEGEN_OPTIONS = {"with_header": True, "casadi_real": "double", "casadi_int": "long long int",
                   "verbose": False}
#: steady force–velocity grid (units of h): spacing and extent
FV_DX = 1e-3
FV_X_LO = -1.0
FV_X_HI = 2.0
#: Gauss–Laguerre rule for the lengthening tail, and where it hands over to erf (see _tail_h)
_LAGUERRE_NODES = 40
_TAIL_C_SPLIT = 0.1


def check_prefix(prefix: str) -> None:
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", prefix):
        raise UserError(f"export: name prefix {prefix!r} is not a C identifier")


# -- the DAE functions -------------------------------------------------------------------
def _dae_symbols(model: HuxleyModel):
    """SX inputs in the order of :data:`INPUTS` (x and p shared with ``model``)."""
    x = ca.vertcat(model.n, model.gamma)
    return [x, model.z, model.stim, model.l_mtc, model.v_mtc, ca.SX.sym("t"), model.xb,
            model.c, model.p]


def dae_function_set(grid: BondGrid, prefix: str = "huxley", *,
                     fv_dx: float = FV_DX, fv_x_lo: float = FV_X_LO,
                     fv_x_hi: float = FV_X_HI) -> dict[str, ca.Function]:
    """The parametric set: every function of the module docstring with ``p`` an input.

    Built from :meth:`HuxleyModel.dae_functions` and :attr:`HuxleyModel.output_function`
    (docs/model.md §5–7), so the exported equations are the ones the simulator integrates.
    """
    check_prefix(prefix)
    model = HuxleyModel(grid)
    ins = _dae_symbols(model)
    x, z, stim, l_mtc, _, _, xb, anchor, p = ins
    ode_f, alg_f = model.dae_functions()
    ode = ode_f(x, z, stim, xb, l_mtc, anchor, p)
    alg = alg_f(x, z, stim, xb, l_mtc, anchor, p)
    y = model.output_function(x, z, l_mtc, anchor, p)

    def fn(what, outs, out_names):
        return ca.Function(f"{prefix}_{what}", ins, outs, list(INPUTS), list(out_names))

    jac = ca.jacobian               # sparse SX Jacobians: structural zeros stay out
    fs = {
        "ode": fn("ode", [ode], ["ode"]),
        "alg": fn("alg", [alg], ["alg"]),
        "ode_jac": fn("ode_jac", [jac(ode, x), jac(ode, z), jac(ode, p)],
                      ["ode_x", "ode_z", "ode_p"]),
        "alg_jac": fn("alg_jac", [jac(alg, x), jac(alg, z), jac(alg, p)],
                      ["alg_x", "alg_z", "alg_p"]),
        "outputs": fn("outputs", [y[i] for i in range(len(HuxleyModel.OUTPUTS))],
                      HuxleyModel.OUTPUTS),
    }
    P = param_symbols(p)
    l_ref = ca.SX.sym("l_ce_ref")
    k = P["s_opt"] / (2.0 * P["h"] * P["l_ce_opt"])
    fs["anchor"] = ca.Function(f"{prefix}_anchor", [l_ref, p], [k * l_ref - grid.x_lo],
                               ["l_ce_ref", "p"], ["anchor"])
    fs["force_velocity"] = force_velocity_function(f"{prefix}_force_velocity", dx=fv_dx,
                                                   x_lo=fv_x_lo, x_hi=fv_x_hi)
    return {what: fs[what] for what in FUNCTIONS}


def fix_parameters(functions: dict[str, ca.Function], params: Parameters,
                   prefix: str) -> dict[str, ca.Function]:
    """The fixed set: each function with ``p`` := ``params.to_vector()`` and dropped.

    Same outputs (the Jacobians with respect to p included, evaluated at ``params``).
    """
    check_prefix(prefix)
    pv = ca.DM(params.to_vector())
    out = {}
    for what, f in functions.items():
        ip = f.index_in("p")
        names = [f.name_in(i) for i in range(f.n_in()) if i != ip]
        sym = ca.SX if f.is_a("SXFunction") else ca.MX
        args = [sym.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in()) if i != ip]
        call = list(args)
        call.insert(ip, pv)
        res = f.call(call)
        out[what] = ca.Function(f"{prefix}_{what}", args, res, names,
                                [f.name_out(i) for i in range(f.n_out())])
    return out


# -- the steady force–velocity relation --------------------------------------------------
def _tail_h(c):
    """h(c) = ∫₀^∞ exp(−t − c t²) dt for c ≥ 0 (the lengthening tail, see below).

    Gauss–Laguerre (40 nodes, relative error < 2e-14 for c ≤ 0.1) for small c, where the
    closed form √(π/4c) exp(y²) erfc(y), y = 1/(2√c), would overflow; the closed form for
    c ≥ 0.1 (y ≤ 1.6, so erfc = 1 − erf keeps 14 digits). CasADi has no erfc/erfcx.
    """
    t, w = np.polynomial.laguerre.laggauss(_LAGUERRE_NODES)
    c_lo = ca.fmin(c, _TAIL_C_SPLIT)
    h_lo = ca.dot(ca.DM(w), ca.exp(-c_lo * ca.DM(t) ** 2))
    c_hi = ca.fmax(c, _TAIL_C_SPLIT)
    y = 0.5 / ca.sqrt(c_hi)
    h_hi = ca.sqrt(math.pi / (4.0 * c_hi)) * ca.exp(y * y) * (1.0 - ca.erf(y))
    return ca.if_else(c < _TAIL_C_SPLIT, h_lo, h_hi)


def _steady_march(n_pairs: int, dx: float, x_lo: float, x_hi: float) -> ca.Function:
    """(acc, u, p) → acc after ``n_pairs`` steps of two cells each (see below)."""
    p = ca.SX.sym("p", len(Parameters.NAMES))
    P = param_symbols(p)
    u = ca.SX.sym("u")
    shortening = u < 0
    sgn = ca.if_else(shortening, -1.0, 1.0)        # direction of the flow in x
    # |u| only inside E; the floor keeps E and dE/du = E b̄ dx/u² finite (0) at u = 0
    abs_u = ca.fmax(ca.fabs(u), 1e-100)
    # acc: n at the step's upstream node, the Simpson sums of n x, (1 − w) g n, w g n and
    # n_eq x (the isometric moment on the same nodes, which normalises the force), and
    # the index of the step counted from the upstream end (an integer, exact in floats)
    acc = ca.SX.sym("acc", 6)
    x0 = ca.if_else(shortening, x_hi, x_lo) + sgn * 2.0 * dx * acc[5]
    # nodes 0, 1, 2 of the two cells, and node 3 for the central difference at node 2
    xs = [x0 + sgn * m * dx for m in range(4)]

    def node(xx):
        f = rates.attachment_rate(xx, P["f1"], P["sigma"])
        g = rates.detachment_rate(xx, P["g1"], P["g2"], P["g3"], P["sigma"])
        w = rates.split_weight(xx, P["x_split"], P["sigma"])
        return f + g, f / (f + g), g, w

    nodes = [node(xx) for xx in xs]
    ns = [acc[0]]
    for m in (1, 2):
        (b0, ne0, _, _), (b1, ne1, _, _) = nodes[m - 1], nodes[m]
        bm = 0.5 * (b0 + b1)
        e_m1 = ca.expm1(-bm * dx / abs_u)          # E − 1, accurate when |u| ≫ b̄ dx
        # the lag term ℓ n_eq' of the cell, ℓ = |u|/b̄, n_eq' the chord slope (exact
        # for the frozen cell, second order while ℓ ≳ dx) ...
        lag_chord = (ne1 - ne0) * sgn * u / (bm * dx)
        # ... and at the node, with a central difference (second order when ℓ ≪ dx,
        # where the cell's memory E vanishes and the chord would be first order)
        lag_node = (nodes[m + 1][1] - ne0) * sgn * u / (2.0 * dx * b1)
        # blended with the weight (1 − E)⁸: → 1 for ℓ ≪ dx, ~(dx/ℓ)⁸ for ℓ ≫ dx, far
        # below the scheme's own error there, so the Richardson step below still works.
        # sgn·u·(n_eq differences) = u·(right − left): both terms smooth in u through 0
        wt = e_m1 ** 8
        lag = lag_chord + wt * (lag_node - lag_chord)
        ns.append(ne1 + (ns[-1] - ne0) * (1.0 + e_m1) + lag * e_m1)
    nodes = nodes[:3]
    xs = xs[:3]

    def simpson(values):
        return dx / 3.0 * (values[0] + 4.0 * values[1] + values[2])

    acc_next = ca.vertcat(
        ns[-1],
        acc[1] + simpson([n_ * x_ for n_, x_ in zip(ns, xs)]),
        acc[2] + simpson([(1.0 - w_) * g_ * n_ for n_, (_, _, g_, w_) in zip(ns, nodes)]),
        acc[3] + simpson([w_ * g_ * n_ for n_, (_, _, g_, w_) in zip(ns, nodes)]),
        acc[4] + simpson([ne_ * x_ for x_, (_, ne_, _, _) in zip(xs, nodes)]),
        acc[5] + 1.0)
    return ca.Function("steady_step", [acc, u, p], [acc_next]).fold(n_pairs)


def force_velocity_function(name: str = "force_velocity", *, dx: float = FV_DX,
                            x_lo: float = FV_X_LO, x_hi: float = FV_X_HI) -> ca.Function:
    """Steady CE force and detachment fluxes at constant velocity, symbolic in (v, p).

    ``(v_ce_rel [l_CE,opt/s], p) → (f_rel = F_CE/F_max, j1 [1/s], j2 [1/s])``, the
    quantities of :func:`huxley_casadi.steady_state` (docs/model.md §5, §7; q = f_isom = 1,
    u = v s_opt/(2h); the force is normalised by the steady isometric moment on the same
    nodes, so ``f_rel(0) = 1`` exactly).

    Method. Along the flow (from x_hi towards x_lo when shortening, u < 0; from x_lo
    towards x_hi otherwise) the steady equation reads ℓ n' = n_eq − n with
    n_eq = f/(f+g) and ℓ = |u|/(f+g). On each cell of width ``dx``, f+g is frozen at its
    mean b̄ over the two nodes and n_eq is linear between its nodal values; the cell is
    then solved exactly,

        n_1 = n_eq,1 + (n_0 − n_eq,0) E − L (1 − E),   E = exp(−b̄ dx/|u|),
        L = (n_eq,R − n_eq,L) u / (b̄ dx)   (the lag ℓ n_eq' of the cell)

    (0, 1: upstream and downstream node; R, L: right and left node). Where ℓ ≪ dx the
    cell forgets n_0 (E → 0) and L, a one-sided chord, would leave a first-order error
    (a kink of the force–velocity slope at v = 0); there L blends into the central
    difference at node 1, (n_eq(x_1 + dx) − n_eq(x_1 − dx)) u / (2 dx (f+g)_1), with
    weight (1 − E)⁸. The result keeps the lag n ≈ n_eq − u n_eq'/(f+g) of slow
    contractions and is smooth in u through 0. Integrals are Simpson sums on the nodes.
    The march is a :meth:`Function.fold` (a loop in the generated C) on the grid ``dx``
    and on ``2 dx``, Richardson-extrapolated, (4 F_dx − F_2dx)/3, which makes it fourth
    order (tests/test_export.py). Against an independent ODE solution (rtol 1e-12) for
    virtual animals 1, 5, 6 at dx = 1e-3: |Δf_rel| ≤ 1e-8 for 0.1 ≤ |v| ≤ 5 l_CE,opt/s and
    ≤ 1.3e-6 at |v| = 1e-3; J1, J2 within 1.5e-5 (relative) everywhere (docs/export.md).

    Beyond the downstream end the rates are those of the unsmoothed regions (x_lo ≤ −8σ:
    f = 0, g = g2; x_hi ≥ 1 + 8σ: f = 0, g = g1 x + g3; and w = 0 resp. 1, which needs
    x_lo + 8σ ≤ x_split ≤ x_hi − 8σ), where n decays in closed form; the tails are added
    analytically, so the grid need not grow with |u|. Upstream of the grid n = 0.
    """
    n_cells = 4 * int(math.ceil((x_hi - x_lo) / dx / 4))   # Simpson on dx and on 2 dx
    if not (dx > 0 and n_cells >= 100):
        raise UserError(f"force_velocity: grid [{x_lo}, {x_hi}] with dx {dx} is too coarse")
    dx = (x_hi - x_lo) / n_cells
    p = ca.MX.sym("p", len(Parameters.NAMES))
    P = param_symbols(p)
    v = ca.MX.sym("v_ce_rel")
    u = v * P["s_opt"] / (2.0 * P["h"])
    g1, g2, g3 = P["g1"], P["g2"], P["g3"]
    u_short = ca.fmax(-u, 0.0)
    u_long = ca.fmax(u, 0.0)
    g_hi = g1 * x_hi + g3
    # lengthening tail shape, independent of the grid: for x = x_hi + s,
    # n = n_end exp(−(β s + α s²)), β = g_hi/u, α = g1/(2u); ∫ n ds = n_end h(α/β²)/β
    tail_n_long = _tail_h(g1 * u_long / (2.0 * g_hi * g_hi)) * u_long / g_hi
    ell = u_short / g2

    def solve(n_pairs, h):
        S = _steady_march(n_pairs, h, x_lo, x_hi)(ca.DM.zeros(6), u, p)
        n_end = S[0]
        # shortening: for x < x_lo, n = n_end exp(−(x_lo − x)/ℓ), ℓ = |u|/g2
        nx_short = n_end * (x_lo * ell - ell * ell)
        # lengthening: ∫ g n = u n_end exactly (g n = −u n' there), and x = (g − g3)/g1
        # gives ∫ x n = (u n_end − g3 ∫ n)/g1
        nx_long = n_end * (u_long - g3 * tail_n_long) / g1
        f_rel = (S[1] + ca.if_else(u < 0, nx_short, nx_long)) / S[4]
        j1 = S[2] + n_end * u_short                 # the tails carry w = 0 resp. 1
        j2 = S[3] + n_end * u_long
        return ca.vertcat(f_rel, j1, j2)

    fine = solve(n_cells // 2, dx)
    coarse = solve(n_cells // 4, 2.0 * dx)
    r = (4.0 * fine - coarse) / 3.0
    return ca.Function(name, [v, p], [r[0], r[1], r[2]], ["v_ce_rel", "p"],
                       ["f_rel", "j1", "j2"])


# -- writing: C code, serialized functions, shared library -------------------------------
