"""Radau IIA collocation of the DAE on a moving bond-length window (docs/model.md §5–6).

One step of the 2-stage Radau IIA method (order 3, stiffly accurate, L-stable — the
detachment rates reach 1e5 s⁻¹) over an interval of the integration grid, as one CasADi
Function; a trial is the step ``mapaccum``-ed over its intervals (CasADi's sysid pattern).

Structure used, and why it is fast:

* Given the two stage values of l̃_CE, the collocation equations of every material point
  are a 2×2 *linear* system (Eqn 7 is linear in n), solved in closed form. The only
  nonlinear unknowns left are the two stage lengths, found by Newton's method on the force
  balance (Eqn 2) at the two stages.
* γ obeys a linear ODE with a constant input over a step (stimulus edges are grid
  points), so it is integrated exactly.
* The grid is a fixed-size window of material points. At the start of each step it is
  re-anchored by a whole number of cells (at most ``max_shift``) to follow the CE: point j
  takes the value of point j − m, entering points carry n = 0. The shift only relabels
  material points (exact, docs/model.md §5); that the window's edges carry n ≈ 0 is checked
  along every simulation (output ``n_edge``).

Two Newton variants give the same step:

``"unrolled"`` (fast)
    SX: a fixed number of Newton (and chord) iterations written out — enough for almost
    every step — then, only where the last residual is above :data:`NEWTON_TOL`, up to
    ``extra`` further Newton iterations, each skipped at run time once converged (a CasADi
    ``Function.conditional``, a C ``switch`` in the compiled code), then one more
    evaluation at the result. The extra iterations are for the steps where a stage
    length crosses the kink of the one-sided SEE (or PEE) at its slack length with little
    other stiffness: the force balance there is nearly ``u²`` and Newton converges only
    linearly (ratio ½), needing 10–20 iterations instead of 3. Paying for them on those
    few steps only keeps every step at the cost of the common case (measured:
    ``scripts/benchmark_simulation.py``). Because the window follows the CE, point j always sits within ``band`` of
    x_lo + j·Δξ, so the normal CDF/density terms of the rates that are exactly 0 or 1 there
    (farther than 8.5σ from a kink) are left out at build time. The step reports its
    Newton residual and how far the window lagged (``lag``); the simulator falls back to
    the robust variant for a trial where either is out of bounds. Derivatives: the last
    Newton update x_K = x_{K-1} − J⁻¹G makes dx_K/dp = −J⁻¹ ∂G/∂p + O(‖G‖), the implicit-
    function derivative, once converged.
``"rootfinder"`` (robust)
    CasADi's ``rootfinder`` (Newton to ``abstol``, derivatives by the implicit function
    theorem), every normal evaluated.

The fast steps, plain and with sensitivities, are by default those of
:class:`~huxley_casadi.collocation_loop.LoopStepper`: the same step with the per-point
work in loops, whose compiled code does not grow with the window (the ``layout``
argument of ``simulation.Simulator``; docs/numerics.md).

The module is longer than most (nearly all of it one class, :class:`RadauStepper`): the
pieces of the step — pruning, stages, Newton, refinement, post-step, sensitivities —
share the stepper's state and its cached SX pieces, and split apart they would pass it
all around.
"""
from __future__ import annotations

from functools import cached_property

import casadi as ca
import numpy as np

from . import elements, rates
from ._math import Phi, phi
from .model import HuxleyModel, isometric_moment

# Radau IIA, two stages
_C = (1.0 / 3.0, 1.0)
_A = ((5.0 / 12.0, -1.0 / 12.0), (3.0 / 4.0, 1.0 / 4.0))

#: layout of the per-interval input (Trial.interval_inputs with dt in place of t_k); a
#: step over several samples (``samples`` > 1) has after it the times of its inner samples
#: as fractions τ of the step, l_MTC there, and dl_MTC/dt at the step's end
#: (:func:`inner_sample_names`)
U_NAMES = ("stim", "xb", "dt", "a0", "a1", "a2", "a3")


def inner_sample_names(samples: int) -> tuple[str, ...]:
    """Names of the extra input rows of a step over ``samples`` samples (none for 1)."""
    if samples == 1:
        return ()
    return (tuple(f"tau{j}" for j in range(1, samples))
            + tuple(f"l_mtc{j}" for j in range(1, samples)) + ("l_mtc_rate",))
#: extra outputs of a step, after the model's (see HuxleyModel.OUTPUTS): how far the window
#: lagged [h], the final Newton residual, the number of extra Newton iterations taken
STEP_EXTRAS = ("lag", "newton_res", "newton_extra")
#: outputs of the plain step with every output (``outputs="all"``), after the model's: the
#: exact integrals over the step of J1, J2 [−] (normalised detachments, Eqn 11) and of γ
#: [s] (Eqn 12), and the attached mass that left the window at the right edge in the step
#: [h] (:meth:`RadauStepper._pre`). The fluxes are the collocation's own quadrature,
#: dt Σ_i b_i J(stage i) with Radau IIA's weights b = (3/4, 1/4): the integral of the flux
#: that the step's stage values carry, so that dt Σ_i b_i Σ_j g_ij N_ij Δξ equals
#: Δξ Σ_j (n_j,0 − n_j,end) + dt Σ_i b_i Σ_j (α_ij − f_ij N_ij) Δξ to rounding (Eqn 7's
#: Radau IIA equations, stiffly accurate); the reservoir's A0 (1 − e^{−g2 dt}) and γ's
#: exact integral are added in closed form
STEP_INTEGRALS = ("int_j1", "int_j2", "int_gamma", "n_lost")
#: outputs after :data:`STEP_INTEGRALS` (``outputs="all"``): the step's local error
#: estimate (:func:`local_error`) of the CE force, Δξ Σ_j |e_j x_j| / M₀ [F_max], and of
#: the attached mass, Δξ Σ_j |e_j| [h] (what the detachment integrals inherit)
STEP_ERRORS = ("err_force", "err_mass")
#: b̂0 of the embedded formula of :func:`local_error`
GAMMA0 = 0.25
#: Radau IIA's quadrature weights (the last row of A)
_B = _A[1]
#: normals farther than this many σ from their kink are exactly 0 or 1 in double precision
_TAIL = 8.5
#: unrolled variant: a step whose last Newton/chord residual (force balance / F_max) is
#: above this gets extra Newton iterations (the accepted residual, RESIDUAL_TOL of the
#: simulator, is 1e-8; the iteration that follows a residual of 1e-11 lands far below it)
NEWTON_TOL = 1e-11
#: forward directions per compiled function of the sensitivity step (besides the two w.r.t.
#: the stage lengths): smaller functions compile in less time and memory, at the price of
#: repeating the nominal post-step once per group
SENS_DIRECTIONS = 3
#: windows of more points than this (finer grids than the default Δξ = 0.05 h, whose
#: window has 131) get the split sensitivity step; smaller ones keep the fused one, ~15 %
#: faster to run (measured at Δξ = 0.025 h: 16.3 s against 18.8 s for a 4200-step trial)
SENS_FUSE_POINTS = 200


