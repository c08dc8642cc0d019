"""A cheap refit with new trials added to an identified animal: the existing data through
their Gauss–Newton quadratic model at the before-fit, the new trials simulated exactly.

A full identification over all trials takes about ten minutes per animal on two cores
(docs/identification.md §5), too slow to refit many candidate sets. At the before-fit
optimum ``z₀`` the existing data's cost is, to second order,

    ½ (z − z₀)ᵀ M₀ (z − z₀)        (M₀: their Fisher information, the Gauss–Newton Hessian)

in units of σ², because its gradient vanishes there. Adding new trials with measured
forces ``y`` gives the objective

    Φ(z) = ½ (z − z₀)ᵀ M₀ (z − z₀) + ½ Σ_new ‖(F(z) − y) / σ‖²

which :func:`refit` minimises by Levenberg–Marquardt steps (the Gauss–Newton step with
exact sensitivities of the new trials only, damped until Φ drops). The approximation is the quadratic model of
the old data: exact where their cost is quadratic in z over the move, which the validation
checks against a full refit (docs/design.md). The realised covariance is
``(M₀ + Σ SᵀS / σ̂²)⁻¹`` at the end point, with ``σ̂`` the new trials' residual SD.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..parameters import Parameters
from ..simulation import SimulationError, Simulator
from ..trial import Trial
from .information import NAMES, TIES, log_sensitivities, standard_errors


@dataclass
class Refit:
    """The refit's parameters and log-parameter vector, the realised standard errors, the
    new trials' residual SD σ̂ [N], the iterations and whether it converged."""

    params: Parameters
    z: np.ndarray
    se: np.ndarray
    sigma_new: float
    iterations: int
    converged: bool
    history: list = field(default_factory=list)
    message: str = ""


def _with_z(params: Parameters, names: Sequence[str], z: np.ndarray) -> Parameters:
    values = {n: float(np.exp(v)) for n, v in zip(names, z)}
    for tied, src in TIES.items():
        if src in values:
            values[tied] = getattr(params, tied) * values[src] / getattr(params, src)
    return params.replace(**values)


def refit(params0: Parameters, M0: np.ndarray, sigma: float, trials: Sequence[Trial],
          names: Sequence[str] = NAMES, *, max_iter: int = 20, tol: float = 1e-4,
          dxi: float | None = None) -> Refit:
    """Minimise Φ of the module docstring from ``params0`` (the before-fit) over the
    log-parameters ``names``; ``trials`` carry their measured ``force``. Stops when the
    largest step is below ``tol`` (log units) or Φ drops by less than 1e-3 (Φ is in units of
    σ²: a thousandth of one sample's noise), or after ``max_iter`` steps."""
    names = tuple(names)
    z0 = np.log([getattr(params0, n) for n in names])
    kw = {} if dxi is None else dict(dxi=dxi)
    sims = [Simulator(tr, pulse_width=params0.pulse_width, **kw) for tr in trials]
    ys = [np.asarray(tr.force, dtype=float) for tr in trials]

    def phi(z, P):
        e = np.concatenate([sim.run(P).force - y for sim, y in zip(sims, ys)])
        d = z - z0
        return 0.5 * float(d @ M0 @ d) + 0.5 * float(e @ e) / sigma ** 2

    z = z0.copy()
    P = params0
    hist, converged, msg = [], False, ""
    lam = 1e-3
    it = 0
    for it in range(1, max_iter + 1):
        try:
            es, Ss = [], []
            for sim, y in zip(sims, ys):
                F, S = log_sensitivities(sim.trial, P, names, sim=sim)
                es.append(F - y)
                Ss.append(S)
        except SimulationError as err:
            msg = f"sensitivities failed at iteration {it}: {err}"
            break
        e, S = np.concatenate(es), np.vstack(Ss)
        d = z - z0
        f0 = 0.5 * float(d @ M0 @ d) + 0.5 * float(e @ e) / sigma ** 2
        g = M0 @ d + S.T @ e / sigma ** 2
        H = M0 + S.T @ S / sigma ** 2
        # Levenberg–Marquardt damping of the Gauss–Newton step, raised until Φ drops
        ft, zt, Pt, step = np.inf, z, P, np.zeros_like(z)
        for _ in range(12):
            step = -np.linalg.solve(H + lam * np.diag(np.diag(H)), g)
            zt = z + step
            Pt = _with_z(params0, names, zt)
            try:
                ft = phi(zt, Pt)
            except SimulationError:
                ft = np.inf
            if ft <= f0:
                lam = max(lam / 3.0, 1e-9)
                break
            lam *= 4.0
        if not ft <= f0:
            msg = f"no descent at iteration {it} (Φ {f0:.6g})"
            break
        t = 1.0
        z, P = zt, Pt
        hist.append(dict(iteration=it, phi=ft, step=float(np.max(np.abs(t * step))), t=t))
        if np.max(np.abs(t * step)) < tol or f0 - ft < 1e-3:
            converged = True
            break
    # the realised covariance at the end point, with the new trials' own noise level
    es, Ss = [], []
    for sim, y in zip(sims, ys):
        F, S = log_sensitivities(sim.trial, P, names, sim=sim)
        es.append(F - y)
        Ss.append(S)
    e, S = np.concatenate(es), np.vstack(Ss)
    sig_new = float(np.sqrt(e @ e / max(1, e.size - len(names))))
    se = standard_errors(M0 + S.T @ S / sig_new ** 2)
    return Refit(P, z, se, sig_new, it, converged, hist, msg)
