"""The DAE for CasADi's IDAS integrator, on a fixed grid covering a trial (docs/model.md §6).

IDAS gets the model as it stands in docs/model.md: differential ``x = [n, γ]``, algebraic
``z = l̃_CE``. The inputs change per interval of the integration grid (piecewise constant
``u = (stim, xb, t_k, a0…a3)``, l_MTC(t) = Σ a_i (t − t_k)^i): CasADi (≥ 3.6) stops at every
grid point, so stimulus edges — grid points — are never stepped over. The grid of material
points is fixed for the trial and covers its whole CE excursion (BondGrid.covering): IDAS
is the reference integrator, the moving window of the collocation is checked against it.

Quadratures: the detachment fluxes J1, J2 (Eqn 11) and γ (Eqn 12), integrated by IDAS
along the trajectory (without error control of their own: they follow the states' steps),
so that the energetics take the integrals, not samples of the rates (:data:`QUADRATURES`).
"""
from __future__ import annotations

import casadi as ca

from .model import HuxleyModel


#: the quadrature states of :func:`dae_dict`, integrals from the start: ∫J1, ∫J2 [−], ∫γ [s]
QUADRATURES = ("j1", "j2", "gamma")


def dae_dict(model: HuxleyModel) -> dict:
    """The DAE of ``model`` in CasADi's integrator form, with ``p = [params; anchor]``
    and the :data:`QUADRATURES` as ``quad``."""
    t = ca.SX.sym("t")
    u = ca.SX.sym("u", 7)
    stim, xb, tk, a = u[0], u[1], u[2], u[3:7]
    tau = t - tk
    l_mtc = a[0] + a[1] * tau + a[2] * tau ** 2 + a[3] * tau ** 3
    subs_from = ca.vertcat(model.stim, model.xb, model.l_mtc)
    subs_to = ca.vertcat(stim, xb, l_mtc)
    out = model.output_expr
    quad = ca.vertcat(*[out[name] for name in QUADRATURES])
    ode, alg, quad = ca.substitute([model.ode_expr, model.alg_expr, quad], [subs_from],
                                   [subs_to])
    return {"x": ca.vertcat(model.n, model.gamma), "z": model.z,
            "p": ca.vertcat(model.p, model.c), "u": u, "t": t, "ode": ode, "alg": alg,
            "quad": quad}


DEFAULT_OPTIONS = {
    "abstol": 1e-9,
    "reltol": 1e-7,
    "linear_solver": "csparse",   # the Jacobian is an arrowhead: sparse LU, not dense QR
    "max_num_steps": 200000,
    "calc_ic": False,             # the simulator passes consistent initial values (the rest state)
    "max_order": 5,
    # IDAS's default Newton test (0.33) leaves force-balance residuals ~1e-7 F_max; 0.01
    # brings them below 1e-9 F_max for ~10 % more residual evaluations (measured)
    "nonlin_conv_coeff": 0.01,
}


def make_integrator(model: HuxleyModel, grid, options: dict | None = None) -> ca.Function:
    """An IDAS integrator over the time grid ``grid`` (outputs at grid[1:])."""
    opts = dict(DEFAULT_OPTIONS)
    opts.update(options or {})
    return ca.integrator("idas_trial", "idas", dae_dict(model), float(grid[0]),
                         [float(g) for g in grid[1:]], opts)
