"""The collocation sensitivity step with its per-point work in loops (docs/numerics.md).

:class:`RadauStepper`'s sensitivity step is one straight-line SX function: its compiled
code grows with the bond-length window (4.8 MB for the default 131 points, 0.025 h's
needs splitting to compile at all) and runs at about three times the cost per instruction
of the plain step, whose code fits the cache. :class:`LoopStepper` computes the same step
(forces, states and sensitivities within rounding: test) with code that does not grow
with the window:

* the per-point part of the stages — Eqn 9, the smoothed rates (MODEL.md §5), the 2 × 2
  Radau IIA system of Eqn 7 (:func:`collocation.collocation_solve`) and the points' terms
  of the two sums of Eqn 10 — is one small SX function per pruning pattern
  (:meth:`RadauStepper.kink_pattern`), ``map``-ped over its run of points: a C loop. Each
  returns its own forward derivatives, along the stage lengths (Newton) or along every
  direction of the sensitivity step, in the same call: CasADi's AD through a call would
  map the one-direction derivative over repeated inputs, once per direction;
* the maps accumulate the points' terms of the sums themselves (``reduce_out``); the
  window's shift of n and of its sensitivities, the reservoir sums and the
  implicit-function chain are MX vector operations (loops too);
* the scalar parts (re-anchoring count, γ, q, l_MTC at the stages, the force balance of
  Eqn 2 from the sums, the post-step) are small SX functions called from MX, built from
  the same library pieces as the unrolled step.

Only the sensitivity step (force outputs, one sample per step) is laid out this way;
the plain step, whose code fits the cache, stays :class:`RadauStepper`'s (measured
faster: docs/numerics.md, "The sensitivity step in loops").
"""
from __future__ import annotations

from functools import cached_property

import casadi as ca
import numpy as np

from . import elements, rates
from ._math import Phi, phi
from .collocation import RadauStepper, collocation_solve

#: shared inputs of a point function: Z (2), c, k, q·f_isom (2), dt, f1, g1, g2, g3, σ, l_CE,opt
_N_SHARED = 13
#: scalar quantities of the pre-step: c, k, q (2), l_MTC (2), dt, reservoir moments at the
#: two stages (4), l̃_CE, dl̃_CE/dt, γ at the step's end, the predictor Z0 (2)
_N_PRE = 16