def local_error(rate, beta0, dt):
    """The local error estimate of a step for a material point (elementwise), from dn/dt
    (Eqn 7) at the step's start and at the two stages (``rate`` = [ṅ0, ṅ1, ṅ2]).

    The embedded formula of order 2 that takes ṅ at the start (Hairer & Wanner, Solving
    ODEs II, IV.8): n̂ = n0 + dt (b̂0 ṅ0 + b̂1 ṅ1 + b̂2 ṅ2) with b̂0 = :data:`GAMMA0` and
    order 2 at c = (1/3, 1) gives n̂ − n_end = dt b̂0 (ṅ0 − 3/2 ṅ1 + 1/2 ṅ2) (≈ dt³ b̂0 n⁽³⁾/6
    where smooth), filtered as in RADAU5 by (1 − dt b̂0 J)⁻¹ with J the point's own
    Jacobian −β0 = −(f + g) at the start (the coupling through l̃_CE left out): on a stiff
    point (β dt ≫ 1, detachment at g2 on x < 0) the raw difference would report the
    fast transient that Radau IIA damps (L-stable), not an error."""
    e = dt * GAMMA0 * (rate[0] - 1.5 * rate[1] + 0.5 * rate[2])
    return e / (1 + dt * GAMMA0 * beta0)


def collocation_solve(n0, alpha, beta, dt):
    """The stage values (N1, N2) of material points: Eqn 7 is linear in n, so the Radau
    IIA equations of a point are the 2 × 2 system (I + dt A diag(β)) N = n0 + dt A α, with
    α = q f_isom f and β = f + g at the two stages, solved by Cramer's rule (elementwise:
    one point or a vector of them)."""
    (a11, a12), (a21, a22) = _A
    m11 = 1 + dt * a11 * beta[0]
    m12 = dt * a12 * beta[1]
    m21 = dt * a21 * beta[0]
    m22 = 1 + dt * a22 * beta[1]
    r1 = n0 + dt * (a11 * alpha[0] + a12 * alpha[1])
    r2 = n0 + dt * (a21 * alpha[0] + a22 * alpha[1])
    det = m11 * m22 - m12 * m21
    return (r1 * m22 - m12 * r2) / det, (m11 * r2 - m21 * r1) / det


