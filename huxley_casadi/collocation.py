"""Radau IIA collocation of the DAE on a moving bond-length window (MODEL.md §5–6).

One step of the 2-stage Radau IIA method (order 3, stiffly accurate, L-stable — the
detachment rates reach 1e5 s⁻¹) over an interval of the integration grid, as one CasADi
Function; a trial is the step ``mapaccum``-ed over its intervals (CasADi's sysid pattern).

Structure used, and why it is fast:

* Given the two stage values of l̃_CE, the collocation equations of every material point
  are a 2×2 *linear* system (Eqn 7 is linear in n); it is solved in closed form. The only
  nonlinear unknowns left are the two stage lengths, found by Newton (CasADi
  ``rootfinder``) on the force balance (Eqn 2) at the two stages. Derivatives of the step
  follow from the implicit function theorem, exactly.
* γ obeys a linear ODE with a constant input over a step (stimulus edges are grid points),
  so it is integrated exactly.
* The grid is a fixed-size window ``[x_lo, x_hi]`` of material points. At the start of each
  step it is re-anchored by a whole number of cells (at most ``max_shift``) to follow the
  CE: point j takes the value of point j − m, entering points carry n = 0. The shift only
  relabels material points (exact, MODEL.md §5); the window's edges carry n ≈ 0, which is
  checked along every simulation (output ``n_edge``).
"""
from __future__ import annotations

from functools import cached_property

import casadi as ca
import numpy as np

from .model import HuxleyModel

# Radau IIA, two stages
_C = (1.0 / 3.0, 1.0)
_A = ((5.0 / 12.0, -1.0 / 12.0), (3.0 / 4.0, 1.0 / 4.0))

#: layout of the per-interval input (see Trial.interval_inputs, with dt instead of t_k)
U_NAMES = ("stim", "dt", "a0", "a1", "a2", "a3")


