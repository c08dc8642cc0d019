"""The fitting cost: RMSE_rel of docs/model.md Eqn 14, and the same as a residual vector.

    RMSE_rel = (100 / F_max) · sqrt( (1/N) Σ_i (1/T_i) ∫₀^{T_i} (F_model,i − F_meas,i)² dt )   (14)

The time integral is the trapezoidal rule on the trial's samples, so each trial contributes
``Σ_k w_ik e_ik²`` with trapezoid weights ``w_ik`` that sum to 1 over the trial
(:func:`trapezoid_weights`). Written as a residual vector

    r_ik = (100 / F_max) · sqrt(w_ik / N) · (F_model,ik − F_meas,ik)

the cost is ``‖r‖² = RMSE_rel²`` exactly, so ``½‖r‖²`` is a least-squares objective with
gradient ``Jᵀr`` and Gauss–Newton Hessian ``JᵀJ`` (``J = ∂r/∂θ``) for any solver. Every trial
weighs the same whatever its duration or sampling rate (the ``1/T_i`` of Eqn 14).

``F_max`` here is a fixed normalisation: in the dynamic fit (docs/model.md §8 step 2) it is the
animal's static estimate, which the dynamic parameters do not change.
"""
from __future__ import annotations

import hashlib
from typing import Sequence

import numpy as np


def trapezoid_weights(t) -> np.ndarray:
    """Weights ``w`` with ``Σ_k w_k y_k = (1/T) ∫ y dt`` by the trapezoidal rule (Σ w = 1).

    Parameters
    ----------
    t : sample times [s], strictly increasing, at least 2.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"trapezoid weights need a 1-D array of at least 2 times, got shape {t.shape}")
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise ValueError("trapezoid weights: times are not strictly increasing")
    w = np.zeros_like(t)
    w[:-1] += 0.5 * dt
    w[1:] += 0.5 * dt
    return w / (t[-1] - t[0])


def trial_mse(t, f_model, f_meas) -> float:
    """``(1/T) ∫ (F_model − F_meas)² dt`` of one trial [N²] (the summand of Eqn 14)."""
    e = np.asarray(f_model, dtype=float) - np.asarray(f_meas, dtype=float)
    return float(trapezoid_weights(t) @ (e * e))


def rmse_rel(times: Sequence, models: Sequence, measured: Sequence, F_max: float) -> float:
    """RMSE_rel over N trials in % of ``F_max`` (docs/model.md Eqn 14).

    Parameters
    ----------
    times, models, measured : per trial, the sample times [s], model and measured force [N].
    F_max : the normalising maximal isometric force [N].
    """
    if not (len(times) == len(models) == len(measured)) or not times:
        raise ValueError("rmse_rel: need the same, non-zero number of times, models and measurements")
    mse = np.mean([trial_mse(t, fm, fd) for t, fm, fd in zip(times, models, measured)])
    return float(100.0 / F_max * np.sqrt(mse))


class _StackedResidual:
    """A residual vector made of per-trial blocks: subclasses give ``sizes`` (rows per
    trial), ``trial_residual(i, F)`` and ``trial_jacobian(i, dF)``; the stacking is here."""

    sizes: list

    @property
    def size(self) -> int:
        return int(sum(self.sizes))

    def residual(self, models: Sequence) -> np.ndarray:
        return np.concatenate([self.trial_residual(i, m) for i, m in enumerate(models)])

    def jacobian(self, dforces: Sequence) -> np.ndarray:
        return np.vstack([self.trial_jacobian(i, d) for i, d in enumerate(dforces)])

    def rmse(self, models: Sequence) -> float:
        """``‖residual(models)‖`` (in the unit of the subclass: see its docstring)."""
        r = self.residual(models)
        return float(np.sqrt(r @ r))


class Eqn14Residual(_StackedResidual):
    """Eqn 14 as a residual vector over a fixed set of trials.

    Parameters
    ----------
    times : per trial, the sample times [s].
    measured : per trial, the measured force [N] on those samples.
    F_max : the normalising force [N].

    ``r = residual(models)`` stacks the trials in order; ``jacobian(dF)`` stacks
    ``∂r/∂θ`` from each trial's force sensitivities (n_samples × n_θ). Then
    ``‖r‖ = rmse(models)`` = RMSE_rel in %.
    """

    def __init__(self, times: Sequence, measured: Sequence, F_max: float):
        if len(times) != len(measured) or not times:
            raise ValueError("Eqn14Residual: need the same, non-zero number of times and measurements")
        if not F_max > 0:
            raise ValueError(f"Eqn14Residual: F_max = {F_max!r} N must be > 0")
        self.F_max = float(F_max)
        self.n_trials = len(times)
        self.measured = [np.asarray(y, dtype=float) for y in measured]
        scale = 100.0 / self.F_max / np.sqrt(self.n_trials)
        self.sqrt_w = [scale * np.sqrt(trapezoid_weights(t)) for t in times]
        for i, (sw, y) in enumerate(zip(self.sqrt_w, self.measured)):
            if sw.shape != y.shape:
                raise ValueError(f"Eqn14Residual: trial {i}: {y.size} measured samples for "
                                 f"{sw.size} times")
        self.sizes = [y.size for y in self.measured]

    def trial_residual(self, i: int, model) -> np.ndarray:
        return self.sqrt_w[i] * (np.asarray(model, dtype=float) - self.measured[i])

    def trial_jacobian(self, i: int, dforce) -> np.ndarray:
        return self.sqrt_w[i][:, None] * np.asarray(dforce, dtype=float)

    def row_scale(self) -> np.ndarray:
        """``r = row_scale · (F_model − F_meas)`` row by row (for the noise estimate)."""
        return np.concatenate(self.sqrt_w)

    def digest(self) -> str:
        h = hashlib.sha1(np.float64(self.F_max).tobytes())
        for sw, y in zip(self.sqrt_w, self.measured):
            h.update(sw.tobytes())
            h.update(y.tobytes())
        return h.hexdigest()

    def per_trial_rmse(self, models: Sequence) -> list[float]:
        """Each trial's own RMSE_rel [%] (Eqn 14 with N = 1)."""
        s = np.sqrt(self.n_trials)
        return [float(s * np.linalg.norm(self.trial_residual(i, m))) for i, m in enumerate(models)]


