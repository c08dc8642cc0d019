"""A straightforward scipy implementation of the same model, for the benchmark only.

The DAE of docs/model.md §6 as an ODE in (n, γ): at every right-hand-side evaluation l_CE is
found from the force balance (Eqn 2) by a bracketing root finder, then Eqn 7 and Eqn 6 give
the derivatives. Integrated with ``solve_ivp`` (BDF),
restarted at every stimulus edge, on the same fixed grid of material points that covers
the trial's CE excursion as the IDAS run. Numpy only — no CasADi.
"""
from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from huxley_casadi import elements, rates
from huxley_casadi.grid import BondGrid
from huxley_casadi.model import isometric_moment, rest_state
from huxley_casadi.simulation import ce_length_bounds


def simulate_scipy(P, trial, dxi=0.05, rtol=1e-6, atol=1e-9, x_lo=-1.0, x_hi=3.5):
    lo, hi = ce_length_bounds(P, trial)
    grid = BondGrid.covering(lo, hi, P.x_per_m, dxi, x_lo, x_hi)
    c = grid.anchor(hi, P.x_per_m)
    offs = grid.offsets
    N = offs.size
    k = P.x_per_m
    spline = trial.length_spline

    # M₀ at the points' current phase (Eqn 10, model.isometric_moment), summed on the
    # lattice of that phase over [−0.6, 1.6] h, where f/(f+g) lives: the same sum as over
    # the grid's points while they cover it, and still defined at the far ends of the
    # root bracket, where the grid's points lie outside it and their own sum vanishes
    lattice = dxi * np.arange(np.floor(-0.6 / dxi) - 1, np.ceil(1.6 / dxi) + 2)

    def f_ce(n, l):
        x = offs + k * l - c
        xl = lattice + (x[0] % dxi)
        f, g = rates.smoothed_rates(xl, P.f1, P.g1, P.g2, P.g3, P.sigma)
        return P.F_max * dxi * np.dot(n, x) / isometric_moment(f, g, xl, dxi)

    def l_ce_of(n, l_mtc):
        def r(l):
            return (elements.see_force(l_mtc - l, P.F_max, P.l_see_slack, P.eps_see)
                    - elements.pee_force(l, P.F_max, P.l_pee_slack, P.eps_pee)
                    - f_ce(n, l)
                    - elements.reg_force(l, P.F_max, P.l_ce_opt, P.eps_reg))
        return brentq(r, 0.3 * P.l_ce_opt, min(l_mtc, 3 * P.l_ce_opt), xtol=1e-15, rtol=1e-14)

    def rhs(t, y, stim):
        n, gamma = y[:N], y[N]
        l_mtc = float(spline(t))
        l_ce = l_ce_of(n, l_mtc)
        x = offs + k * l_ce - c
        f, g = rates.smoothed_rates(x, P.f1, P.g1, P.g2, P.g3, P.sigma)
        q = elements.active_state(gamma, P.kappa, P.n_coop)
        fiso = elements.f_isom(l_ce, P.l_ce_opt, P.width)
        dn = q * fiso * f - (f + g) * n
        dg = elements.gamma_rate(gamma, stim, P.tau_act, P.tau_deact)
        return np.concatenate([dn, [dg]])

    z0, g0 = rest_state(P, float(trial.l_mtc[0]))
    y = np.concatenate([np.zeros(N), [g0]])
    edges = trial.stimulus_intervals(P.pulse_width).ravel()
    bounds = np.unique(np.concatenate([[trial.t[0], trial.t[-1]],
                                       edges[(edges > trial.t[0]) & (edges < trial.t[-1])]]))
    force = np.empty(trial.t.size)
    nfev = 0
    for t0, t1 in zip(bounds[:-1], bounds[1:]):
        stim = float(trial.stim_at([0.5 * (t0 + t1)], P.pulse_width)[0])
        mask = (trial.t >= t0) & (trial.t <= t1)
        sol = solve_ivp(rhs, (t0, t1), y, method="BDF", t_eval=trial.t[mask], args=(stim,),
                        rtol=rtol, atol=atol)
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed on [{t0}, {t1}]: {sol.message}")
        nfev += sol.nfev
        for j, ti in zip(np.flatnonzero(mask), sol.t):
            n = sol.y[:N, list(sol.t).index(ti)]
            lm = float(spline(ti))
            force[j] = elements.see_force(lm - l_ce_of(n, lm), P.F_max, P.l_see_slack, P.eps_see)
        y = sol.y[:, -1]
    return force, {"n_states": N + 1, "nfev": nfev}


def main(argv=None) -> int:
    """Run the baseline on the benchmark trial and print its wall time."""
    import argparse
    import time

    import huxley_casadi as hc
    from benchmark_trial import bench_trial

    ap = argparse.ArgumentParser(description="The scipy solve_ivp baseline of the benchmark "
                                             "(1 s sinusoid, 0.5 mm, 2 Hz, virtual animal 1).")
    ap.add_argument("--rtol", type=float, default=1e-6, help="solve_ivp rtol (default: %(default)s)")
    args = ap.parse_args(argv)
    p = hc.Parameters.virtual_animal(1)
    t0 = time.perf_counter()
    force, info = simulate_scipy(p, bench_trial(p), rtol=args.rtol)
    print(f"scipy baseline: {time.perf_counter() - t0:.1f} s wall, {info}")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
