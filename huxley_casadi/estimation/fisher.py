"""Local identifiability at an optimum (:func:`identifiability`): Fisher information from
the residual Jacobian, standard errors, correlations and the eigen-decomposition that
names the poorly determined parameter combinations."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..records import jsonable


@dataclass
class Identifiability:
    """Local identifiability at an optimum, in z = log θ (relative changes).

    ``fim``: Gauss–Newton Fisher information ``J_Fᵀ J_F / σ²`` of the data about z, with
    ``J_F = ∂F/∂z`` on every sample and σ the force-noise SD estimated from the residuals
    (iid Gaussian force noise). ``cov``: the covariance of the least-squares estimate (the
    sandwich ``(JᵀJ)⁻¹ Jᵀ Σ_r J (JᵀJ)⁻¹``, equal to ``fim⁻¹`` when the residual weights are
    uniform). ``se``: standard errors of z, i.e. relative standard errors of θ for log
    parameters. ``eigenvalues``/``eigenvectors``: of ``fim`` (ascending); an eigenvector
    ``v`` with eigenvalue λ is the combination ``Σ v_j log θ_j`` determined to ±1/√λ.
    """

    names: list[str]
    sigma: float
    fim: np.ndarray
    cov: np.ndarray
    se: np.ndarray
    corr: np.ndarray
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    n_obs: int

    @property
    def condition(self) -> float:
        lo, hi = self.eigenvalues[0], self.eigenvalues[-1]
        return float(hi / lo) if lo > 0 else math.inf

    def weak_directions(self, se_threshold: float = 0.1, min_weight: float = 0.15) -> list[dict]:
        """Eigen-directions determined worse than ``se_threshold`` (in log units: 0.1 ≈ 10 %)."""
        out = []
        for lam, v in zip(self.eigenvalues, self.eigenvectors.T):
            se = 1.0 / math.sqrt(lam) if lam > 0 else math.inf
            if se < se_threshold:
                continue
            v = v * np.sign(v[np.argmax(np.abs(v))])
            terms = sorted(((float(c), n) for c, n in zip(v, self.names) if abs(c) >= min_weight),
                           key=lambda t: -abs(t[0]))
            out.append(dict(se=se, eigenvalue=float(lam), vector=dict(zip(self.names, map(float, v))),
                            combination=" ".join(f"{c:+.2f}·log {n}" for c, n in terms)))
        return out

    def to_dict(self) -> dict:
        return jsonable(dict(names=self.names, sigma=self.sigma, n_obs=self.n_obs,
                             fim=self.fim, cov=self.cov, se_log=self.se, corr=self.corr,
                             eigenvalues=self.eigenvalues, eigenvectors=self.eigenvectors,
                             condition=self.condition, weak_directions=self.weak_directions()))


def identifiability(J: np.ndarray, r: np.ndarray, names: Sequence[str], row_scale=None) -> Identifiability:
    """Identifiability from the residual Jacobian ``J = ∂r/∂z`` and residual ``r``.

    ``row_scale``: ``r = row_scale · (F_model − F_meas)`` per row (the residual's weights);
    with it the force-noise σ and the data's Fisher information are in force units, and the
    covariance is the sandwich of the weighted estimate. Without it, the rows are taken as
    iid (σ in residual units).
    """
    J = np.asarray(J, dtype=float)
    r = np.asarray(r, dtype=float).ravel()
    m, p = J.shape
    if m <= p:
        raise ValueError(f"identifiability: {m} residuals for {p} parameters")
    s = np.ones(m) if row_scale is None else np.asarray(row_scale, dtype=float).ravel()
    e = r / s
    sigma2 = float(e @ e) / (m - p)
    JF = J / s[:, None]
    fim = JF.T @ JF / sigma2
    A = J.T @ J
    Ainv = np.linalg.pinv(A)
    cov = Ainv @ (J.T @ (J * (sigma2 * s * s)[:, None])) @ Ainv
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    lam, V = np.linalg.eigh(fim)
    return Identifiability(names=list(names), sigma=math.sqrt(sigma2), fim=fim, cov=cov, se=se,
                           corr=corr, eigenvalues=lam, eigenvectors=V, n_obs=m)