class WindowResidual(_StackedResidual):
    """Mean forces over time windows (the static force–length data, docs/model.md §8 step 1).

    For the force–length trials the data are one passive force (the mean before the
    first pulse) and one active force (the mean over the end of the tetanus) per trial.
    Each window mean is a trapezoidal average of the samples inside it, of the model
    and of the measurement alike, and

        r_j = (100 / F_ref) · (mean_model,j − mean_meas,j) / sqrt(M)

    over all M windows, so ``‖r‖`` is the RMS difference in % of ``F_ref``. ``F_ref`` is a
    fixed normalisation (the fit's F_max is a free parameter; dividing by it would reward
    a large F_max); report the RMSE in % of the fitted F_max by rescaling.

    Parameters
    ----------
    times : per trial, the sample times [s].
    measured : per trial, the measured force [N].
    windows : per trial, a list of (t0, t1) windows [s] (each holding ≥ 2 samples).
    F_ref : normalising force [N].
    labels : per trial, a label for each window (e.g. "passive", "active").
    """

    def __init__(self, times: Sequence, measured: Sequence, windows: Sequence, F_ref: float,
                 labels: Sequence | None = None):
        if not (len(times) == len(measured) == len(windows)) or not times:
            raise ValueError("WindowResidual: need the same, non-zero number of times, "
                             "measurements and window lists")
        if not F_ref > 0:
            raise ValueError(f"WindowResidual: F_ref = {F_ref!r} N must be > 0")
        self.F_ref = float(F_ref)
        self.n_trials = len(times)
        self.labels = [list(lb) for lb in labels] if labels is not None else \
            [[f"window {j}" for j in range(len(w))] for w in windows]
        self.ops: list[np.ndarray] = []
        for i, (t, ws) in enumerate(zip(times, windows)):
            t = np.asarray(t, dtype=float)
            rows = []
            for t0, t1 in ws:
                m = (t >= t0 - 1e-12) & (t <= t1 + 1e-12)
                if m.sum() < 2:
                    raise ValueError(f"WindowResidual: trial {i}: window [{t0:g}, {t1:g}] s holds "
                                     f"fewer than 2 samples")
                a = np.zeros_like(t)
                a[m] = trapezoid_weights(t[m])
                rows.append(a)
            self.ops.append(np.array(rows).reshape(len(ws), t.size))
        self.n_windows = sum(len(w) for w in windows)
        self.scale = 100.0 / self.F_ref / np.sqrt(self.n_windows)
        self.targets = [A @ np.asarray(y, dtype=float) for A, y in zip(self.ops, measured)]
        self.sizes = [len(w) for w in windows]

    def means(self, i: int, force) -> np.ndarray:
        """The window means of a force trace of trial ``i`` [N]."""
        return self.ops[i] @ np.asarray(force, dtype=float)

    def trial_residual(self, i: int, model) -> np.ndarray:
        return self.scale * (self.means(i, model) - self.targets[i])

    def trial_jacobian(self, i: int, dforce) -> np.ndarray:
        return self.scale * (self.ops[i] @ np.asarray(dforce, dtype=float))

    def row_scale(self) -> np.ndarray:
        """Per row, the factor by which iid sample noise of SD σ becomes the row's noise σ·s."""
        return np.concatenate([self.scale * np.sqrt((A * A).sum(axis=1)) for A in self.ops])

    def digest(self) -> str:
        h = hashlib.sha1(np.float64(self.F_ref).tobytes())
        for A, y in zip(self.ops, self.targets):
            h.update(A.tobytes())
            h.update(y.tobytes())
        return h.hexdigest()


