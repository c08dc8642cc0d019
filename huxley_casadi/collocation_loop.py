"""The collocation steps with their per-point work in loops (docs/numerics.md).

:class:`RadauStepper`'s steps are straight-line SX functions: their compiled code grows
with the bond-length window (the sensitivity step 4.8 MB for the default 131 points,
0.025 h's needs splitting to compile at all; the plain step 1.3 MB) and runs slower per
instruction once it outgrows the cache. :class:`LoopStepper` computes the same steps
(forces, every output, states and sensitivities within rounding: tests) with code that
does not grow with the window:

* the per-point part of the stages — Eqn 9, the smoothed rates (docs/model.md §5), the 2 × 2
  Radau IIA system of Eqn 7 (:func:`collocation.collocation_solve`) and the points' terms
  of the two sums of Eqn 10 — is one small SX function per pruning pattern
  (:meth:`RadauStepper.kink_pattern`), ``map``-ped over its run of points: a C loop
  (:data:`POINTS_PER_CALL` points per call for Newton and the plain step). Each
  returns its own forward derivatives, along the stage lengths (Newton) or along every
  direction of the sensitivity step, in the same call: CasADi's AD through a call would
  map the one-direction derivative over repeated inputs, once per direction;
* the maps accumulate the points' terms of the sums themselves (``reduce_out``); the
  reservoir sums and the implicit-function chain are MX vector operations (loops too),
  and the window's shift of n and of its sensitivities is one copy, in a run-time case
  per shift;
* the state's sensitivities are stored point by point (:meth:`LoopStepper.sens_state`),
  so a run's seeds are one contiguous block and the chain needs no transposes; the
  pre-step is computed once for Newton and the post-step; and seeds known when the step
  is built (those of the parameters among the shared inputs, Newton's along Z) are
  constants of the point functions, not inputs — a map copies its shared inputs once per
  point (docs/numerics.md, "The loop step's glue");
* the scalar parts (re-anchoring count, γ, q, l_MTC at the stages, the force balance of
  Eqn 2 from the sums, the post-step) are small SX functions called from MX, built from
  the same library pieces as the unrolled step.

The sensitivity step (force outputs; one sample per step or several, whose end rate of
l̃_CE takes three more sums over the points: :meth:`LoopStepper._end_rate_from_sums`) and
the plain step (:meth:`LoopStepper.step`: every model output, whose energetics take two
more sums, the detachment fluxes of Eqn 11; or the force outputs) are laid out this way,
and so is the refinement of a step that needs more Newton iterations
(:attr:`LoopStepper._newton_more`). The plain step's unrolled code outgrows a 1-MB L2
cache; in loops (with four points per call, two Newton iterations and -O3) it runs 2.0–2.3×
faster on such a machine (docs/numerics.md, "The plain step in loops").

The module is longer than most (one class, :class:`LoopStepper`): its point functions,
maps, chain and branches are pieces of one stepper that share its state (the model, the
pruning runs, the seeds fixed at build time).
"""
from __future__ import annotations

from functools import cached_property

import casadi as ca
import numpy as np

from . import collocation, elements, rates
from ._math import Phi, phi
from .collocation import RadauStepper, collocation_solve
from .model import HuxleyModel

#: shared inputs of a point function: Z (2), c, k, q·f_isom (2), dt, f1, g1, g2, g3, σ, l_CE,opt
_N_SHARED = 13
#: of these, the ones whose derivatives are passed to the point functions at run time:
#: Z, c, k, q·f_isom. dt comes from the input U (no derivative); the parameters' seeds are
#: known when the step is built (rows of :meth:`LoopStepper._dp`)
_N_VARYING = 6
#: points per call of the point functions: a map copies the shared inputs (and the
#: sensitivity step's seeds) for every call and calls the function once per call
#: (docs/numerics.md, "The plain step in loops")
POINTS_PER_CALL = 4
#: the parameters among the shared inputs
_SHARED_PARAMS = ("f1", "g1", "g2", "g3", "sigma", "l_ce_opt")
#: scalar quantities of the pre-step: c, k, q (2), l_MTC (2), dt, reservoir moments at the
#: two stages (4), l̃_CE, dl̃_CE/dt, γ at the step's end, the predictor Z0 (2)
_N_PRE = 16


