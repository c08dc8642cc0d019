"""The IDAS path of a simulation: CasADi's IDAS on a fixed bond-length grid covering the
trial's CE excursion (``idas``), the reference integrator; with l̃_CE re-solved from the
force balance at every output, and forward sensitivities as the Jacobian of the symbolic
outputs.
"""
from __future__ import annotations

import time
from functools import lru_cache

import casadi as ca
import numpy as np

from .. import elements
from ..grid import BondGrid
from ..idas import make_integrator
from ..model import HuxleyModel
from ..parameters import Parameters
from ..trial import Trial
from .base import Backend, cumulative_rows
from .result import SimulationError, first_line


@lru_cache(maxsize=16)
def _model(n_points: int, dxi: float) -> HuxleyModel:
    return HuxleyModel(BondGrid(dxi=dxi, x_lo=0.0, x_hi=(n_points - 1) * dxi))


def ce_length_bounds(params: Parameters, trial: Trial, force_bound: float = 2.0) -> tuple[float, float]:
    """Bounds on l_CE over a trial, from its l_MTC range (for a fixed grid, IDAS).

    Shortest: l_MTC,min less the SEE at ``force_bound`` × F_max. Longest: the SEE at its
    slack length, or the CE at rest when the SEE is slack (then l_CE = l_CE,opt).
    """
    P = params
    l_see_hi = elements.see_length(force_bound * P.F_max, P.F_max, P.l_see_slack, P.eps_see)
    lo = float(trial.l_mtc.min()) - float(l_see_hi)
    hi = max(float(trial.l_mtc.max()) - P.l_see_slack, P.l_ce_opt)
    margin = 0.005 * P.l_ce_opt
    return lo - margin, hi + margin


def _z_solver(mdl: HuxleyModel) -> ca.Function:
    """l̃_CE from the force balance given x, l_MTC, anchor and p (Newton, IFT derivatives)."""
    x = ca.vertcat(mdl.n, mdl.gamma)
    G = ca.Function("alg_z", [mdl.z, ca.vertcat(x, mdl.l_mtc, mdl.c, mdl.p)], [mdl.alg_expr])
    return ca.rootfinder("z_newton", "newton", G, {"abstol": 1e-13, "abstolStep": 1e-16,
                                                     "max_iter": 30})