class LoopStepper(RadauStepper):
    """:class:`RadauStepper` whose :meth:`sensitivity_step` runs the per-point work in loops
    (module docstring). Unrolled Newton, force outputs, one sample per step."""

    def __init__(self, model, **kw):
        super().__init__(model, **kw)
        if self.newton != "unrolled" or self.outputs != "force" or self.samples != 1:
            raise ValueError("LoopStepper: unrolled Newton, force outputs and one sample per "
                             "step only")

    # -- the point functions ------------------------------------------------------------
    @cached_property
    def _runs(self) -> list[tuple[int, int, tuple[str, str]]]:
        """(first point, end, pattern) for every run of points of one pruning pattern."""
        centres = self.model.grid.x_lo + self.model.grid.offsets
        pats = [self.kink_pattern(xc) for xc in centres]
        runs, j0 = [], 0
        for j in range(1, len(pats) + 1):
            if j == len(pats) or pats[j] != pats[j0]:
                runs.append((j0, j, pats[j0]))
                j0 = j
        return runs

    def _point_expr(self, pat):
        """One point's (offset, n0, shared) → N2 and its terms of the two stages' sums of
        Eqn 10, [N1 x1, N2 x2, n_iso(x1) x1, n_iso(x2) x2] (SX), for pruning pattern
        ``pat``: the expressions of :meth:`RadauStepper._stages` for that point."""
        off, n0, sh = ca.SX.sym("off"), ca.SX.sym("n0"), ca.SX.sym("sh", _N_SHARED)
        Z, c, k, qf, dt = sh[0:2], sh[2], sh[3], sh[4:6], sh[6]
        f1, g1, g2, g3, sig, lopt = (sh[i] for i in range(7, 13))
        xs, alpha, beta, iso = [], [], [], []
        for i in range(2):
            l_ce = Z[i] * lopt
            x = off + k * l_ce - c                                       # Eqn 9
            nrm = [None] * 4
            for kink, (iP, ip), kind in zip((0.0, 1.0), ((0, 2), (1, 3)), pat):
                if kind == "erf":
                    u = (x - kink) / sig
                    nrm[iP], nrm[ip] = Phi(u), phi(u)
                else:
                    nrm[iP], nrm[ip] = float(kind), 0.0
            f, g = rates.rates_from_normals(x, nrm, f1, g1, g2, g3, sig)
            xs.append(x)
            alpha.append(qf[i] * f)                                      # Eqn 7 input
            beta.append(f + g)
            # M₀'s term (model.isometric_moment: a structurally zero f adds nothing)
            iso.append(ca.SX(0.0) if ca.SX(f).is_zero() else f / (f + g) * x)
        N1, N2 = collocation_solve(n0, alpha, beta, dt)
        return off, n0, sh, N2, ca.vertcat(N1 * xs[0], N2 * xs[1], iso[0], iso[1])

    def _point_maps(self, D: int) -> list[tuple[int, int, ca.Function]]:
        """Per run: the point function mapped over the run's points, with ``D`` forward
        directions (inputs off, n0, shared, dn0 [1 × D], dshared [13 × D]; outputs N2,
        the sum terms, dN2 [1 × D], their derivatives [4 × D]), or none (D = 0). The sum
        terms and their derivatives are summed over the run by the map itself."""
        key = f"_maps_{D}"
        if key not in self.__dict__:
            out = []
            for a, b, pat in self._runs:
                off, n0, sh, N2, terms = self._point_expr(pat)
                name = f"point{D}_{pat[0]}_{pat[1]}"
                if D == 0:
                    one = ca.Function(name, [off, n0, sh], [N2, terms], {"cse": True})
                    reduced_in, reduced_out = [2], [1]
                else:
                    dn0, dsh = ca.SX.sym("dn0", 1, D), ca.SX.sym("dsh", _N_SHARED, D)
                    seed = ca.vertcat(dn0, dsh)
                    v = ca.vertcat(n0, sh)
                    one = ca.Function(name, [off, n0, sh, dn0, dsh],
                                      [N2, terms, ca.jtimes(N2, v, seed), ca.jtimes(terms, v, seed)],
                                      {"cse": True})
                    reduced_in, reduced_out = [2, 4], [1, 3]
                out.append((a, b, one.map(f"{name}_map{a}", "serial", b - a, reduced_in,
                                          reduced_out)))
            self.__dict__[key] = out
        return self.__dict__[key]

    def _points(self, n, sh, dn=None, dsh=None):
        """(S4, N2, dS4, dN2): S4 = Δξ Σ_j [N1 x1, N2 x2, n_iso x1, n_iso x2] (the sums of
        Eqn 10 at the two stages), N2 the stage-2 values; with seeds ``dn`` (N × D) and
        ``dsh`` (13 × D), their derivatives (MX)."""
        dxi, offs = self.model.grid.dxi, self.model.grid.offsets
        D = 0 if dsh is None else dsh.shape[1]
        N2, S4, dN2, dS4 = [], 0, [], 0
        for a, b, fun in self._point_maps(D):
            m = b - a
            off = ca.DM(offs[a:b]).T
            if D == 0:
                n2, s4 = fun(off, n[a:b].T, sh)
            else:
                n2, s4, dn2, ds4 = fun(off, n[a:b].T, sh, ca.reshape(dn[a:b, :].T, 1, D * m), dsh)
                dN2.append(ca.reshape(dn2, D, m).T)
                dS4 = dS4 + ds4
            N2.append(n2)
            S4 = S4 + s4
        N2 = ca.horzcat(*N2).T
        return (dxi * S4, N2, None, None) if D == 0 else (dxi * S4, N2, dxi * dS4, ca.vertcat(*dN2))

    # -- the scalar parts (SX functions) -------------------------------------------------
    @staticmethod
    def _unpack(Q) -> dict:
        return dict(c=Q[0], k=Q[1], qs=Q[2:4], lm=Q[4:6], dt=Q[6],
                    A=((Q[7], Q[8]), (Q[9], Q[10])), z=Q[11], zdot=Q[12], gam1=Q[13],
                    Z0=Q[14:16])

    @cached_property
    def _pre_parts(self):
        """(shift count m, pre-step scalars) as SX functions of the carried scalars
        [γ, l̃_CE, c, A0, A1, dl̃_CE/dt], with the bridges leaving the window at the left
        already added to A0, A1 (:meth:`RadauStepper._pre` with n = 0: nothing leaves
        there, nothing shifts)."""
        p = self.model.p
        z, c = ca.SX.sym("z"), ca.SX.sym("c")
        count = ca.Function("shift_count", [z, c, p], [self._shift_count(z, c)])
        xs, U = ca.SX.sym("xs", 6), ca.SX.sym("U", self.n_input)
        pre = self._pre(ca.vertcat(ca.DM.zeros(self.N), xs), U)
        A = pre["A"]
        Q = ca.vertcat(pre["c"], pre["k"], pre["qs"], pre["lm"], pre["dt"], A[0][0], A[0][1],
                       A[1][0], A[1][1], pre["z"], pre["zdot"], pre["gam"][1], pre["Z0"])
        return count, (xs, U, Q)

    def _shared(self, Z, q):
        P = self.model.P
        fiso = [elements.f_isom(Z[i] * P["l_ce_opt"], P["l_ce_opt"], P["width"])
                for i in range(2)]                                          # Eqn 4
        return ca.vertcat(Z, q["c"], q["k"], q["qs"][0] * fiso[0], q["qs"][1] * fiso[1],
                          q["dt"], P["f1"], P["g1"], P["g2"], P["g3"], P["sigma"],
                          P["l_ce_opt"])

    def _balance(self, Z, q, S4):
        """The stage residuals of Eqn 2 from the sums (Eqn 10 by
        ``HuxleyModel.ce_force_from_sums``) and the reservoir moments."""
        m = self.model
        P = m.P
        lce = [Z[i] * P["l_ce_opt"] for i in range(2)]
        A, k, lm = q["A"], q["k"], q["lm"]
        mom = [A[i][1] + k * lce[i] * A[i][0] for i in range(2)]
        return ca.vertcat(*[m.force_balance(None, lce[i], lm[i], None,
                                            f_ce=m.ce_force_from_sums(S4[i], S4[2 + i], mom[i]))
                            for i in range(2)])

    def _post_scalars(self, Z, q, S4, n_last):
        """(res, [γ, l̃_CE, c, A0, A1, dl̃_CE/dt] after the step, y): the post-step of
        :meth:`RadauStepper._post_res` (force outputs, one sample) without n."""
        m = self.model
        P = m.P
        res = self._balance(Z, q, S4)
        k, c = q["k"], q["c"]
        l_ce = Z[1] * P["l_ce_opt"]
        lag = ca.fmax(ca.fabs(k * Z[0] * P["l_ce_opt"] - c - m.grid.x_lo),
                      ca.fabs(k * l_ce - c - m.grid.x_lo))
        A0e, A1e = q["A"][1]
        scalars = ca.vertcat(q["gam1"], Z[1], c, A0e, A1e, (Z[1] - q["z"]) / q["dt"])
        f_see = elements.see_force(q["lm"][1] - l_ce, P["F_max"], P["l_see_slack"], P["eps_see"])
        y = ca.vertcat(f_see, res[1] * P["F_max"], ca.fabs(n_last), lag, ca.mmax(ca.fabs(res)))
        return res, scalars, y

    @cached_property
    def _syms(self):
        return ca.SX.sym("Z", 2), ca.SX.sym("Q", _N_PRE), ca.SX.sym("S4", 4)

    @cached_property
    def _newton_parts(self):
        """SX functions of Newton's iteration: the shared inputs and ∂/∂Z; the residual,
        ∂/∂Z and ∂/∂S4; the update."""
        Z, Q, S4 = self._syms
        p = self.model.p
        q = self._unpack(Q)
        sh = self._shared(Z, q)
        res = self._balance(Z, q, S4)
        G, J = ca.SX.sym("G", 2), ca.SX.sym("J", 2, 2)
        return (ca.Function("shared", [Z, Q, p], [sh, ca.jacobian(sh, Z)]),
                ca.Function("balance", [Z, Q, S4, p],
                            [res, ca.jacobian(res, Z), ca.jacobian(res, S4)]),
                ca.Function("newton_update", [Z, G, J], [self._update(Z, G, J)]))

    # -- the step in MX -----------------------------------------------------------------
    def _pre_mx(self, X, U, p, S=None, Dp=None):
        """(shifted n, pre-step scalars Q) at the start of a step (MX); with the
        sensitivities S and dp/dθ = Dp, also their derivatives (N × nθ, 16 × nθ)."""
        N, dxi = self.N, self.model.grid.dxi
        n, xs = X[:N], X[N:]
        count, (xq, Uq, Q_expr) = self._pre_parts
        m = count(xs[1], xs[2], p)
        # the bridges leaving at the left join the reservoir (RadauStepper._pre)
        j = ca.DM(np.arange(N))
        mask = ca.if_else(j < -m, 1.0, 0.0)
        leaving = mask * n * dxi
        L0, L1 = ca.sum1(leaving), ca.dot(leaving, j * dxi - xs[2])
        xs2 = ca.vertcat(xs[:3], xs[3] + L0, xs[4] + L1, xs[5])
        n_shifted = self._shift(n, m)
        pq = self.model.p
        if S is None:
            return n_shifted, ca.Function("pre_scalars", [xq, Uq, pq], [Q_expr])(xs2, U, p)
        nth = S.shape[1]
        dn, dxs = S[:N, :], S[N:, :]
        dleaving = ca.repmat(mask * dxi, 1, nth) * dn          # (m is piecewise constant)
        dL0 = ca.sum1(dleaving)
        dL1 = ca.mtimes((j * dxi - xs[2]).T, dleaving) - dxs[2, :] * L0
        dxs2 = ca.vertcat(dxs[:3, :], dxs[3, :] + dL0, dxs[4, :] + dL1, dxs[5, :])
        dxq, dpq = ca.SX.sym("dxs", 6, nth), ca.SX.sym("dp", pq.numel(), nth)
        fwd = ca.Function("pre_scalars_fwd", [xq, Uq, pq, dxq, dpq],
                          [Q_expr, ca.jtimes(Q_expr, ca.vertcat(xq, pq), ca.vertcat(dxq, dpq))])
        Q, dQ = fwd(xs2, U, p, dxs2, Dp)
        return n_shifted, Q, self._shift(dn, m), dQ

    def _newton_base(self, X, U, p, pre, Zs, res_s):
        """In MX (the sensitivity step): the same iterations as the unrolled step's, with
        the Jacobian from the point functions' own derivatives along Z."""
        if not isinstance(X, ca.MX):
            return super()._newton_base(X, U, p, pre, Zs, res_s)
        shared, balance, update = self._newton_parts
        n, Q = self._pre_mx(X, U, p)
        Z, J = self._unpack(Q)["Z0"], None
        for it in range(self.iterations + self.chord):
            sh, dsh_dZ = shared(Z, Q, p)
            if it < self.iterations:
                S4, _, dS4, _ = self._points(n, sh, ca.MX.zeros(self.N, 2), dsh_dZ)
                G, G_Z, G_S = balance(Z, Q, S4, p)
                J = G_Z + ca.mtimes(G_S, dS4)
            else:
                G = balance(Z, Q, self._points(n, sh)[0], p)[0]
            Z = update(Z, G, J)
        return Z

    def sensitivity_step(self, theta: tuple[str, ...]) -> ca.Function:
        """:meth:`RadauStepper.sensitivity_step`, laid out in loops: the same inputs,
        outputs and implicit-function chain."""
        names = self.model.param_names
        idx = [names.index(t) for t in theta]
        nth, nx, N = len(idx), self.n_state, self.N
        D = 2 + nth
        X, U = ca.MX.sym("X", nx), ca.MX.sym("U", self.n_input)
        p, S, Zm = ca.MX.sym("p", self.model.p.numel()), ca.MX.sym("S", nx, nth), ca.MX.sym("Z", 2)
        Dp = ca.DM.zeros(p.numel(), nth)
        for j, i in enumerate(idx):
            Dp[i, j] = 1.0
        n, Q, dn, dQ = self._pre_mx(X, U, p, S, Dp)
        # every direction: the two along Z, then the nθ along [S; dp/dθ]
        dZ_all = ca.horzcat(ca.DM.eye(2), ca.DM.zeros(2, nth))
        dQ_all = ca.horzcat(ca.MX.zeros(_N_PRE, 2), dQ)
        dp_all = ca.horzcat(ca.DM.zeros(p.numel(), 2), Dp)
        Zs, Qs, S4s = self._syms
        ps = self.model.p
        dZs, dQs, dps = (ca.SX.sym("dZ", 2, D), ca.SX.sym("dQ", _N_PRE, D),
                         ca.SX.sym("dp", ps.numel(), D))
        sh_expr = self._shared(Zs, self._unpack(Qs))
        shared_fwd = ca.Function("shared_fwd", [Zs, Qs, ps, dZs, dQs, dps], [
            sh_expr, ca.jtimes(sh_expr, ca.vertcat(Zs, Qs, ps), ca.vertcat(dZs, dQs, dps))])
        sh, dsh = shared_fwd(Zm, Q, p, dZ_all, dQ_all, dp_all)
        S4, N2, dS4, dN2 = self._points(n, sh, ca.horzcat(ca.MX.zeros(N, 2), dn), dsh)
        # the post-step's scalars and their derivatives; n⁺ = N2 enters X⁺ as it is
        n_last, dS4s = ca.SX.sym("n_last"), ca.SX.sym("dS4", 4, D)
        res, scalars, y = self._post_scalars(Zs, self._unpack(Qs), S4s, n_last)
        rows = ca.vertcat(res, scalars, y[0])
        post_fwd = ca.Function("post_fwd", [Zs, Qs, S4s, n_last, ps, dZs, dQs, dS4s, dps], [
            scalars, y, ca.jtimes(rows, ca.vertcat(Zs, Qs, S4s, ps),
                                  ca.vertcat(dZs, dQs, dS4s, dps))])
        scal, yv, T_s = post_fwd(Zm, Q, S4, N2[-1], p, dZ_all, dQ_all, dS4, dp_all)
        T = ca.vertcat(T_s[:2, :], dN2, T_s[2:, :])        # rows: res; X⁺ = [n⁺; scalars]; force
        dX_new, dforce = self._implicit_chain(T[:, :2], T[:, 2:], nx)
        body = ca.Function("sens_body", [Zm, X, S, U, p],
                           [ca.vertcat(N2, scal), ca.vec(dX_new), yv, self._dforce_out(dforce)])
        return self._sens_step_of(body, X, S, U, p, None, None, None, fuse=False)