class RadauStepper:
    """The collocation step on ``model``'s window.

    The carried state is ``[n (N), γ, l̃_CE, c]`` (c the anchor); the interval input is
    (stim, dt, a0…a3) with l_MTC(τ) = Σ a_i τ^i on the interval; ``p`` the parameters.
    """

    def __init__(self, model: HuxleyModel, max_shift: int = 6, abstol: float = 1e-12,
                 max_iter: int = 30):
        self.model = model
        self.max_shift = max_shift
        self.abstol = abstol
        self.max_iter = max_iter
        self.N = model.N

    @property
    def n_state(self) -> int:
        return self.N + 3

    @cached_property
    def _stage_functions(self):
        """SX: residual of the two stage force balances, and the stage values of n."""
        m = self.model
        N = self.N
        P = m.P
        Z = ca.SX.sym("Z", 2)           # stage values of l̃_CE
        n0 = ca.SX.sym("n0", N)
        q = ca.SX.sym("q", 2)           # active state at the stages
        lm = ca.SX.sym("lm", 2)         # l_MTC at the stages
        c = ca.SX.sym("c")
        dt = ca.SX.sym("dt")
        p = m.p
        offs = ca.DM(m.grid.offsets)
        xs, alpha, beta, lce = [], [], [], []
        for i in range(2):
            l_ce = Z[i] * P["l_ce_opt"]
            x = offs + m.x_per_m * l_ce - c
            f, g = m.rates_at(x)
            _, fiso = m.activation(0.0, l_ce)
            xs.append(x)
            lce.append(l_ce)
            alpha.append(q[i] * fiso * f)
            beta.append(f + g)
        (a11, a12), (a21, a22) = _A
        # (I + dt A diag(β)) N = n0 + dt A α, per point, by Cramer's rule
        m11 = 1 + dt * a11 * beta[0]
        m12 = dt * a12 * beta[1]
        m21 = dt * a21 * beta[0]
        m22 = 1 + dt * a22 * beta[1]
        r1 = n0 + dt * (a11 * alpha[0] + a12 * alpha[1])
        r2 = n0 + dt * (a21 * alpha[0] + a22 * alpha[1])
        det = m11 * m22 - m12 * m21
        N1 = (r1 * m22 - m12 * r2) / det
        N2 = (m11 * r2 - m21 * r1) / det
        res = ca.vertcat(m.force_balance(N1, lce[0], lm[0], xs[0]),
                         m.force_balance(N2, lce[1], lm[1], xs[1]))
        args = [Z, n0, q, lm, c, dt, p]
        names = ["Z", "n0", "q", "lm", "c", "dt", "p"]
        G = ca.Function("stage_residual", args, [res], names, ["res"])
        Nend = ca.Function("stage_n", args, [N2], names, ["n_end"])
        return G, Nend

    @cached_property
    def rootfinder(self) -> ca.Function:
        G, _ = self._stage_functions
        return ca.rootfinder("stage_newton", "newton", G,
                             {"abstol": self.abstol, "max_iter": self.max_iter,
                              "error_on_fail": False, "line_search": False})

    def _shift(self, n, m):
        """Point j takes the value of point j − m (m in [−S, S]); entering points get 0."""
        N = self.N
        out = ca.MX.zeros(N) if isinstance(n, ca.MX) else ca.SX.zeros(N)
        for s in range(-self.max_shift, self.max_shift + 1):
            if s > 0:
                sh = ca.vertcat(ca.DM.zeros(s), n[: N - s])
            elif s < 0:
                sh = ca.vertcat(n[-s:], ca.DM.zeros(-s))
            else:
                sh = n
            out = out + ca.if_else(m == s, sh, 0)
        return out

    @cached_property
    def step(self) -> ca.Function:
        """(X, U, p) → (X⁺, y⁺): one interval; y⁺ the model outputs at its end."""
        mdl = self.model
        N = self.N
        X = ca.MX.sym("X", self.n_state)
        U = ca.MX.sym("U", len(U_NAMES))
        p = ca.MX.sym("p", mdl.p.numel())
        n, gamma, z, c = X[:N], X[N], X[N + 1], X[N + 2]
        stim, dt = U[0], U[1]
        a = U[2:6]
        pd = {name: p[i] for i, name in enumerate(mdl.P)}
        k = pd["s_opt"] / (2.0 * pd["h"] * pd["l_ce_opt"])
        # re-anchor by whole cells so that point 0 sits at x_lo (bounded per step)
        drift = (k * z * pd["l_ce_opt"] - c - mdl.grid.x_lo) / mdl.grid.dxi
        m = ca.fmin(ca.fmax(ca.floor(drift + 0.5), -self.max_shift), self.max_shift)
        n = self._shift(n, m)
        c = c + m * mdl.grid.dxi
        # γ exactly (linear ODE, constant stimulus on the step)
        tau = pd["tau_deact"] + (pd["tau_act"] - pd["tau_deact"]) * stim
        gam = [stim + (gamma - stim) * ca.exp(-ci * dt / tau) for ci in _C]
        qs = ca.vertcat(*[(1 + pd["kappa"] ** pd["n_coop"]) * ca.fmax(g_, 0) ** pd["n_coop"]
                          / (ca.fmax(g_, 0) ** pd["n_coop"] + pd["kappa"] ** pd["n_coop"])
                          for g_ in gam])
        taus = [ci * dt for ci in _C]
        lm = ca.vertcat(*[a[0] + a[1] * t_ + a[2] * t_ ** 2 + a[3] * t_ ** 3 for t_ in taus])
        # predictor: the CE follows the MTC (stiff SEE)
        Z0 = z + (lm - a[0]) / pd["l_ce_opt"]
        Z = self.rootfinder(Z0, n, qs, lm, c, dt, p)
        _, Nend = self._stage_functions
        n_new = Nend(Z, n, qs, lm, c, dt, p)
        z_new = Z[1]
        X_new = ca.vertcat(n_new, gam[1], z_new, c)
        y = mdl.output_function(ca.vertcat(n_new, gam[1]), z_new, lm[1], c, p)
        return ca.Function("radau_step", [X, U, p], [X_new, y], ["X", "U", "p"], ["Xf", "y"])

    def trajectory(self, n_steps: int) -> ca.Function:
        """(X0, U[6 × n_steps], p) → (X[:, n_steps], y[:, n_steps]) by ``mapaccum``."""
        return self.step.mapaccum("radau_traj", n_steps, [0], [0])

    def initial_state(self, z0: float, gamma0: float, params) -> np.ndarray:
        mdl = self.model
        c0 = mdl.grid.anchor(z0 * params.l_ce_opt, params.x_per_m)
        return np.concatenate([np.zeros(self.N), [gamma0, z0, c0]])