class LoopStepper(RadauStepper):
    """:class:`RadauStepper` whose :meth:`step` and :meth:`sensitivity_step` run the
    per-point work in loops (module docstring). Unrolled Newton; every output or the force
    outputs, and those over one sample per step or several (``samples``)."""

    def __init__(self, model, **kw):
        super().__init__(model, **kw)
        if self.newton != "unrolled":
            raise ValueError("LoopStepper: unrolled Newton only")

    # -- the point functions ------------------------------------------------------------
    @cached_property
    def _runs(self) -> list[tuple[int, int, tuple[str, str]]]:
        """(first point, end, pattern) for every run of points of one pruning pattern."""
        return self._runs_of(self.kink_pattern)

    @cached_property
    def _runs_split(self) -> list[tuple[int, int, tuple[str, str, str]]]:
        """:attr:`_runs` for the plain step's post-step, whose points sum the detachment
        flux above x_split too: the pattern also says whether a point's split weight is
        exactly 0 or 1 or evaluated (:meth:`RadauStepper._split_weight`)."""
        return self._runs_of(lambda xc: self.kink_pattern(xc) + (self.split_pattern(xc),))

    def _runs_of(self, pattern) -> list:
        centres = self.model.grid.x_lo + self.model.grid.offsets
        pats = [pattern(xc) for xc in centres]
        runs, j0 = [], 0
        for j in range(1, len(pats) + 1):
            if j == len(pats) or pats[j] != pats[j0]:
                runs.append((j0, j, pats[j0]))
                j0 = j
        return runs

    def _point_expr(self, pat, end_rate: bool = False, points: int = 1):
        """One point's (offset, n0, shared) → N2 and its terms of the two stages' sums of
        Eqn 10, [N1 x1, N2 x2, n_iso(x1) x1, n_iso(x2) x2] (SX), for pruning pattern
        ``pat``: the expressions of :meth:`RadauStepper._stages` for that point. With
        ``points`` > 1, as many points of the pattern at once: offsets, n0 and N2 of that
        length, the terms summed over them.

        ``end_rate`` (steps over several samples): three more terms, those of the sums
        of :meth:`_end_rate_from_sums` at the step's end, [x2 dn/dt, N2, d(n_iso x)/dx at
        x2], dn/dt by Eqn 7 at N2.

        A pattern of three (:attr:`_runs_split`: the plain step's post-step with every
        output) adds the point's terms of the detachment fluxes (Eqn 11) at the end and at
        the first stage, [g N2, w g N2, g N1, w g N1] with w its split weight there (those
        at the first stage for the step's quadrature of the fluxes,
        :data:`collocation.STEP_INTEGRALS`), then those of the local error estimate,
        [|e x2|, |e|] (:func:`collocation.local_error`), and x_split, l̃_CE and q·f_isom at
        the step's start as inputs."""
        off, n0 = ca.SX.sym("off", points), ca.SX.sym("n0", points)
        sh = ca.SX.sym("sh", _N_SHARED)
        Z, c, k, qf, dt = sh[0:2], sh[2], sh[3], sh[4:6], sh[6]
        f1, g1, g2, g3, sig, lopt = (sh[i] for i in range(7, 13))

        def rates_iso(x):
            nrm = [None] * 4
            for kink, (iP, ip), kind in zip((0.0, 1.0), ((0, 2), (1, 3)), pat[:2]):
                if kind == "erf":
                    u = (x - kink) / sig
                    nrm[iP], nrm[ip] = Phi(u), phi(u)
                else:
                    nrm[iP], nrm[ip] = float(kind), 0.0
            f, g = rates.rates_from_normals(x, nrm, f1, g1, g2, g3, sig)
            # M₀'s term (model.isometric_moment: a structurally zero f adds nothing)
            return f, g, ca.SX(0.0) if ca.SX(f).is_zero() else f / (f + g) * x

        xs, alpha, beta, iso, gs = [], [], [], [], []
        for i in range(2):
            l_ce = Z[i] * lopt
            x = off + k * l_ce - c                                       # Eqn 9
            f, g, iso_i = rates_iso(x)
            xs.append(x)
            alpha.append(qf[i] * f)                                      # Eqn 7 input
            beta.append(f + g)
            iso.append(iso_i)
            gs.append(g)
        N1, N2 = collocation_solve(n0, alpha, beta, dt)
        terms = [N1 * xs[0], N2 * xs[1], iso[0], iso[1]]
        if end_rate:
            ndot = alpha[1] - beta[1] * N2                               # Eqn 7
            xsym = ca.SX.sym("x")
            slope = ca.jacobian(rates_iso(xsym)[2], xsym)
            slope = ca.vertcat(*[ca.substitute(slope, xsym, xs[1][j]) for j in range(points)])
            terms += [xs[1] * ndot, N2, slope]
        inputs = [off, n0, sh]
        if len(pat) == 3:
            x_split = ca.SX.sym("x_split")
            w = [Phi((x - x_split) / sig) if pat[2] == "erf" else float(pat[2]) for x in xs]
            terms += [gs[1] * N2, w[1] * gs[1] * N2, gs[0] * N1, w[0] * gs[0] * N1]
            # the local error estimate (collocation.local_error): the rates at the step's
            # start, at l̃_CE = z0 and q·f_isom = qf0 there
            z0, qf0 = ca.SX.sym("z0"), ca.SX.sym("qf0")
            f0, g0, _ = rates_iso(off + k * z0 * lopt - c)
            rate = [qf0 * f0 - (f0 + g0) * n0, alpha[0] - beta[0] * N1, alpha[1] - beta[1] * N2]
            err = collocation.local_error(rate, f0 + g0, dt)
            terms += [ca.fabs(err * xs[1]), ca.fabs(err)]
            inputs += [x_split, z0, qf0]
        return inputs, N2, ca.vertcat(*[ca.sum1(ca.SX(t)) for t in terms])

    def _dp(self, theta: tuple[str, ...]) -> ca.DM:
        """dp/dθ (n_p × nθ): ones where parameter θ_j sits in p."""
        names = self.model.param_names
        Dp = ca.DM.zeros(len(names), len(theta))
        for j, t in enumerate(theta):
            Dp[names.index(t), j] = 1.0
        return Dp

    def _point_maps(self, kind: str,
                    theta: tuple[str, ...] = ()) -> list[tuple[int, int, int, ca.Function]]:
        """Per run: the point function mapped over the run's points, K at a time
        (:data:`POINTS_PER_CALL`, a run's remainder in one call), as (first, end, K, map):

        * ``"chord"``: (off, n0, shared) → the sum terms (Newton's chord iteration);
        * ``"post"``: (off, n0, shared[, x_split]) → N2 and the sum terms of the plain
          step's post-step: with every output (x_split an input), those of the fluxes
          too; over several samples, those of the end rate;
        * ``"newton"``: (off, n0, shared, dqf [2]) → the sum terms and their derivatives
          along the two stage lengths; Z_i moves Z_i and q·f_isom(Z_i) (by dqf_i) only;
        * ``"sens"``: (off, n0, shared, dn0 [nθ × K], dvar [6 × (2 + nθ)]) → N2, the sum
          terms (with those of the end rate for steps over several samples: 7 rows),
          dN2ᵀ [(2 + nθ) × K] and the terms' derivatives [4 or 7 × (2 + nθ)], in the 2
          directions along Z (dn0 zero) and the nθ along [S; dp/dθ]. dvar: the derivatives
          of the shared Z, c, k, q·f_isom; those of the parameters are constants of θ.

        A map passes each call its own copy of the shared inputs and seeds (it repeats
        them, call by call), so the seeds known when the step is built are not passed.
        The sum terms and their derivatives are summed over the run by the map itself."""
        nth = len(theta)
        rows = [self.model.param_names.index(name) for name in _SHARED_PARAMS]
        key = f"_maps_{kind}_{'_'.join(theta)}"
        if key not in self.__dict__:
            out, ones = [], {}
            all_out = kind == "post" and self.outputs == "all"
            runs = self._runs_split if all_out else self._runs
            for a, b, pat, K in self._blocks(runs, POINTS_PER_CALL):
                if (pat, K) in ones:
                    one, reduced_in, reduced_out = ones[pat, K]
                    out.append((a, b, K, one.map(f"{one.name()}_map{a}", "serial", (b - a) // K,
                                                 reduced_in, reduced_out)))
                    continue
                inputs, N2, terms = self._point_expr(
                    pat, end_rate=kind in ("sens", "post") and self.samples > 1, points=K)
                off, n0, sh = inputs[:3]
                name = f"point_{kind}{nth or ''}_{'_'.join(pat)}_{K}"
                if kind == "chord":
                    one = ca.Function(name, [off, n0, sh], [terms], {"cse": True})
                    reduced_in, reduced_out = [2], [0]
                elif kind == "post":
                    one = ca.Function(name, inputs, [N2, terms], {"cse": True})
                    reduced_in, reduced_out = list(range(2, len(inputs))), [1]
                elif kind == "newton":
                    dqf = ca.SX.sym("dqf", 2)
                    seed = ca.SX.zeros(_N_SHARED, 2)
                    seed[0, 0] = seed[1, 1] = 1.0
                    seed[4, 0], seed[5, 1] = dqf[0], dqf[1]
                    one = ca.Function(name, [off, n0, sh, dqf], [terms, ca.jtimes(terms, sh, seed)],
                                      {"cse": True})
                    reduced_in, reduced_out = [2, 3], [0, 1]
                else:
                    D = 2 + nth
                    # dn0: the K points' seeds, a point's nθ in a column (SnT's layout)
                    dn0, dvar = ca.SX.sym("dn0", nth, K), ca.SX.sym("dvar", _N_VARYING, D)
                    seed = ca.vertcat(ca.horzcat(ca.SX.zeros(K, 2), dn0.T), dvar,
                                      ca.SX.zeros(1, D),
                                      ca.horzcat(ca.SX.zeros(len(_SHARED_PARAMS), 2),
                                                 ca.SX(self._dp(theta)[rows, :])))
                    v = ca.vertcat(n0, sh)
                    # dN2 transposed (D × K): a point's directions in a column, dN2ᵀ's layout
                    one = ca.Function(name, [off, n0, sh, dn0, dvar],
                                      [N2, terms, ca.jtimes(N2, v, seed).T,
                                       ca.jtimes(terms, v, seed)], {"cse": True})
                    reduced_in, reduced_out = [2, 4], [1, 3]
                ones[pat, K] = one, reduced_in, reduced_out
                out.append((a, b, K, one.map(f"{name}_map{a}", "serial", (b - a) // K,
                                             reduced_in, reduced_out)))
            self.__dict__[key] = out
        return self.__dict__[key]

    @staticmethod
    def _blocks(runs, block: int) -> list[tuple[int, int, tuple, int]]:
        """The runs cut into (first, end, pattern, K): calls of K points each, K = ``block``
        for the bulk of a run and its remainder once."""
        out = []
        for a, b, pat in runs:
            bulk = a + (b - a) // block * block
            if bulk > a:
                out.append((a, bulk, pat, block))
            if b > bulk:
                out.append((bulk, b, pat, b - bulk))
        return out

    def _map_args(self, a, b, K, n):
        """The offsets and n of points a … b − 1 as a map over calls of K points takes
        them: K × calls, a call's points in a column."""
        calls = (b - a) // K
        off = ca.DM(self.model.grid.offsets[a:b].reshape(calls, K).T)
        return off, ca.reshape(n[a:b], K, calls)

    def _sums(self, n, sh, dqf=None):
        """S4 = Δξ Σ_j [N1 x1, N2 x2, n_iso x1, n_iso x2] (the sums of Eqn 10 at the two
        stages) and, with ``dqf`` = d(q·f_isom(Z_i))/dZ_i (2), ∂S4/∂Z (MX; Newton)."""
        dxi = self.model.grid.dxi
        S4, dS4 = 0, 0
        for a, b, K, fun in self._point_maps("chord" if dqf is None else "newton"):
            off, nk = self._map_args(a, b, K, n)
            if dqf is None:
                S4 = S4 + fun(off, nk, sh)
            else:
                s4, ds4 = fun(off, nk, sh, dqf)
                S4, dS4 = S4 + s4, dS4 + ds4
        return (dxi * S4, None) if dqf is None else (dxi * S4, dxi * dS4)

    def _points_post(self, n, sh, p, start=()):
        """(S, N2) of the plain step's post-step (MX): the points' sums (those of Eqn 10
        at the two stages, then the fluxes' and the error estimate's with every output
        (``start``: l̃_CE and q·f_isom at the step's start), or the end rate's over several
        samples) and N2, the state's n after the step."""
        x_split = p[self.model.param_names.index("x_split")]
        N2, S = [], 0
        for a, b, K, fun in self._point_maps("post"):
            extra = [x_split, *start] if fun.n_in() > 3 else []
            n2, s = fun(*self._map_args(a, b, K, n), sh, *extra)
            N2.append(ca.reshape(n2, b - a, 1))
            S = S + s
        return self.model.grid.dxi * S, ca.vertcat(*N2)

    def _points_sens(self, n, SnT, sh, dvar, theta):
        """(S4, N2, dS4, dN2ᵀ) for the sensitivity step: with the state's sensitivities
        SnT (nθ × N, one column per point) and ``dvar`` (6 × (2 + nθ): the derivatives
        of the shared Z, c, k, q·f_isom); dN2ᵀ is (2 + nθ) × N, one column per point, as
        the maps write it (MX)."""
        N2, S4, dN2T, dS4 = [], 0, [], 0
        for a, b, K, fun in self._point_maps("sens", theta):
            # columns a:b of SnT are contiguous: the points' seeds one after the other, K
            # points (columns) per call
            n2, s4, dn2, ds4 = fun(*self._map_args(a, b, K, n), sh, SnT[:, a:b], dvar)
            N2.append(ca.reshape(n2, b - a, 1))
            dN2T.append(dn2)
            S4, dS4 = S4 + s4, dS4 + ds4
        dxi = self.model.grid.dxi
        return dxi * S4, ca.vertcat(*N2), dxi * dS4, ca.horzcat(*dN2T)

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

    def _post_scalars(self, Z, q, S4, n_last, inner=None):
        """(res, [γ, l̃_CE, c, A0, A1, dl̃_CE/dt] after the step, y): the post-step of
        :meth:`RadauStepper._post_res` (force outputs) without n. Over several samples,
        ``S4`` holds the end rate's sums too and ``inner`` the step's inputs after
        :data:`collocation.U_NAMES` (the inner samples' τ and l_MTC, dl_MTC/dt at the end)."""
        m = self.model
        P = m.P
        res = self._balance(Z, q, S4)
        k, c = q["k"], q["c"]
        l_ce = Z[1] * P["l_ce_opt"]
        lag = ca.fmax(ca.fabs(k * Z[0] * P["l_ce_opt"] - c - m.grid.x_lo),
                      ca.fabs(k * l_ce - c - m.grid.x_lo))
        A0e, A1e = q["A"][1]
        if self.samples == 1:
            zdot, inner_forces = (Z[1] - q["z"]) / q["dt"], []
        else:
            zdot = self._end_rate_from_sums(Z, q, S4, inner[-1])
            inner_forces = self._inner_forces(Z, dict(q, inner=inner), zdot)
        scalars = ca.vertcat(q["gam1"], Z[1], c, A0e, A1e, zdot)
        if self.outputs == "all":
            # S4[4:6]: the detachment fluxes' sums (Eqn 11); the left edge feeds the
            # reservoir, only the right edge can lose bridges (RadauStepper._post_res)
            out = m.outputs_from_sums(q["gam1"], l_ce, q["lm"][1], S4[1], S4[3], S4[4], S4[5],
                                      moment=A1e + k * l_ce * A0e, flux_below=P["g2"] * A0e,
                                      n_edge=ca.fabs(n_last))
            # the step's integrals without the terms of the pre-step (the reservoir's
            # detachments, γ, the bridges lost at the right): :meth:`step` adds them
            ints = self._integrals_from_sums(dict(dt=q["dt"], int_res=0, int_gam=0, lost=0),
                                             [S4[6], S4[4]], [S4[7], S4[5]])
            # the local error estimate's sums (collocation.STEP_ERRORS)
            errs = [S4[8] / S4[3], S4[9]]
            y = ca.vertcat(*[out[name] for name in HuxleyModel.OUTPUTS], *ints, *errs)
        else:
            f_see = elements.see_force(q["lm"][1] - l_ce, P["F_max"], P["l_see_slack"],
                                       P["eps_see"])
            y = ca.vertcat(f_see, res[1] * P["F_max"], ca.fabs(n_last), *inner_forces)
        return res, scalars, ca.vertcat(y, lag, ca.mmax(ca.fabs(res)))

    def _end_rate_from_sums(self, Z, q, S, lm_rate):
        """dl̃_CE/dt at the step's end (:meth:`RadauStepper._end_rate`) from the points'
        sums S[4:7] = Δξ Σ_j [x_j dn_j/dt, n_j, d(n_iso x)/dx (x_j)] at the end (SX).

        Eqn 2 as G(l̃_CE, l_MTC, Δξ Σ n x, M₀, mom) with F_CE from its sums (Eqn 10):
        at fixed n, l̃_CE moves every x_j by k l_CE,opt, hence Σ n x by k l_CE,opt Σ n and
        M₀ by k l_CE,opt Σ d(n_iso x)/dx; the reservoir's moment mom = A1 + k l_CE A0
        moves with l̃_CE and decays at g2."""
        m = self.model
        P = m.P
        z, lm, nx, M0, mom = (ca.SX.sym(v) for v in ("z", "lm", "nx", "M0", "mom"))
        G = m.force_balance(None, z * P["l_ce_opt"], lm, None,
                            f_ce=m.ce_force_from_sums(nx, M0, mom))
        dG = ca.Function("balance_partials", [z, lm, nx, M0, mom, m.p],
                         [ca.gradient(G, ca.vertcat(z, lm, nx, M0, mom))])
        A0e, A1e = q["A"][1]
        k, lopt = q["k"], P["l_ce_opt"]
        mom_e = A1e + k * Z[1] * lopt * A0e
        G_z, G_lm, G_nx, G_M0, G_mom = ca.vertsplit(dG(Z[1], q["lm"][1], S[1], S[3], mom_e, m.p))
        G_zz = G_z + k * lopt * (G_nx * S[5] + G_M0 * S[6] + G_mom * A0e)
        return -(G_nx * S[4] + G_lm * lm_rate - G_mom * P["g2"] * mom_e) / G_zz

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
        sh_Z = ca.jacobian(sh, Z)
        # Z_i moves the shared Z_i and q·f_isom(Z_i) only (the point maps' seeds)
        assert sh_Z.nnz() == 4 and all(sh_Z.sparsity().has_nz(i, i)
                                       and sh_Z.sparsity().has_nz(4 + i, i) for i in range(2))
        return (ca.Function("shared", [Z, Q, p], [sh, ca.vertcat(sh_Z[4, 0], sh_Z[5, 1])]),
                ca.Function("balance", [Z, Q, S4, p],
                            [res, ca.jacobian(res, Z), ca.jacobian(res, S4)]),
                ca.Function("newton_update", [Z, G, J], [self._update(Z, G, J)]))

    @cached_property
    def _newton_more(self) -> ca.Function:
        """:meth:`RadauStepper._newton_more` from the point maps: one Newton iteration
        (Z, r, n, Q, p) → (Z⁺, r⁺), r⁺ = max |G(Z)|, at the shifted n and the pre-step
        scalars Q (MX). The refinement of a step that needs it then costs a Newton pass
        over the points, not the unrolled step's code."""
        shared, balance, update = self._newton_parts
        Z, r = ca.MX.sym("Z", 2), ca.MX.sym("r")
        n, Q, p = ca.MX.sym("n", self.N), ca.MX.sym("Q", _N_PRE), ca.MX.sym("p", self.model.p.numel())
        sh, dqf = shared(Z, Q, p)
        S4, dS4 = self._sums(n, sh, dqf)
        G, G_Z, G_S = balance(Z, Q, S4, p)
        return ca.Function("newton_more", [Z, r, n, Q, p],
                           [update(Z, G, G_Z + ca.mtimes(G_S, dS4)), ca.mmax(ca.fabs(G))])

    # -- the step in MX -----------------------------------------------------------------
    def _pre_mx(self, X, U, p, SnT=None, SsT=None, Dp=None):
        """(shifted n, pre-step scalars Q) at the start of a step (MX), from the state X;
        for a sensitivity step (SnT given) (shifted n, shifted SnT, Q, dQ/dθ [16 × nθ]),
        from X, its sensitivities SnT (nθ × N: n) and SsT (nθ × 6: the scalars), and
        dp/dθ = Dp."""
        N, dxi = self.N, self.model.grid.dxi
        nth = 0 if SnT is None else SnT.shape[0]
        n, xs = X[:N], X[N:]
        count, (xq, Uq, Q_expr) = self._pre_parts
        m = count(xs[1], xs[2], p)
        # the bridges leaving at the left join the reservoir (RadauStepper._pre); m is
        # piecewise constant, so the leaving set has no derivative
        j = ca.DM(np.arange(N))
        w0 = ca.if_else(j < -m, dxi, 0.0)
        w1 = w0 * (j * dxi - xs[2])
        L0, L1 = ca.dot(w0, n), ca.dot(w1, n)
        xs2 = ca.vertcat(xs[:3], xs[3] + L0, xs[4] + L1, xs[5])
        pq = self.model.p
        if SnT is None:
            Q = ca.Function("pre_scalars", [xq, Uq, pq], [Q_expr])(xs2, U, p)
            n_sh = self._shift_cases(0)(m + self.max_shift, n)
            return n_sh, Q
        dL0 = ca.mtimes(SnT, w0)
        dL1 = ca.mtimes(SnT, w1) - SsT[:, 2] * L0
        dxs2 = ca.horzcat(SsT[:, :3], SsT[:, 3] + dL0, SsT[:, 4] + dL1, SsT[:, 5]).T
        dxq, dpq = ca.SX.sym("dxs", 6, nth), ca.SX.sym("dp", pq.numel(), nth)
        fwd = ca.Function("pre_scalars_fwd", [xq, Uq, pq, dxq, dpq],
                          [Q_expr, ca.jtimes(Q_expr, ca.vertcat(xq, pq), ca.vertcat(dxq, dpq))])
        Q, dQ = fwd(xs2, U, p, dxs2, Dp)
        n_sh, S_sh = self._shift_cases(nth)(m + self.max_shift, n, ca.vec(SnT))
        return n_sh, ca.reshape(S_sh, nth, N), Q, dQ

    def _shift_cases(self, nth: int) -> ca.Function:
        """(index m + max_shift, n, vec SnT) → n and vec SnT shifted by m points (n alone
        for ``nth`` = 0)
        (:meth:`RadauStepper._shift`: point j takes point j − m's values, entering points
        get 0), one run-time case per m. The window re-anchors in most steps (1524 of the
        benchmark trial's 2000), by a cell or two; with SnT stored point by point, a case
        is one contiguous copy, where the barrel shifter costs log2(max_shift) passes over
        both arrays."""
        N = self.N
        # with no sensitivities (nθ = 0: the plain step), n alone
        args = [ca.MX.sym("n", N)] + ([ca.MX.sym("S", nth * N)] if nth else [])

        def moved(x, s):            # x shifted down by s ≥ 0 entries (up by −s if s < 0)
            L = x.numel()
            if abs(s) >= L:
                return ca.MX.zeros(L)
            if s >= 0:
                return ca.vertcat(ca.MX.zeros(s), x[:L - s]) if s else x
            return ca.vertcat(x[-s:], ca.MX.zeros(-s))

        cases = [ca.Function(f"shift_{m + self.max_shift}", args,
                             [moved(v, m * (1 if i == 0 else nth)) for i, v in enumerate(args)])
                 for m in range(-self.max_shift, self.max_shift + 1)]
        never = ca.Function("shift_out_of_range", args, [ca.MX.nan(v.numel()) for v in args])
        return ca.Function.conditional("shift_by", cases, never)

    def _newton_mx(self, n, Q, p):
        """Z after the unrolled step's Newton and chord iterations (MX), with the Jacobian
        from the point functions' own derivatives along Z."""
        shared, balance, update = self._newton_parts
        Z, J = self._unpack(Q)["Z0"], None
        for it in range(self.iterations + self.chord):
            sh, dqf = shared(Z, Q, p)
            if it < self.iterations:
                S4, dS4 = self._sums(n, sh, dqf)
                G, G_Z, G_S = balance(Z, Q, S4, p)
                J = G_Z + ca.mtimes(G_S, dS4)
            else:
                G = balance(Z, Q, self._sums(n, sh)[0], p)[0]
            Z = update(Z, G, J)
        return Z

    def sensitivity_step(self, theta: tuple[str, ...]) -> ca.Function:
        """:meth:`RadauStepper.sensitivity_step`, laid out in loops: the same inputs and
        outputs and the same implicit-function chain, but the state's sensitivities stored
        state by state (:meth:`sens_state`: a point's nθ values together), so that a run's
        seeds are contiguous and the chain needs no transposes. The pre-step (shift,
        reservoir) is computed once, for Newton and for the post-step."""
        nth, nx, N = len(theta), self.n_state, self.N
        D = 2 + nth
        XS, U = ca.MX.sym("XS", nx * (1 + nth)), ca.MX.sym("U", self.n_input)
        p = ca.MX.sym("p", self.model.p.numel())
        X = XS[:nx]
        SnT = ca.reshape(XS[nx:nx + N * nth], nth, N)
        SsT = ca.reshape(XS[nx + N * nth:], nth, nx - N)
        Dp = self._dp(theta)
        n, SnT_sh, Q, dQ = self._pre_mx(X, U, p, SnT, SsT, Dp)

        # the post-step at the stage lengths Z: every direction, the two along Z, then the
        # nθ along [S; dp/dθ]
        Zm, nm, Sm, Qm, dQm = (ca.MX.sym("Z", 2), ca.MX.sym("n", N), ca.MX.sym("SnT", nth, N),
                               ca.MX.sym("Q", _N_PRE), ca.MX.sym("dQ", _N_PRE, nth))
        dZ_all = ca.horzcat(ca.DM.eye(2), ca.DM.zeros(2, nth))
        dQ_all = ca.horzcat(ca.MX.zeros(_N_PRE, 2), dQm)
        dp_all = ca.horzcat(ca.DM.zeros(p.numel(), 2), Dp)
        Zs, Qs, S4s = self._syms
        ps = self.model.p
        dZs, dQs, dps = (ca.SX.sym("dZ", 2, D), ca.SX.sym("dQ", _N_PRE, D),
                         ca.SX.sym("dp", ps.numel(), D))
        sh_expr = self._shared(Zs, self._unpack(Qs))
        # the shared inputs after Z, c, k, q·f_isom: dt (from U) and the parameters, whose
        # seeds the point functions hold as constants
        _, (xq, _, Q_expr) = self._pre_parts
        assert ca.is_equal(sh_expr[_N_VARYING], Qs[6]) and not ca.depends_on(
            Q_expr[6], ca.vertcat(xq, ps))
        assert all(ca.is_equal(sh_expr[_N_VARYING + 1 + i], self.model.P[name], 0)
                   for i, name in enumerate(_SHARED_PARAMS))
        var = sh_expr[:_N_VARYING]
        shared_fwd = ca.Function("shared_fwd", [Zs, Qs, ps, dZs, dQs, dps], [
            sh_expr, ca.jtimes(var, ca.vertcat(Zs, Qs, ps), ca.vertcat(dZs, dQs, dps))])
        sh, dvar = shared_fwd(Zm, Qm, p, dZ_all, dQ_all, dp_all)
        S4, N2, dS4, dN2T = self._points_sens(nm, Sm, sh, dvar, tuple(theta))
        # the post-step's scalars and their derivatives; n⁺ = N2 enters X⁺ as it is. The
        # inner samples' inputs (none for one sample per step) have no derivative
        nS, ns = S4.numel(), self.samples
        inner_s = ca.SX.sym("inner", self.n_input - len(collocation.U_NAMES))
        inner_m = ca.MX.sym("inner", inner_s.sparsity())
        n_last, dS4s, S4v = ca.SX.sym("n_last"), ca.SX.sym("dS4", nS, D), ca.SX.sym("S", nS)
        res, scalars, y = self._post_scalars(Zs, self._unpack(Qs), S4v, n_last, inner_s)
        # the forces whose sensitivities are wanted: at the step's end, then inside it
        rows = ca.vertcat(res, scalars, y[0], y[3:3 + ns - 1])
        post_fwd = ca.Function("post_fwd", [Zs, Qs, S4v, n_last, inner_s, ps, dZs, dQs, dS4s,
                                            dps], [
            scalars, y, ca.jtimes(rows, ca.vertcat(Zs, Qs, S4v, ps),
                                  ca.vertcat(dZs, dQs, dS4s, dps))])
        scal, yv, T = post_fwd(Zm, Qm, S4, N2[-1], inner_m, p, dZ_all, dQ_all, dS4, dp_all)
        # rows of T: the residuals, the scalars of X⁺, the forces; n⁺'s are dN2ᵀ's columns
        dZ = self._dZ(T[:2, :2], T[:2, 2:])
        dsT = (T[2:, 2:] + ca.mtimes(T[2:, :2], dZ)).T         # nθ × (6 scalars, forces)
        dnT = dN2T[2:, :] + ca.mtimes(dZ.T, dN2T[:2, :])        # nθ × N
        nsc = nx - N
        # d force/dθ: nθ at the step's end, then nθ per inner sample (RadauStepper's order)
        body = ca.Function("sens_body", [Zm, nm, Sm, Qm, dQm, p, inner_m],
                           [ca.vertcat(N2, scal), ca.vertcat(ca.vec(dnT), ca.vec(dsT[:, :nsc])),
                            yv, ca.vec(dsT[:, nsc:])])
        newton = ca.Function("sens_newton", [nm, Qm, p], [self._newton_mx(nm, Qm, p)])
        self.fused_instructions["radau_sens"] = newton.n_instructions()

        # Newton, the post-step, and only where the final residual exceeds NEWTON_TOL, the
        # refinement (RadauStepper._adaptive) and the post-step again
        Z = newton(n, Q, p)
        inner = U[len(collocation.U_NAMES):]
        outs = body(Z, n, SnT_sh, Q, dQ, p, inner)
        nres = self.output_names.index("newton_res")
        Xn, dXn, yn, dF, taken = self._refine_branch(
            "radau_sens", body, outs, Z, [n, SnT_sh, Q, dQ, p, inner], (0, 2, 4),
            outs[2][nres] > collocation.NEWTON_TOL)
        return ca.Function("radau_sens_step", [XS, U, p],
                           [ca.vertcat(Xn, dXn), ca.vertcat(yn, taken, dF)],
                           ["XS", "U", "p"], ["XSf", "y"])

    @cached_property
    def step(self) -> ca.Function:
        """:meth:`RadauStepper.step` laid out in loops: the same inputs and outputs, every
        model output or the force outputs (over one sample or several). The pre-step is
        computed once, for Newton and for the post-step; the post-step's points are one
        map per run (:meth:`_points_post`)."""
        N = self.N
        X, U = ca.MX.sym("X", self.n_state), ca.MX.sym("U", self.n_input)
        p = ca.MX.sym("p", self.model.p.numel())
        n, Q = self._pre_mx(X, U, p)
        Zm, nm, Qm = ca.MX.sym("Z", 2), ca.MX.sym("n", N), ca.MX.sym("Q", _N_PRE)
        inner_s = ca.SX.sym("inner", self.n_input - len(collocation.U_NAMES))
        inner_m = ca.MX.sym("inner", inner_s.sparsity())
        shared = self._newton_parts[0]
        start_m = ca.MX.sym("start", 2)
        start = ca.vertsplit(start_m) if self.outputs == "all" else ()
        S, N2 = self._points_post(nm, shared(Zm, Qm, p)[0], p, start)
        Zs, Qs, _ = self._syms
        Sv, n_last = ca.SX.sym("S", S.numel()), ca.SX.sym("n_last")
        _, scalars, y = self._post_scalars(Zs, self._unpack(Qs), Sv, n_last, inner_s)
        post = ca.Function("post_scalars", [Zs, Qs, Sv, n_last, inner_s, self.model.p],
                           [scalars, y])
        scal, yv = post(Zm, Qm, S, N2[-1], inner_m, p)
        body = ca.Function("step_body", [Zm, nm, Qm, p, inner_m, start_m],
                           [ca.vertcat(N2, scal), yv])
        newton = ca.Function("step_newton", [nm, Qm, p], [self._newton_mx(nm, Qm, p)])
        self.fused_instructions["radau"] = newton.n_instructions()
        # Newton, the post-step, and only where the final residual exceeds NEWTON_TOL, the
        # refinement (RadauStepper._adaptive) and the post-step again
        Z = newton(n, Q, p)
        inner = U[len(collocation.U_NAMES):]
        st = self._start_scalars(X, U, p)
        outs = body(Z, n, Q, p, inner, st)
        nres = self.output_names.index("newton_res")
        Xn, yn, taken = self._refine_branch("radau", body, outs, Z, [n, Q, p, inner, st],
                                            (0, 1, 2), outs[1][nres] > collocation.NEWTON_TOL)
        if self.outputs == "all":
            yn = self._edge_terms(X, U, p, yn)
        return ca.Function("radau_step", [X, U, p], [Xn, ca.vertcat(yn, taken)],
                           ["X", "U", "p"], ["Xf", "y"])

    def _start_scalars(self, X, U, p):
        """[l̃_CE, q·f_isom] at the step's start (MX): the inputs of the local error
        estimate's rates there (:meth:`RadauStepper._pre`)."""
        xq, Uq = ca.SX.sym("xs", 6), ca.SX.sym("U", self.n_input)
        pre = self._pre(ca.vertcat(ca.DM.zeros(self.N), xq), Uq)
        fun = ca.Function("start_scalars", [xq, Uq, self.model.p],
                          [ca.vertcat(pre["z"], pre["qf0"])])
        return fun(X[self.N:], U, p)

    def _edge_terms(self, X, U, p, y):
        """The plain step's outputs ``y`` (every output, MX) with the pre-step's terms of
        :data:`collocation.STEP_INTEGRALS`: the reservoir's detachments and γ's integral
        (exact, :meth:`RadauStepper._pre`), the bridges that left the window at the right
        (counted in J2 and in ``n_lost``, their largest n in ``n_edge``)."""
        N, dxi = self.N, self.model.grid.dxi
        n, xs = X[:N], X[N:]
        m = self._pre_parts[0](xs[1], xs[2], p)
        j = ca.DM(np.arange(N))
        L0 = ca.dot(ca.if_else(j < -m, dxi, 0.0), n)
        right = ca.if_else(j >= N - m, 1.0, 0.0) * n
        lost, lost_max = dxi * ca.sum1(right), ca.mmax(ca.fabs(right))
        # γ and the reservoir from RadauStepper._pre on the carried scalars (A0 with the
        # bridges leaving at the left)
        xq, Uq = ca.SX.sym("xs", 6), ca.SX.sym("U", self.n_input)
        pre = self._pre(ca.vertcat(ca.DM.zeros(N), xq), Uq)
        ys, L, ls, lm = (ca.SX.sym("y", y.numel()), ca.SX.sym("L0"), ca.SX.sym("lost"),
                         ca.SX.sym("lost_max"))
        pre_a = ca.substitute([pre["int_res"], pre["int_gam"]], [xq[3]], [xq[3] + L])
        names = self.output_names
        i1, i2, ig, il, ie = (names.index(v) for v in ("int_j1", "int_j2", "int_gamma",
                                                        "n_lost", "n_edge"))
        out = [ys[i] for i in range(y.numel())]
        out[i1] = out[i1] + pre_a[0]
        out[i2] = out[i2] + ls
        out[ig] = pre_a[1]
        out[il] = ls
        out[ie] = ca.fmax(out[ie], lm)
        patch = ca.Function("edge_terms", [ys, xq, Uq, self.model.p, L, ls, lm],
                            [ca.vertcat(*out)])
        return patch(y, xs, U, p, L0, lost, lost_max)

    def sens_state(self, X, S) -> np.ndarray:
        """[X; vec(Sᵀ)]: the sensitivities of each state one after the other (the layout
        of :meth:`sensitivity_step`'s XS)."""
        return np.concatenate([X, np.asarray(S).ravel(order="C")])

    def split_sens_state(self, XS, nth: int) -> tuple[np.ndarray, np.ndarray]:
        """(X, S) from an XS of :meth:`sens_state`'s layout."""
        nx = self.n_state
        XS = np.asarray(XS)
        return XS[:nx], XS[nx:].reshape(nx, nth, *XS.shape[1:])