class JointResidual(_StackedResidual):
    """The dynamic trials' Eqn 14 and the static window means as one residual vector (the
    joint fit of every parameter, :mod:`problems.joint`).

    The dynamic rows are :class:`Eqn14Residual`'s unchanged. Each static row is scaled so
    that its noise equals that of an average dynamic row: with iid sample noise of SD σ, a
    dynamic row has noise ``σ · s_k`` and a window-mean row ``σ · s_j`` (``row_scale``), so
    the window row is multiplied by ``α_j = s̄ / s_j`` with ``s̄ = sqrt(mean s_k²)``. A window
    of n samples then weighs as its n samples would in Eqn 14 (its mean's variance is σ²/n),
    which is the least-squares weighting that uses each datum by its precision.

    Trials are ordered dynamic first, then static. ``‖r‖`` is close to RMSE_rel (the static
    rows are a few dozen against tens of thousands); :meth:`part_rmse` gives the two parts
    in their own units.

    Parameters
    ----------
    dynamic : Eqn14Residual of the sinusoid and force–frequency trials.
    static : WindowResidual of the force–length trials.
    """

    def __init__(self, dynamic: Eqn14Residual, static: WindowResidual):
        self.dynamic, self.static = dynamic, static
        self.n_dyn = dynamic.n_trials
        self.n_trials = dynamic.n_trials + static.n_trials
        s_dyn = dynamic.row_scale()
        self.s_bar = float(np.sqrt(np.mean(s_dyn * s_dyn)))
        # per static trial, its rows' factors
        self.alpha = np.split(self.s_bar / static.row_scale(), np.cumsum(static.sizes)[:-1])
        self.sizes = list(dynamic.sizes) + list(static.sizes)

    def trial_residual(self, i: int, model) -> np.ndarray:
        if i < self.n_dyn:
            return self.dynamic.trial_residual(i, model)
        j = i - self.n_dyn
        return self.alpha[j] * self.static.trial_residual(j, model)

    def trial_jacobian(self, i: int, dforce) -> np.ndarray:
        if i < self.n_dyn:
            return self.dynamic.trial_jacobian(i, dforce)
        j = i - self.n_dyn
        return self.alpha[j][:, None] * self.static.trial_jacobian(j, dforce)

    def part_rmse(self, models: Sequence) -> dict:
        """``dynamic``: RMSE_rel [% of dynamic.F_max] (Eqn 14); ``static``: RMS window-mean
        difference [% of static.F_ref]."""
        return dict(dynamic=self.dynamic.rmse(models[:self.n_dyn]),
                    static=self.static.rmse(models[self.n_dyn:]))

    def row_scale(self) -> np.ndarray:
        """Per row the noise factor (σ · row_scale): the dynamic rows' own, and s̄ for every
        static row (that is what α makes of them)."""
        return np.concatenate([self.dynamic.row_scale(), np.full(self.static.size, self.s_bar)])

    def digest(self) -> str:
        h = hashlib.sha1(b"joint")
        h.update(self.dynamic.digest().encode())
        h.update(self.static.digest().encode())
        return h.hexdigest()