class RadauStepper:
    """The collocation step on ``model``'s window.

    Carried state ``[n (N), γ, l̃_CE, c]`` (c the anchor); interval input
    (stim, xb, dt, a0…a3) with l_MTC(τ) = Σ a_i τ^i on the interval; ``p`` the parameters.

    Parameters
    ----------
    newton : "unrolled" or "rootfinder" (see module docstring).
    iterations, chord : unrolled variant: Newton iterations, then chord iterations with the
        last Jacobian, on every step.
    extra : unrolled variant: at most this many further Newton iterations on a step whose
        residual is still above :data:`NEWTON_TOL` (skipped at run time otherwise).
    band : unrolled variant: largest distance [h] of the window from its anchor position
        for which the pruned normals are exact; beyond it the step reports ``lag > band``.
    sigma, x_split : unrolled variant: the values of σ and x_split the pruning is built
        for (they are fixed in docs/model.md §9); other values use the robust variant.
    outputs : "all" (every model output) or "force" (force, residual, n_edge — cheaper, for
        fitting).
    samples : force outputs only: a step spans up to this many sampling intervals; the
        force at the samples inside it is read off a cubic Hermite interpolant of l̃_CE
        (outputs ``force1`` … in the order of the τ inputs). See :meth:`_inner_forces`.
    """

    def __init__(self, model: HuxleyModel, max_shift: int = 63, *, newton: str = "unrolled",
                 iterations: int = 2, chord: int = 1, extra: int = 24, band: float = 0.3,
                 sigma: float = 0.05, x_split: float = 0.8, outputs: str = "all",
                 abstol: float = 1e-12, max_iter: int = 30, samples: int = 1):
        if newton not in ("unrolled", "rootfinder"):
            raise ValueError(f"newton {newton!r}: expected 'unrolled' or 'rootfinder'")
        if outputs not in ("all", "force"):
            raise ValueError(f"outputs {outputs!r}: expected 'all' or 'force'")
        if int(samples) != samples or samples < 1:
            raise ValueError(f"samples {samples!r}: expected a whole number ≥ 1")
        if samples > 1 and outputs != "force":
            raise ValueError("steps over several samples give the force outputs only "
                             "(outputs='force')")
        self.samples = int(samples)
        self.model = model
        self.N = model.N
        self.max_shift = int(max_shift)
        self.newton = newton
        self.iterations = int(iterations)
        self.chord = int(chord)
        self.extra = int(extra)
        self.band = float(band)
        self.sigma = float(sigma)
        self.x_split = float(x_split)
        self.outputs = outputs
        self.abstol = abstol
        self.max_iter = max_iter
        #: instructions of the fused SX function of each adaptive step built ("radau",
        #: "radau_sens"): the cost of a step that needs no extra iterations (of its Newton
        #: function alone where the sensitivity step is split, see sensitivity_step)
        self.fused_instructions: dict[str, int] = {}

    OUTPUT_NAMES_FORCE = ("force", "residual", "n_edge")

    @property
    def output_names(self) -> tuple[str, ...]:
        base = HuxleyModel.OUTPUTS if self.outputs == "all" else self.OUTPUT_NAMES_FORCE
        inner = tuple(f"force{j}" for j in range(1, self.samples))
        integrals = STEP_INTEGRALS + STEP_ERRORS if self.outputs == "all" else ()
        return tuple(base) + inner + integrals + STEP_EXTRAS

    @property
    def n_input(self) -> int:
        return len(U_NAMES) + len(inner_sample_names(self.samples))

    @property
    def n_state(self) -> int:
        return self.N + 6        # n, γ, l̃_CE, anchor c, reservoir A0, A1, dl̃_CE/dt

    def accepts(self, params) -> bool:
        """Whether the fast variant's pruning is valid for these parameter values."""
        return self.newton == "rootfinder" or (params.sigma <= self.sigma
                                               and params.x_split == self.x_split)

    # -- per-point pieces ---------------------------------------------------------------
    def kink_pattern(self, xc: float) -> tuple[str, str]:
        """The pruning of a point anchored at ``xc``: for the kinks at x = 0 and x = 1,
        whether its normals are exactly 0 ("0"), exactly 1 ("1") or evaluated ("erf")
        anywhere within ``band`` of the anchor."""
        tail = _TAIL * self.sigma
        out = []
        for kink in (0.0, 1.0):
            d_lo, d_hi = xc - self.band - kink, xc + self.band - kink
            out.append("0" if d_hi < -tail else "1" if d_lo > tail else "erf")
        return out[0], out[1]

    def split_pattern(self, xc: float) -> str:
        """The split weight Φ((x − x_split)/σ) of a point anchored at ``xc``: exactly 0
        ("0"), exactly 1 ("1") or evaluated ("erf") anywhere within ``band`` of the anchor."""
        tail = _TAIL * self.sigma
        if xc + self.band - self.x_split < -tail:
            return "0"
        return "1" if xc - self.band - self.x_split > tail else "erf"

    def _normals(self, x, sig):
        """(Φa, Φb, φa, φb) at the window points, pruned where exactly 0/1 (unrolled)."""
        if self.newton == "rootfinder":
            return rates.normals(x, sig)
        centres = self.model.grid.x_lo + self.model.grid.offsets
        out = [[], [], [], []]
        for j, xc in enumerate(centres):
            xj = x[j]
            for kink, (iP, ip), kind in zip((0.0, 1.0), ((0, 2), (1, 3)), self.kink_pattern(xc)):
                if kind == "erf":
                    u = (xj - kink) / sig
                    out[iP].append(Phi(u)), out[ip].append(phi(u))
                else:
                    out[iP].append(float(kind)), out[ip].append(0.0)
        return tuple(ca.vertcat(*v) for v in out)

    def _split_weight(self, x, sig, x_split):
        if self.newton == "rootfinder":
            return rates.split_weight(x, x_split, sig)
        centres = self.model.grid.x_lo + self.model.grid.offsets
        w = [Phi((x[j] - x_split) / sig) if (kind := self.split_pattern(xc)) == "erf"
             else float(kind) for j, xc in enumerate(centres)]
        return ca.vertcat(*w)

    def _stages(self, Z, n0, q, lm, c, dt, P, k, A=None, first: bool = False):
        """Stage values N1, N2 of every point and the two stage residuals, for stage
        lengths Z (l̃_CE); ``A`` the reservoir moments (A0, A1) at the two stages.
        Returns (res, N2, x2, (f2, g2)), the rates at the second stage (the step's end),
        and with ``first`` also (N1, x1, (f1, g1)) of the first stage."""
        m = self.model
        offs = ca.DM(m.grid.offsets)
        xs, alpha, beta, lce, fgs = [], [], [], [], []
        for i in range(2):
            l_ce = Z[i] * P["l_ce_opt"]
            x = offs + k * l_ce - c                                    # Eqn 9
            f, g = m.rates_at(x, self._normals(x, P["sigma"]))
            fiso = elements.f_isom(l_ce, P["l_ce_opt"], P["width"])    # Eqn 4
            xs.append(x)
            lce.append(l_ce)
            fgs.append((f, g))
            alpha.append(q[i] * fiso * f)                              # Eqn 7 input
            beta.append(f + g)
        N1, N2 = collocation_solve(n0, alpha, beta, dt)
        # bridges in the reservoir sit at x = ξ + k l_CE: moment A1 + k l_CE A0
        mom = [0.0, 0.0] if A is None else [A[i][1] + k * lce[i] * A[i][0] for i in range(2)]
        # the pruned rates serve M₀ at the current phase too (Eqn 10, model.isometric_moment)
        res = ca.vertcat(m.force_balance(N1, lce[0], lm[0], xs[0], mom[0], fgs[0]),
                         m.force_balance(N2, lce[1], lm[1], xs[1], mom[1], fgs[1]))
        if first:
            return res, N2, xs[1], fgs[1], (N1, xs[0], fgs[0])
        return res, N2, xs[1], fgs[1]

    def _shift(self, n, m):
        """Point j takes the value of point j − m (|m| ≤ max_shift); entering points get 0.
        ``n``: SX or MX, one column per quantity (the loop layout shifts the sensitivities'
        rows too).

        A barrel shifter: one conditional shift by 2^b per bit of |m|, in each direction,
        so the cost grows with log2(max_shift), not with max_shift.
        """
        N, nc = self.N, n.shape[1]
        bits = max(1, int(np.ceil(np.log2(self.max_shift + 1))))
        am = ca.fabs(m)
        up, down = n, n
        rest = am
        for b in reversed(range(bits)):
            s = 2 ** b
            on = rest >= s
            rest = rest - ca.if_else(on, s, 0)
            if s < N:
                sh_up = ca.vertcat(ca.DM.zeros(s, nc), up[: N - s, :])
                sh_dn = ca.vertcat(down[s:, :], ca.DM.zeros(s, nc))
            else:
                sh_up = sh_dn = ca.DM.zeros(N, nc)
            up = ca.if_else(on, sh_up, up)
            down = ca.if_else(on, sh_dn, down)
        return ca.if_else(m >= 0, up, down)

    def _shift_count(self, z, c):
        """The whole cells m by which the window is re-anchored at the start of a step, so
        that point 0 sits at x_lo (bounded by ``max_shift``), for l̃_CE = z and anchor c."""
        mdl = self.model
        drift = (mdl.x_per_m * z * mdl.P["l_ce_opt"] - c - mdl.grid.x_lo) / mdl.grid.dxi
        return ca.fmin(ca.fmax(ca.floor(drift + 0.5), -self.max_shift), self.max_shift)

    def _pre(self, X, U):
        """Re-anchoring, γ and q at the stages, l_MTC at the stages, predictor (SX)."""
        mdl = self.model
        N = self.N
        P = mdl.P
        n, gamma, z, c = X[:N], X[N], X[N + 1], X[N + 2]
        A0, A1, zdot = X[N + 3], X[N + 4], X[N + 5]
        stim, xb, dt = U[0], U[1], U[2]
        a = U[3:7]
        k = mdl.x_per_m
        m = self._shift_count(z, c)
        # points leaving at the left (m < 0: old points 0 … −m−1) join the reservoir. Below
        # x_lo ≤ −8.5σ, f = 0 and g = g2 exactly, so their attached mass decays as
        # e^{−g2 t} whatever x: two moments in the material coordinate ξ = jΔξ − c carry
        # them exactly (A0 = Σ n Δξ, A1 = Σ n ξ Δξ).
        j = ca.DM(np.arange(N))
        leaving = ca.if_else(j < -m, 1.0, 0.0) * n * mdl.grid.dxi
        A0 = A0 + ca.sum1(leaving)
        A1 = A1 + ca.dot(leaving, j * mdl.grid.dxi - c)
        # points leaving at the right (m > 0: old points N − m … N − 1) at x > x_hi: their
        # attached mass (lost: counted, and its largest n, which the edge check watches)
        right = ca.if_else(j >= N - m, 1.0, 0.0) * n
        lost, lost_max = ca.sum1(right) * mdl.grid.dxi, ca.mmax(ca.fabs(right))
        n = self._shift(n, m)
        c = c + m * mdl.grid.dxi
        # γ exactly (linear ODE with constant stimulus on the step, Eqn 6); q by Eqn 5
        tau = elements.activation_tau(stim, P["tau_act"], P["tau_deact"])
        gam = [elements.gamma_after(gamma, stim, ci * dt, tau) for ci in _C]
        qs = ca.vertcat(*[elements.active_state(g_, P["kappa"], P["n_coop"]) for g_ in gam]) * xb
        # q·f_isom at the step's start (the local error estimate's dn/dt there)
        qf0 = (elements.active_state(gamma, P["kappa"], P["n_coop"]) * xb
               * elements.f_isom(z * P["l_ce_opt"], P["l_ce_opt"], P["width"]))
        lm = ca.vertcat(*[a[0] + a[1] * t_ + a[2] * t_ ** 2 + a[3] * t_ ** 3
                          for t_ in (ci * dt for ci in _C)])
        # predictor: the CE velocity of the last step, extrapolated (O(dt²) where smooth)
        Z0 = z + zdot * ca.vertcat(*[ci * dt for ci in _C])
        decay = [ca.exp(-P["g2"] * ci * dt) for ci in _C]
        As = [(A0 * d, A1 * d) for d in decay]
        # exact integrals over the step: the reservoir's detachments, ∫ g2 A0 e^{−g2 t} dt,
        # and ∫ γ dt of Eqn 6's solution
        int_res = A0 * (1 - decay[1])
        int_gam = stim * dt + (gamma - stim) * tau * (1 - ca.exp(-dt / tau))
        return dict(n=n, c=c, gam=gam, qs=qs, lm=lm, dt=dt, Z0=Z0, k=k, A=As, z=z,
                    zdot=zdot, inner=U[len(U_NAMES):], int_res=int_res, int_gam=int_gam,
                    lost=lost, lost_max=lost_max, qf0=qf0)

    def _post(self, Z, pre):
        """State after the step and outputs at its end, for stage lengths Z (SX)."""
        X_new, y, _ = self._post_res(Z, pre)
        return X_new, y

    def _post_res(self, Z, pre):
        """:meth:`_post` and the stage residuals at Z."""
        mdl = self.model
        P = mdl.P
        k, c, lm = pre["k"], pre["c"], pre["lm"]
        res, n_new, x2, fg2, (n1, x1, fg1) = self._stages(
            Z, pre["n"], pre["qs"], lm, c, pre["dt"], P, k, pre["A"], first=True)
        z_new = Z[1]
        l_ce = z_new * P["l_ce_opt"]
        lag = ca.fmax(ca.fabs(k * Z[0] * P["l_ce_opt"] - c - mdl.grid.x_lo),
                      ca.fabs(k * l_ce - c - mdl.grid.x_lo))
        A0e, A1e = pre["A"][1]
        if self.samples == 1:
            zdot = (z_new - pre["z"]) / pre["dt"]        # the step's mean rate: the predictor's
        else:
            zdot = self._end_rate(z_new, n_new, fg2, pre)  # exact: the interpolant's too
        X_new = ca.vertcat(n_new, pre["gam"][1], z_new, c, A0e, A1e, zdot)
        if self.outputs == "all":
            w = self._split_weight(x2, P["sigma"], P["x_split"])
            out = mdl.outputs_from(n_new, pre["gam"][1], l_ce, lm[1], x2, fg=fg2, w=w,
                                   moment=A1e + k * l_ce * A0e, flux_below=P["g2"] * A0e)
            # the left edge feeds the reservoir; only the right edge can lose bridges: the
            # last point at the step's end, and every point that left the window in it
            out["n_edge"] = ca.fmax(ca.fabs(n_new[-1]), pre["lost_max"])
            w1 = self._split_weight(x1, P["sigma"], P["x_split"])
            y = ca.vertcat(*[out[name] for name in HuxleyModel.OUTPUTS],
                           *self._step_integrals(pre, [fg1[1] * n1, fg2[1] * n_new],
                                                 [w1, w]),
                           *self._step_errors(Z, pre, (n1, fg1), (n_new, x2, fg2)))
        else:
            f_see = elements.see_force(lm[1] - l_ce, P["F_max"], P["l_see_slack"], P["eps_see"])
            y = ca.vertcat(f_see, res[1] * P["F_max"], ca.fabs(n_new[-1]),
                           *self._inner_forces(Z, pre, zdot))
        return X_new, ca.vertcat(y, lag, ca.mmax(ca.fabs(res))), res

    def _step_errors(self, Z, pre, st1, st2) -> list:
        """The :data:`STEP_ERRORS` of a step (SX), from the stages' (N1, (f1, g1)) and
        (N2, x2, (f2, g2)) and the rates at the start (:func:`local_error`)."""
        mdl, P, k, c = self.model, self.model.P, pre["k"], pre["c"]
        (n1, (f1, g1)), (n2, x2, (f2, g2)) = st1, st2
        x0 = ca.DM(mdl.grid.offsets) + k * pre["z"] * P["l_ce_opt"] - c
        f0, g0 = mdl.rates_at(x0, self._normals(x0, P["sigma"]))
        n0, qs = pre["n"], pre["qs"]
        fiso = [elements.f_isom(Z[i] * P["l_ce_opt"], P["l_ce_opt"], P["width"]) for i in range(2)]
        rate = [pre["qf0"] * f0 - (f0 + g0) * n0,
                qs[0] * fiso[0] * f1 - (f1 + g1) * n1, qs[1] * fiso[1] * f2 - (f2 + g2) * n2]
        e = local_error(rate, f0 + g0, pre["dt"])
        dxi = mdl.grid.dxi
        M0 = isometric_moment(f2, g2, x2, dxi)
        return [dxi * ca.dot(ca.fabs(e), ca.fabs(x2)) / M0, dxi * ca.sum1(ca.fabs(e))]

    def _step_integrals(self, pre, gn, w) -> list:
        """The :data:`STEP_INTEGRALS` of a step (SX), from g N at the two stages (``gn``)
        and the split weights there (``w``): Radau IIA's quadrature of the points' fluxes,
        the reservoir's and γ's exact integrals. The bridges that left at the right (at
        x > x_hi, where the split weight is 1 and g ≥ g1 x_hi + g3) are counted as
        detached in J2 as they leave."""
        dxi = self.model.grid.dxi
        tot = [ca.sum1(v) * dxi for v in gn]
        split = [ca.dot(wi, v) * dxi for wi, v in zip(w, gn)]
        return self._integrals_from_sums(pre, tot, split)

    @staticmethod
    def _integrals_from_sums(pre, tot, split) -> list:
        """:meth:`_step_integrals` from the stage sums Δξ Σ g N (``tot``) and
        Δξ Σ w g N (``split``) at the two stages."""
        dt = pre["dt"]
        j2 = dt * (_B[0] * split[0] + _B[1] * split[1])
        j1 = dt * (_B[0] * tot[0] + _B[1] * tot[1]) - j2 + pre["int_res"]
        return [j1, j2 + pre["lost"], pre["int_gam"], pre["lost"]]

    def _inner_forces(self, Z, pre, zdot_end) -> list:
        """F_SEE at the samples inside a step over several samples (SX).

        l̃_CE there is the cubic Hermite interpolant of the step's ends: l̃_CE and its rate
        at the start (carried from the previous step) and at the end (:meth:`_end_rate`).
        l̃_CE at the ends is the method's superconvergent value; the quadratic through it
        and the stage values (Radau IIA's own continuous extension, stage order 2) is
        about twice as far off in the force at the inner samples (docs/numerics.md). l_MTC
        there is an input (the spline's value). The force balance holds at the step's
        ends, not at these samples: a multi-sample step is for fitting, where the force is
        what counts; ``simulate`` keeps one step per sample."""
        if self.samples == 1:
            return []
        P = self.model.P
        extra = pre["inner"]
        s = self.samples - 1
        taus, lms = ca.vertsplit(extra[:s]), ca.vertsplit(extra[s:2 * s])
        z0, z1, dt = pre["z"], Z[1], pre["dt"]
        v0, v1 = pre["zdot"] * dt, zdot_end * dt
        out = []
        for tau, lm in zip(taus, lms):
            t2, t3 = tau * tau, tau * tau * tau
            z = ((2 * t3 - 3 * t2 + 1) * z0 + (t3 - 2 * t2 + tau) * v0
                 + (3 * t2 - 2 * t3) * z1 + (t3 - t2) * v1)
            out.append(elements.see_force(lm - z * P["l_ce_opt"], P["F_max"],
                                          P["l_see_slack"], P["eps_see"]))
        return out

    def _end_rate(self, z, n, fg, pre):
        """dl̃_CE/dt at the step's end from the DAE itself (SX): differentiating the force
        balance G(n, l̃_CE, l_MTC, reservoir) = 0 in time gives
        dl̃_CE/dt = −(G_n·dn/dt + G_lMTC·dl_MTC/dt + G_mom·dmom/dt) / G_l̃CE, with dn/dt from
        Eqn 7 at the end's rates ``fg`` and the reservoir moment mom = A1 + k l_CE A0
        (A0, A1 decaying at g2). :meth:`LoopStepper._end_rate_from_sums
        <huxley_casadi.collocation_loop.LoopStepper._end_rate_from_sums>` is the same from
        the points' sums."""
        mdl = self.model
        P = mdl.P
        k, c = pre["k"], pre["c"]
        ns, zs, lms, moms = (ca.SX.sym("n", self.N), ca.SX.sym("z"), ca.SX.sym("lm"),
                             ca.SX.sym("mom"))
        cs = ca.SX.sym("c")
        l_ce = zs * P["l_ce_opt"]
        x = ca.DM(mdl.grid.offsets) + k * l_ce - cs
        G = mdl.force_balance(ns, l_ce, lms, x, moms, mdl.rates_at(x, self._normals(x, P["sigma"])))
        partials = ca.Function("balance_partials", [ns, zs, lms, moms, cs, mdl.p],
                               [ca.jacobian(G, zs), ca.jacobian(G, ns), ca.jacobian(G, lms),
                                ca.jacobian(G, moms)])
        A0e, A1e = pre["A"][1]
        mom = A1e + k * z * P["l_ce_opt"] * A0e
        G_z, G_n, G_lm, G_mom = partials(n, z, pre["lm"][1], mom, c, mdl.p)
        f, g = fg
        fiso = elements.f_isom(z * P["l_ce_opt"], P["l_ce_opt"], P["width"])
        ndot = pre["qs"][1] * fiso * f - (f + g) * n                      # Eqn 7
        lm_rate = pre["inner"][-1]
        # the reservoir's moment decays at g2 and moves with l_CE: dmom/dt = −g2 mom +
        # k l_CE,opt A0 dl̃_CE/dt, whose second term joins G_z
        return -(ca.mtimes(G_n, ndot) + G_lm * lm_rate - G_mom * P["g2"] * mom) / (
            G_z + G_mom * k * P["l_ce_opt"] * A0e)

    def _symbols(self):
        mdl = self.model
        X = ca.SX.sym("X", self.n_state)
        U = ca.SX.sym("U", self.n_input)
        pre = self._pre(X, U)
        Zs = ca.SX.sym("Zs", 2)
        res_s = self._stages(Zs, pre["n"], pre["qs"], pre["lm"], pre["c"], pre["dt"],
                             mdl.P, pre["k"], pre["A"])[0]
        return X, U, mdl.p, pre, Zs, res_s

    @staticmethod
    def _update(Z, G, J):
        """Z − J⁻¹ G for the 2 × 2 stage system (Cramer's rule)."""
        det = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
        return Z - ca.vertcat(J[1, 1] * G[0] - J[0, 1] * G[1],
                              J[0, 0] * G[1] - J[1, 0] * G[0]) / det

    def _newton_base(self, X, U, p, pre, Zs, res_s):
        """Z (SX) after ``iterations`` Newton steps from the predictor, then ``chord``
        steps that reuse the last Jacobian (each costs a residual only). The result is not
        differentiated (sensitivity_step applies the implicit function theorem at it), so
        the cheaper chord steps cost no derivative accuracy."""
        GJ = ca.Function("GJ", [Zs, X, U, p], [res_s, ca.jacobian(res_s, Zs)])
        Gf = ca.Function("G", [Zs, X, U, p], [res_s])
        Z, J = pre["Z0"], None
        for it in range(self.iterations + self.chord):
            if it < self.iterations:
                G, J = GJ(Z, X, U, p)
            else:
                G = Gf(Z, X, U, p)
            Z = self._update(Z, G, J)
        return Z

    @cached_property
    def _newton_more(self) -> ca.Function:
        """One Newton iteration (Z, r, X, U, p) → (Z⁺, r⁺), r⁺ = max |G(Z)| (SX)."""
        X, U, p, _, Zs, res_s = self._symbols()
        r = ca.SX.sym("r")
        G, J = res_s, ca.jacobian(res_s, Zs)
        return ca.Function("newton_more", [Zs, r, X, U, p],
                           [self._update(Zs, G, J), ca.mmax(ca.fabs(G))], {"cse": True})

    def _refine(self, Z, *args):
        """Up to ``extra`` Newton iterations from Z (MX), each a run-time branch
        (``Function.conditional``) that is skipped once the residual is below
        :data:`NEWTON_TOL`. ``args``: the inputs of :attr:`_newton_more` after (Z, r),
        here (X, U, p). Returns (Z, number of iterations taken)."""
        more = self._newton_more
        sym = [ca.MX.sym(more.name_in(i), more.sparsity_in(i)) for i in range(more.n_in())]
        skip = ca.Function("newton_skip", sym, sym[:2])
        branch = ca.Function.conditional("newton_if", [skip], more)
        r, taken = ca.MX(ca.inf), 0
        for _ in range(self.extra):
            go = r > NEWTON_TOL
            Z, r = branch(go, Z, r, *args)
            taken = taken + go
        return Z, taken

    def _adaptive(self, name, inputs, post, nres_at, X, U, p, pre, Zs, res_s,
                  fuse: bool = True) -> ca.Function:
        """The unrolled step as an MX Function of ``inputs`` (SX symbols; X, U, p among
        them): the fixed Newton iterations, then ``post`` (a Function of (Z, *inputs)) at
        their result — and, only where the final residual (``post`` output ``nres_at[0]``,
        row ``nres_at[1]``) exceeds :data:`NEWTON_TOL`, :meth:`_refine` and ``post`` again.
        The outputs are ``post``'s and the number of extra iterations.

        ``fuse``: Newton and ``post`` (then an SX Function) in one SX function, sharing
        subexpressions (the step). Otherwise ``post`` (any Function) is called after a
        separate Newton function, so the generated C holds it once, not once fused and
        once in the refinement branch (the sensitivity step; see there)."""
        Z = self._newton_base(X, U, p, pre, Zs, res_s)
        mx_in = [ca.MX.sym(f"in{i}", v.sparsity()) for i, v in enumerate(inputs)]
        where = [next(i for i, v in enumerate(inputs) if v is w) for w in (X, U, p)]
        if fuse:
            fused = ca.Function(f"{name}_fused", inputs, post.call([Z, *inputs]) + [Z],
                                {"cse": True})
            self.fused_instructions[name] = fused.n_instructions()
            *outs, Zm = fused(*mx_in)
        else:
            newton = ca.Function(f"{name}_newton", inputs, [Z], {"cse": True})
            self.fused_instructions[name] = newton.n_instructions()
            Zm = newton(*mx_in)
            outs = post(Zm, *mx_in)
        go = outs[nres_at[0]][nres_at[1]] > NEWTON_TOL
        return self._refine_branch(name, post, outs, Zm, mx_in, where, go), mx_in

    def _refine_branch(self, name, post, outs, Z, args, where, go):
        """A run-time branch (MX): ``outs`` = post(Z, *args) as they are, or, where ``go``,
        Z refined by :meth:`_refine` (its inputs: ``args[k]`` for k in ``where``) and
        ``post`` again (it takes the first ``post.n_in() − 1`` of ``args``). Returns the
        outputs and the number of extra iterations."""
        o_s = [ca.MX.sym(f"o{i}", o.sparsity()) for i, o in enumerate(outs)]
        z_s = ca.MX.sym("Z", 2)
        i_s = [ca.MX.sym(f"i{i}", v.sparsity()) for i, v in enumerate(args)]
        keep = ca.Function(f"{name}_keep", [*o_s, z_s, *i_s], [*o_s, 0])
        Zr, taken = self._refine(z_s, *(i_s[k] for k in where))
        refine = ca.Function(f"{name}_refine", [*o_s, z_s, *i_s],
                             post.call([Zr, *i_s[:post.n_in() - 1]]) + [taken])
        branch = ca.Function.conditional(f"{name}_if", [keep], refine)
        return branch(go, *outs, Z, *args)

    @cached_property
    def step(self) -> ca.Function:
        """(X, U, p) → (X⁺, y⁺): one interval; y⁺ the outputs at its end."""
        X, U, p, pre, Zs, res_s = self._symbols()
        names = (["X", "U", "p"], ["Xf", "y"])
        post = ca.Function("post", [Zs, X, U, p], list(self._post(Zs, pre)), {"cse": True})
        if self.newton == "unrolled":
            nres = self.output_names.index("newton_res")
            (X_new, y, taken), (Xm, Um, pm) = self._adaptive(
                "radau", [X, U, p], post, (1, nres), X, U, p, pre, Zs, res_s)
        else:
            # robust: CasADi rootfinder on the SX residual
            G = ca.Function("G", [Zs, ca.vertcat(X, U, p)], [res_s])
            # a failed solve shows in the step's newton_res output, which the simulator
            # checks (and reports); CasADi's own warning per failed evaluation would print
            # a line for every step of a diverging trial point, outside the run's log
            rf = ca.rootfinder("stage_newton", "newton", G,
                               {"abstol": self.abstol, "max_iter": self.max_iter,
                                "error_on_fail": False, "show_eval_warnings": False})
            z0f = ca.Function("Z0", [X, U, p], [pre["Z0"]])
            Xm, Um, pm = (ca.MX.sym(n, v.sparsity()) for n, v in (("X", X), ("U", U), ("p", p)))
            X_new, y = post(rf(z0f(Xm, Um, pm), ca.vertcat(Xm, Um, pm)), Xm, Um, pm)
            taken = 0
        return ca.Function("radau_step", [Xm, Um, pm], [X_new, ca.vertcat(y, taken)], *names)

    def sensitivity_step(self, theta: tuple[str, ...]) -> ca.Function:
        """Step with forward sensitivities w.r.t. the parameters named in ``theta``.

        (XS, U, p) → (XS⁺, [y⁺; d force⁺/dθ]) with XS = [X; vec(S)], S = dX/dθ
        (n_state × nθ). Sensitivities follow the implicit function theorem at the
        converged stage lengths Z*: dZ = −G_Z⁻¹ (G_X S + G_θ), then the post-step is
        differentiated — no derivative is taken through the Newton iterations. The stage
        residuals, the new state and the force are differentiated together in 2 + nθ
        forward directions (w.r.t. Z, and along [S; dp/dθ]), and the chain rule through
        dZ is applied afterwards to the small matrices: forward sweeps in 2 + nθ directions
        instead of one for G_Z, one for G_X S + G_θ and one more for the post-step seeded
        with dZ. On windows of more than :data:`SENS_FUSE_POINTS` points the sweep is
        split into functions of at most :data:`SENS_DIRECTIONS` directions and Newton is
        not fused with it: the compiler's time and memory grow faster than a function's
        length (Δξ = 0.025 h, fused: one function of 296 000 lines, 15–17 min and
        10.5 GB for gcc -O1; split: at most 113 000 lines, 10 min and 4.5 GB;
        docs/numerics.md).
        """
        if self.newton != "unrolled":
            raise ValueError("sensitivity_step is built on the unrolled stepper")
        mdl = self.model
        names = mdl.param_names
        idx = [names.index(t) for t in theta]
        X, U, p, pre, Zs, res_s = self._symbols()
        nth, nx = len(idx), self.n_state
        S = ca.SX.sym("S", nx, nth)
        Dp = ca.DM.zeros(p.numel(), nth)
        for j, i in enumerate(idx):
            Dp[i, j] = 1.0
        X_new, y, res = self._post_res(Zs, pre)
        # the forces whose sensitivities are wanted: at the step's end, then inside it
        forces = ca.vertcat(y[0], y[3:3 + self.samples - 1])
        out_all = ca.vertcat(res, X_new, forces)
        V = ca.vertcat(Zs, X, p)
        fuse = self.N <= SENS_FUSE_POINTS
        if fuse:
            seeds = ca.blockcat([[ca.DM.eye(2), ca.DM.zeros(2, nth)],
                                 [ca.DM.zeros(nx, 2), S],
                                 [ca.DM.zeros(p.numel(), 2), Dp]])
            T = ca.jtimes(out_all, V, seeds)
            dX_new, dforce = self._implicit_chain(T[:, :2], T[:, 2:], nx)
            body = ca.Function("sens_body", [Zs, X, S, U, p],
                               [X_new, ca.vec(dX_new), y, self._dforce_out(dforce)],
                               {"cse": True})
        else:
            # one SX function for the nominal post-step and the two directions along Z,
            # and one per group of at most SENS_DIRECTIONS directions along [S; dp/dθ],
            # called (not inlined) from MX
            seed_Z = ca.vertcat(ca.DM.eye(2), ca.DM.zeros(nx + p.numel(), 2))
            nominal = ca.Function("sens_nominal", [Zs, X, U, p],
                                  [X_new, y, ca.jtimes(out_all, V, seed_Z)], {"cse": True})
            groups = [list(range(a, min(a + SENS_DIRECTIONS, nth)))
                      for a in range(0, nth, SENS_DIRECTIONS)]
            Zm, Xm, Sm, Um, pm = (ca.MX.sym(n, v.sparsity()) for n, v in
                                  (("Z", Zs), ("X", X), ("S", S), ("U", U), ("p", p)))
            Xn, yn, T_Z = nominal(Zm, Xm, Um, pm)
            T_P = []
            for g, cols in enumerate(groups):
                Sg = ca.SX.sym("S", nx, len(cols))
                seed = ca.vertcat(ca.DM.zeros(2, len(cols)), Sg, Dp[:, cols])
                part = ca.Function(f"sens_directions{g}", [Zs, X, Sg, U, p],
                                   [ca.jtimes(out_all, V, seed)], {"cse": True})
                T_P.append(part(Zm, Xm, Sm[:, cols], Um, pm))
            dX_new, dforce = self._implicit_chain(T_Z, ca.horzcat(*T_P), nx)
            body = ca.Function("sens_body", [Zm, Xm, Sm, Um, pm],
                               [Xn, ca.vec(dX_new), yn, self._dforce_out(dforce)])
        return self._sens_step_of(body, X, S, U, p, pre, Zs, res_s, fuse)

    def _sens_step_of(self, body, X, S, U, p, pre, Zs, res_s, fuse) -> ca.Function:
        """The sensitivity step (XS, U, p) → (XS⁺, y) around ``body`` (Z, X, S, U, p) →
        (X⁺, vec dX⁺/dθ, y, d force/dθ): Newton first, the refinement branch of
        :meth:`_adaptive`, and the state and its sensitivities in one vector."""
        nx, nth = self.n_state, S.shape[1]
        nres = self.output_names.index("newton_res")
        (Xn, dXn, yn, dF, taken), (Xm, Sm, Um, pm) = self._adaptive(
            "radau_sens", [X, S, U, p], body, (2, nres), X, U, p, pre, Zs, res_s, fuse=fuse)
        XSm = ca.MX.sym("XS", nx * (1 + nth))
        f = ca.Function("inner", [Xm, Sm, Um, pm], [ca.vertcat(Xn, dXn), ca.vertcat(yn, taken, dF)])
        out = f(XSm[:nx], ca.reshape(XSm[nx:], nx, nth), Um, pm)
        return ca.Function("radau_sens_step", [XSm, Um, pm], list(out),
                           ["XS", "U", "p"], ["XSf", "y"])

    def _dforce_out(self, dforce):
        """The rows d force/dθ of the step's output: (nθ) at the step's end, then one
        such block per inner sample (one step per sample keeps the original expression)."""
        return dforce.T if self.samples == 1 else ca.vec(dforce.T)

    @staticmethod
    def _dZ(G_Z, G_P):
        """dZ = −G_Z⁻¹ G_P (the implicit function theorem; G_Z is 2 × 2)."""
        det = G_Z[0, 0] * G_Z[1, 1] - G_Z[0, 1] * G_Z[1, 0]
        inv = ca.horzcat(ca.vertcat(G_Z[1, 1], -G_Z[1, 0]),
                         ca.vertcat(-G_Z[0, 1], G_Z[0, 0])) / det
        return -ca.mtimes(inv, G_P)

    @classmethod
    def _implicit_chain(cls, T_Z, T_P, nx: int):
        """dX⁺/dθ and d force⁺/dθ from the directional derivatives of [G; X⁺; force] along
        Z (``T_Z``, 2 columns) and along [S; dp/dθ] (``T_P``): dZ = −G_Z⁻¹ (G_X S + G_θ)."""
        dZ = cls._dZ(T_Z[:2, :], T_P[:2, :])
        dX_new = ca.mtimes(T_Z[2:2 + nx, :], dZ) + T_P[2:2 + nx, :]
        dforce = ca.mtimes(T_Z[2 + nx:, :], dZ) + T_P[2 + nx:, :]
        return dX_new, dforce

    def sens_state(self, X, S) -> np.ndarray:
        """[X; vec(S)] (S = dX/dθ, n_state × nθ, by columns): the XS of
        :meth:`sensitivity_step`."""
        return np.concatenate([X, np.asarray(S).ravel(order="F")])

    def split_sens_state(self, XS, nth: int) -> tuple[np.ndarray, np.ndarray]:
        """(X, S) from an XS of :meth:`sens_state`'s layout (S: n_state × nθ, and a last
        axis of steps if XS has one)."""
        nx = self.n_state
        XS = np.asarray(XS)
        S = XS[nx:].reshape(nth, nx, *XS.shape[1:])
        return XS[:nx], np.moveaxis(S, 0, 1)

    def trajectory(self, n_steps: int) -> ca.Function:
        """(X0, U[7 × n_steps], p) → (X[:, n_steps], y[:, n_steps]) by ``mapaccum``."""
        return self.step.mapaccum("radau_traj", n_steps, [0], [0])

    def initial_state(self, z0: float, gamma0: float, params) -> np.ndarray:
        c0 = self.model.grid.anchor(z0 * params.l_ce_opt, params.x_per_m)
        return np.concatenate([np.zeros(self.N), [gamma0, z0, c0, 0.0, 0.0, 0.0]])