class IdasBackend(Backend):
    """A trial's IDAS runs. The fixed grid covers the CE excursion of the parameters it is
    built for (:meth:`build`; by default those of the first run); ``dxi``, ``x_lo``,
    ``x_hi`` are the region it keeps covered."""

    method = "idas"

    def __init__(self, trial: Trial, pulse_width: float, *, dxi: float, x_lo: float,
                 x_hi: float, options: dict):
        super().__init__(trial, pulse_width, dxi, x_lo, x_hi)
        self.options = options
        self._idas = None
        self._idas_grid = None
        self._z_polish_key = self._z_polish_fun = None
        self._sens_key = self._sens_fun = None

    def build(self, params: Parameters):
        lo, hi = ce_length_bounds(params, self.trial)
        bg = BondGrid.covering(lo, hi, params.x_per_m, self.dxi, self.x_lo, self.x_hi)
        self._idas_grid = (bg, hi)
        self.model = _model(bg.n_points, self.dxi)
        self._idas = make_integrator(self.model, self.grid, self.options)

    def prepare(self, params: Parameters) -> float:
        if self._idas is not None:
            return 0.0
        t0 = time.perf_counter()
        self.build(params)
        return time.perf_counter() - t0

    def _anchor(self, params: Parameters) -> float:
        bg, l_ref = self._idas_grid
        return bg.anchor(l_ref, params.x_per_m)

    def _l_mtc(self) -> np.ndarray:
        """l_MTC at every output time: the intervals' starts, then the grid's end."""
        return np.concatenate([self.U[3], [float(self.trial.length_spline(self.grid[-1]))]])

    def run(self, params: Parameters):
        z0, g0 = self.initial_state(params)
        p = params.to_vector()
        c = self._anchor(params)
        x0 = np.concatenate([np.zeros(self.model.N), [g0]])
        try:
            res = self._idas(x0=x0, z0=z0, p=np.concatenate([p, [c]]), u=self.U)
        except RuntimeError as e:
            raise SimulationError(f"trial {self.trial.name!r}: IDAS failed: {first_line(e)}") from None
        xf = np.column_stack([x0, np.asarray(res["xf"])])
        z_idas = np.concatenate([[z0], np.asarray(res["zf"]).ravel()])
        lm = self._l_mtc()
        outf = self.model.output_function.map(xf.shape[1])
        res_idas = np.asarray(outf(xf, z_idas, lm, c, p))[HuxleyModel.OUTPUTS.index("residual")]
        # l̃_CE is re-solved from the force balance at every output, as on the
        # sensitivity path: IDAS's Newton test is a WRMS norm over all N + 2 states, in
        # which the one algebraic component weighs 1/√N, and with M₀ at the current
        # phase (Eqn 10) the balance is curved on the scale of a cell, so IDAS leaves
        # residuals up to ~2e-8 F_max (a nonlin_conv_coeff 100× smaller still leaves
        # 5e-9, for +30 % evaluations). The state x is IDAS's; z is then consistent.
        try:
            zf = np.asarray(self._z_polish(xf.shape[1])(
                z_idas.reshape(1, -1), np.vstack([xf, lm.reshape(1, -1),
                                                  np.tile(np.r_[c, p][:, None], xf.shape[1])]))).ravel()
        except RuntimeError as e:
            raise SimulationError(f"trial {self.trial.name!r}: IDAS output: force balance "
                                  f"not solved: {first_line(e)}") from None
        Y = np.asarray(outf(xf, zf, lm, c, p))
        # the quadratures (∫J1, ∫J2, ∫γ from the start, idas.QUADRATURES) as increments
        # per interval, and no bridge lost (the fixed grid covers the excursion)
        q = np.column_stack([np.zeros(3), np.asarray(res["qf"])])
        inc = np.vstack([np.diff(q, axis=1), np.zeros((1, q.shape[1] - 1))])
        Y = np.vstack([Y, cumulative_rows(inc, p)])
        st = self._idas.stats()
        stats = {k: st[k] for k in ("nsteps", "nfevals", "nlinsetups", "netfails", "nniters")
                 if k in st}
        stats["idas_max_residual_rel"] = float(np.max(np.abs(res_idas))) / params.F_max
        stats["max_dz_polish"] = float(np.max(np.abs(zf - z_idas)))
        return Y, stats

    def _z_polish(self, n: int) -> ca.Function:
        """:func:`_z_solver` mapped over ``n`` outputs (built once per IDAS grid)."""
        key = (id(self.model), n)
        if self._z_polish_key != key:
            self._z_polish_fun = _z_solver(self.model).map(n)
            self._z_polish_key = key
        return self._z_polish_fun

    def symbolic_outputs(self, p: ca.MX, params: Parameters) -> ca.MX:
        if self._idas is None:
            self.build(params)
        z0 = self.rest_z(p, params)
        g0 = p[Parameters.NAMES.index("gamma_rest")]
        c = self._anchor(params)
        mdl = self.model
        x0 = ca.vertcat(ca.MX.zeros(mdl.N), g0)
        res = self._idas(x0=x0, z0=z0, p=ca.vertcat(p, c), u=self.U)
        xf = ca.horzcat(x0, res["xf"])
        lm = self._l_mtc()
        # CasADi's IDAS sensitivities of algebraic outputs are reported wrong upstream. As
        # a precaution only x is taken from IDAS and l̃_CE is re-solved from the force
        # balance at every output time (derivatives by the implicit function theorem);
        # tests/test_simulation.py checks the result against central differences.
        zg = ca.horzcat(z0, res["zf"])
        zf = _z_solver(mdl).map(self.grid.size)(zg, ca.vertcat(xf, lm.reshape(1, -1),
                                                            ca.repmat(ca.vertcat(c, p), 1, self.grid.size)))
        Y = mdl.output_function.map(self.grid.size)(xf, zf, lm.reshape(1, -1), c, p)
        return Y[:, self.sample_index.tolist()]

    def sensitivities(self, params: Parameters, names: tuple):
        """CasADi's forward sensitivities of the integrator: the Jacobian of the symbolic
        outputs (built once per set of names)."""
        idx = [Parameters.NAMES.index(n) for n in names]
        theta = ca.MX.sym("theta", len(idx))
        pnum = params.to_vector()
        p = ca.vertcat(*[theta[idx.index(i)] if i in idx else pnum[i]
                         for i in range(len(pnum))])
        if self._sens_key != names:
            Y = self.symbolic_outputs(p, params)
            force = Y[HuxleyModel.OUTPUTS.index("force"), :].T
            self._sens_fun = ca.Function("sens", [theta], [force, ca.jacobian(force, theta)])
            self._sens_key = names
        try:
            f, J = self._sens_fun(pnum[idx])
        except RuntimeError as e:
            raise SimulationError(f"trial {self.trial.name!r}: IDAS sensitivities failed: "
                                  f"{first_line(e)}") from None
        return np.asarray(f).ravel(), np.asarray(J)
