"""The linear metabolic model and its fit for c1, c2, c3 (docs/model.md §7).

The predicted mean metabolic power of a trial is linear in the costs:

    P̄_pred = r_F · (c1 J̄1 + c2 J̄2) + c3 γ̄        (J̄1 = J̄2 = 0 after blebbistatin)

:func:`fit_energetics` solves for ``c = (c1, c2, c3) ≥ 0`` in the least-squares sense,
either as the article did (``method="sequential"``: c3 from the blebbistatin trials alone,
then c1, c2 from the others with c3 γ̄ subtracted) or all three at once (``"joint"``), and
reports the unconstrained (Moore–Penrose) solution beside the constrained one.

Units: powers in W kg⁻¹, fluxes in s⁻¹, c1 and c2 in J kg⁻¹ per unit normalised flux, c3
in W kg⁻¹.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from scipy.optimize import lsq_linear

from ..errors import UserError
from ..parameters import Parameters
from .cycles import CycleFeatures

COSTS = ("c1", "c2", "c3")
METHODS = ("sequential", "joint")


# -- the linear model -----------------------------------------------------------------------
def _as_costs(c) -> np.ndarray:
    if isinstance(c, Mapping):
        c = [c[k] for k in COSTS]
    elif isinstance(c, Parameters):
        c = [getattr(c, k) for k in COSTS]
    c = np.asarray(c, dtype=float).ravel()
    if c.size != 3:
        raise ValueError(f"costs must be (c1, c2, c3), got {c.size} values")
    return c


def design_matrix(features, r_F, bleb=None) -> np.ndarray:
    """Rows ``[r_F J̄1, r_F J̄2, γ̄]`` (``[0, 0, γ̄]`` after blebbistatin): P̄_pred = A c.

    ``features`` is a sequence of :class:`CycleFeatures` or an (n, 3) array of
    ``(J̄1, J̄2, γ̄)``; ``bleb`` defaults to the features' own flags.
    """
    F, b, _ = _feature_array(features, bleb)
    r = np.asarray(r_F, dtype=float).ravel()
    if r.size != F.shape[0]:
        raise ValueError(f"r_F has {r.size} values for {F.shape[0]} trials")
    A = F.copy()
    A[:, :2] *= np.where(b, 0.0, r)[:, None]   # no cross-bridge cycling after blebbistatin
    return A


def predict_power(c, features, r_F, bleb=None) -> np.ndarray:
    """Predicted mean metabolic power of each trial [W kg⁻¹] (docs/model.md §7):

        P̄_pred = r_F · (c1 J̄1 + c2 J̄2) + c3 γ̄,   J̄1 = J̄2 = 0 after blebbistatin.

    ``c`` is (c1, c2, c3), a mapping with those keys, or a :class:`Parameters`.
    """
    return design_matrix(features, r_F, bleb) @ _as_costs(c)


def _feature_array(features, bleb, names=None, animal=None):
    """(n × 3 array of J̄1, J̄2, γ̄; blebbistatin flags; trial names)."""
    if len(features) and isinstance(features[0], CycleFeatures):
        F = np.array([[f.j1, f.j2, f.gamma] for f in features], dtype=float)
        own = np.array([f.blebbistatin for f in features], dtype=bool)
        names = [f.trial for f in features]
        if bleb is None:
            b = own
        else:
            b = np.asarray(bleb, dtype=bool).ravel()
            if b.size != own.size:
                raise UserError(f"{_where(animal)}: {b.size} blebbistatin flags for "
                                f"{own.size} trials")
            if np.any(own & ~b):
                i = int(np.argmax(own & ~b))
                raise UserError(f"{_where(animal, names[i])}: features are of a blebbistatin "
                                f"trial but bleb says otherwise")
    else:
        F = np.asarray(features, dtype=float)
        if F.ndim != 2 or F.shape[1] != 3:
            raise UserError(f"{_where(animal)}: features must be CycleFeatures or an (n, 3) "
                            f"array of (J1, J2, gamma), got shape {F.shape}")
        if bleb is None:
            raise UserError(f"{_where(animal)}: blebbistatin flags are required when the "
                            f"features are an array")
        b = np.asarray(bleb, dtype=bool).ravel()
        if b.size != F.shape[0]:
            raise UserError(f"{_where(animal)}: {b.size} blebbistatin flags for "
                            f"{F.shape[0]} trials")
        names = list(names) if names is not None else [f"#{i}" for i in range(F.shape[0])]
    return F, b, names


# -- the fit ----------------------------------------------------------------------------------
@dataclass
class EnergeticsFit:
    """Result of :func:`fit_energetics` (docs/model.md §7, §8 step 3).

    Attributes
    ----------
    c : the constrained (c ≥ 0) costs {c1, c2, c3}.
    se : their standard errors (see :func:`fit_energetics`, Notes).
    at_bound : which costs sit at their bound 0.
    c_unconstrained, se_unconstrained : the Moore–Penrose solution and its standard errors.
    method : "sequential" (the article's) or "joint".
    sigma : residual standard deviations used for the standard errors [W kg⁻¹], per stage
        ("bleb", "pre" for sequential; "all" for joint); ``noise_sd`` when it was given.
    dof : residual degrees of freedom, per stage.
    trials, blebbistatin, r_F, measured, predicted, p_cb, p_act : per trial (W kg⁻¹);
        p_cb = r_F (c1 J̄1 + c2 J̄2), p_act = c3 γ̄, predicted = p_cb + p_act.
    activation_fraction : p_act / predicted per trial.
    efficiency : mechanical efficiency of the first cycle, work / metabolic energy, per
        trial (None after blebbistatin or without a mass).
    rmse_pct, rmse_w_per_kg : RMS of (pred − meas)/meas [%] and of pred − meas [W kg⁻¹] over
        the pre-blebbistatin trials (the article's Table 5).
    rmse_bleb_pct, rmse_bleb_w_per_kg : the same over the blebbistatin trials.
    """

    animal: Any
    method: str
    c: dict
    se: dict
    at_bound: dict
    c_unconstrained: dict
    se_unconstrained: dict
    sigma: dict
    dof: dict
    trials: list
    blebbistatin: np.ndarray
    r_F: np.ndarray
    measured: np.ndarray
    predicted: np.ndarray
    p_cb: np.ndarray
    p_act: np.ndarray
    activation_fraction: np.ndarray
    efficiency: list
    rmse_pct: float
    rmse_w_per_kg: float
    rmse_bleb_pct: float
    rmse_bleb_w_per_kg: float
    noise_sd: float | None = None

    def per_trial(self) -> list[dict]:
        """One dict per trial: name, blebbistatin, r_F, measured, predicted, p_cb, p_act,
        activation_fraction, efficiency (plain floats; NaN as None)."""
        rows = []
        for i, name in enumerate(self.trials):
            rows.append(dict(
                name=name, blebbistatin=bool(self.blebbistatin[i]),
                r_F=_num(self.r_F[i]), measured=_num(self.measured[i]),
                predicted=_num(self.predicted[i]), p_cb=_num(self.p_cb[i]),
                p_act=_num(self.p_act[i]),
                activation_fraction=_num(self.activation_fraction[i]),
                efficiency=_num(self.efficiency[i])))
        return rows


def _num(v):
    """A JSON-safe float (NaN, inf and None as None)."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _where(animal, name=None) -> str:
    a = f"animal {animal}" if animal is not None else "energetics"
    return f"{a}, trial {name!r}" if name is not None else a


def _nnls(A: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """min ||A c − y||² s.t. c ≥ 0 (bounded-variable least squares): (c, at_bound)."""
    if A.shape[1] == 0:
        return np.zeros(0), np.zeros(0, dtype=bool)
    # columns differ by orders of magnitude (J̄ ~ 10 s⁻¹, γ̄ ~ 0.1): scale them to unit norm
    s = np.linalg.norm(A, axis=0)
    s[s == 0] = 1.0
    res = lsq_linear(A / s, y, bounds=(0.0, np.inf), method="bvls", tol=1e-14)
    c = np.maximum(res.x / s, 0.0)
    return c, res.active_mask != 0


def _inv_gram(A: np.ndarray) -> np.ndarray:
    """(AᵀA)⁻¹, NaN where A is rank deficient (the parameters are not identifiable)."""
    k = A.shape[1]
    if k == 0:
        return np.zeros((0, 0))
    if np.linalg.matrix_rank(A) < k:
        return np.full((k, k), np.nan)
    return np.linalg.inv(A.T @ A)


def _sigma(rss: float, n: int, k: int, noise_sd: float | None) -> tuple[float, int]:
    dof = n - k
    if noise_sd is not None:
        return float(noise_sd), dof
    return (math.sqrt(rss / dof) if dof > 0 else math.nan), dof


def _stage_cov(A: np.ndarray, free: np.ndarray, sigma: float, extra: np.ndarray | None = None,
               var_extra: float = 0.0) -> np.ndarray:
    """Covariance of a least-squares estimate ĉ = (A_FᵀA_F)⁻¹A_Fᵀ(y − e·c_e) on the free set.

    sigma²(A_FᵀA_F)⁻¹ from the stage's own noise, plus b bᵀ Var(c_e) with
    b = −(A_FᵀA_F)⁻¹A_Fᵀ e for an estimate c_e subtracted from the data beforehand.
    Parameters at their bound are held at 0 in the free-set covariance; their own entries
    are from the full (all-free) covariance — see :func:`fit_energetics`, Notes.
    """
    k = A.shape[1]
    cov = np.full((k, k), np.nan)
    for sel in (np.ones(k, dtype=bool), free):
        Af = A[:, sel]
        G = _inv_gram(Af)
        C = sigma ** 2 * G
        if extra is not None:
            b = -G @ Af.T @ extra
            C = C + np.outer(b, b) * var_extra
        idx = np.flatnonzero(sel)
        cov[np.ix_(idx, idx)] = C
    return cov


def fit_energetics(features, measured, r_F, bleb=None, *, method: str = "sequential",
                   animal=None, noise_sd: float | None = None, names=None) -> EnergeticsFit:
    """Fit c1, c2, c3 ≥ 0 to the measured mean metabolic powers (docs/model.md §7, §8 step 3).

    Parameters
    ----------
    features : sequence of :class:`CycleFeatures` (one per metabolic trial), or an (n, 3)
        array of (J̄1, J̄2, γ̄) with ``bleb`` and ``names`` given.
    measured : measured mean metabolic power of each trial [W kg⁻¹] (resting subtracted).
    r_F : force-decline ratio of each trial (mean force over the trial / over the first
        cycle); ignored (may be NaN) after blebbistatin.
    bleb : blebbistatin flag of each trial (default: the features' own).
    method : "sequential" — the article's: c3 from the blebbistatin trials alone, then
        c1, c2 from the others with c3 γ̄ subtracted; "joint" — all three from all trials.
    animal : the animal's id, for messages.
    noise_sd : known standard deviation of the measured powers [W kg⁻¹]; default: estimate
        it from the residuals of each stage.

    Returns
    -------
    EnergeticsFit

    Notes
    -----
    Each stage is min ||A c − y||² subject to c ≥ 0 (``scipy.optimize.lsq_linear``, BVLS:
    an active-set method, exact for these few unknowns); the unconstrained solution is the
    Moore–Penrose one, ``pinv(A) y``, as in the article.

    Standard errors are those of the linear least-squares estimator with the free set
    fixed: Cov = σ² (A_FᵀA_F)⁻¹ over the free (not-at-bound) costs F, σ² the residual
    variance RSS / (n − |F|) of the stage (or ``noise_sd``²). In the sequential fit the
    c1, c2 covariance also carries the uncertainty of the subtracted c3 γ̄:
    + b bᵀ Var(c3), b = −(A_FᵀA_F)⁻¹A_Fᵀ γ̄ (the stages use disjoint trials, so their noise
    is independent). A cost **at its bound 0** is not a least-squares estimate (its
    sampling distribution is censored at 0); it is reported with ``at_bound`` set and, as
    its standard error, the one it would have if it were free (from the full covariance
    of the stage): how far above 0 the data cannot rule it out. SEs are NaN when there
    are no residual degrees of freedom (and no ``noise_sd``) or the costs are not
    identifiable (rank-deficient A).
    """
    if method not in METHODS:
        raise ValueError(f"method {method!r}: expected one of {', '.join(METHODS)}")
    F, b, names = _feature_array(features, bleb, names, animal)
    n = F.shape[0]
    meas = np.asarray(measured, dtype=float).ravel()
    r = np.asarray([np.nan if v is None else v for v in np.atleast_1d(r_F)], dtype=float).ravel()
    where = _where(animal)
    if meas.size != n or r.size != n:
        raise UserError(f"{where}: {n} trials but {meas.size} measured powers and {r.size} r_F values")
    if noise_sd is not None and not (math.isfinite(noise_sd) and noise_sd > 0):
        raise UserError(f"{where}: noise_sd {noise_sd!r} W/kg must be finite and > 0")
    for i in range(n):
        w = _where(animal, names[i])
        if not np.all(np.isfinite(F[i])):
            raise UserError(f"{w}: non-finite cycle features (J1, J2, gamma) = {tuple(F[i])}")
        if np.any(F[i] < 0):
            raise UserError(f"{w}: negative cycle features (J1, J2, gamma) = {tuple(F[i])}")
        if not math.isfinite(meas[i]):
            raise UserError(f"{w}: metabolic trial without measured power (got {meas[i]!r} W/kg)")
        if not b[i]:
            if not (math.isfinite(r[i]) and r[i] > 0):
                raise UserError(f"{w}: force-decline ratio r_F = {r[i]!r} must be finite and > 0")
            if meas[i] <= 0:
                raise UserError(f"{w}: measured metabolic power {meas[i]:.4g} W/kg must be > 0 "
                                f"(resting metabolism already subtracted?)")
    if not np.any(b):
        raise UserError(f"{where}: no blebbistatin trials: c3 cannot be separated from c1, c2")
    if np.sum(~b) < 2:
        raise UserError(f"{where}: {int(np.sum(~b))} pre-blebbistatin trial(s): at least 2 are "
                        f"needed to determine c1 and c2")

    A = design_matrix(F, np.where(b, 0.0, r), b)
    sig, dof = {}, {}
    if method == "sequential":
        g_b, y_b = A[b, 2:3], meas[b]
        c3, bound3 = _nnls(g_b, y_b)
        c3u = np.linalg.pinv(g_b) @ y_b
        A12, g_p, y_p = A[~b, :2], A[~b, 2], meas[~b]
        c12, bound12 = _nnls(A12, y_p - c3[0] * g_p)
        c12u = np.linalg.pinv(A12) @ (y_p - c3u[0] * g_p)
        c = np.concatenate([c12, c3])
        cu = np.concatenate([c12u, c3u])
        at_bound = np.concatenate([bound12, bound3])
        # stage 1: c3 alone
        s1, dof["bleb"] = _sigma(float(np.sum((y_b - g_b @ c3) ** 2)), b.sum(),
                                 int(not bound3[0]), noise_sd)
        s1u, _ = _sigma(float(np.sum((y_b - g_b @ c3u) ** 2)), b.sum(), 1, noise_sd)
        var3 = _stage_cov(g_b, ~bound3, s1)[0, 0]
        var3u = _stage_cov(g_b, np.ones(1, bool), s1u)[0, 0]
        # stage 2: c1, c2 with c3 γ̄ subtracted
        s2, dof["pre"] = _sigma(float(np.sum((y_p - A12 @ c12 - c3[0] * g_p) ** 2)), (~b).sum(),
                                int(np.sum(~bound12)), noise_sd)
        s2u, _ = _sigma(float(np.sum((y_p - A12 @ c12u - c3u[0] * g_p) ** 2)), (~b).sum(), 2,
                        noise_sd)
        cov12 = _stage_cov(A12, ~bound12, s2, g_p, var3)
        cov12u = _stage_cov(A12, np.ones(2, bool), s2u, g_p, var3u)
        se = np.sqrt(np.concatenate([np.diag(cov12), [var3]]))
        seu = np.sqrt(np.concatenate([np.diag(cov12u), [var3u]]))
        sig = {"bleb": s1, "pre": s2}
    else:
        c, at_bound = _nnls(A, meas)
        cu = np.linalg.pinv(A) @ meas
        s, dof["all"] = _sigma(float(np.sum((meas - A @ c) ** 2)), n, int(np.sum(~at_bound)),
                               noise_sd)
        su, _ = _sigma(float(np.sum((meas - A @ cu) ** 2)), n, 3, noise_sd)
        se = np.sqrt(np.diag(_stage_cov(A, ~at_bound, s)))
        seu = np.sqrt(np.diag(_stage_cov(A, np.ones(3, bool), su)))
        sig = {"all": s}

    p_cb = A[:, :2] @ c[:2]
    p_act = A[:, 2] * c[2]
    pred = p_cb + p_act
    with np.errstate(divide="ignore", invalid="ignore"):
        act_frac = np.where(pred != 0, p_act / pred, np.nan)
    eff = []
    for i in range(n):
        f = features[i] if isinstance(features[i], CycleFeatures) else None
        if b[i] or f is None or not f.mass:
            eff.append(None)
            continue
        # first cycle: its own work over its own metabolic energy (no r_F: both are of
        # the simulated cycle)
        e_met = (c[0] * F[i, 0] + c[1] * F[i, 1] + c[2] * F[i, 2]) * f.period
        eff.append(f.work_per_kg / e_met if e_met > 0 else None)

    def rms(mask, rel):
        if not np.any(mask):
            return math.nan
        d = pred[mask] - meas[mask]
        if rel:
            if np.any(meas[mask] <= 0):
                return math.nan
            d = 100.0 * d / meas[mask]
        return float(np.sqrt(np.mean(d ** 2)))

    as_dict = lambda v: {k: float(x) for k, x in zip(COSTS, v)}  # noqa: E731
    return EnergeticsFit(
        animal=animal, method=method, c=as_dict(c), se=as_dict(se),
        at_bound={k: bool(x) for k, x in zip(COSTS, at_bound)},
        c_unconstrained=as_dict(cu), se_unconstrained=as_dict(seu), sigma=sig, dof=dof,
        trials=list(names), blebbistatin=b, r_F=r, measured=meas, predicted=pred,
        p_cb=p_cb, p_act=p_act, activation_fraction=act_frac, efficiency=eff,
        rmse_pct=rms(~b, True), rmse_w_per_kg=rms(~b, False),
        rmse_bleb_pct=rms(b, True), rmse_bleb_w_per_kg=rms(b, False), noise_sd=noise_sd)
