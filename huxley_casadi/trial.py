"""A trial: the inputs and measurements of one recording, checked at the boundary.

A :class:`Trial` holds the samples as recorded, in SI units: ``t`` [s], ``l_mtc`` [m],
``pulse_times`` [s] and optionally the measured ``force`` [N]. It also builds what the
integrators need: the stimulus (blocks of width ``pulse_width``, docs/model.md §1) and a smooth
interpolation of ``l_mtc`` with a consistent velocity (a cubic spline).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Mapping

import numpy as np
from scipy import interpolate

#: the trial kinds: the protocol's (docs/experiment.md), ``ramp`` (an isovelocity ramp
#: during a tetanus, :func:`huxley_casadi.protocol.ramp_trial`, docs/design.md §1) and
#: ``unknown`` (no fit uses it)
KINDS = ("force_length", "force_frequency", "sinusoid", "metabolic", "ramp", "unknown")
#: the kinds the dynamic fit uses (docs/model.md §8 step 2: the trials with a time course
#: of the force that the dynamic parameters shape; a ramp's shortening at constant speed
#: is what the detachment rate g2 acts on, docs/design.md §5)
DYNAMIC_KINDS = ("force_frequency", "sinusoid", "ramp")

#: l_MTC outside this range cannot be SI metres (mm passed as m, or a unit slip)
L_MIN, L_MAX = 1e-4, 1.0


#: a GCV smoothing spline whose residual exceeds this many noise levels has flattened the
#: movement (measured on a 0.25-mm, 4-Hz sinusoid: 625 noise levels, where the GCV fits of
#: its other trials stay within 2.3)
OVERSMOOTHED = 10.0

#: a signal is quantisation-limited when the noise in its second differences is at most
#: this many times the quantisation noise q/√12 (the virtual laboratory's 12-bit lengths:
#: 0.82–1.08; white noise of one quantisation step on top: 3.6)
QUANTISED = 2.0


def _noise_parts(y: np.ndarray) -> tuple[float, float]:
    """(q/√12, std(Δ²y)/√6): the quantisation noise (q the smallest step between the values
    taken) and the white noise seen in the second differences (at 2 kHz a movement's own
    second differences are far below either). Both 0 for a constant signal."""
    y = np.asarray(y, dtype=float)
    gaps = np.diff(np.unique(y))
    q = float(gaps.min()) if gaps.size else 0.0
    white = float(np.std(np.diff(y, 2)) / np.sqrt(6.0)) if y.size > 2 else 0.0
    return q / np.sqrt(12.0), white


def noise_level(y: np.ndarray) -> float:
    """The noise of a sampled, possibly quantised signal [its units]: the larger of the
    quantisation noise q/√12 and the white noise seen in the second differences
    (:func:`_noise_parts`). 0 for a constant signal."""
    return max(_noise_parts(y))


def smoothing_spline(t: np.ndarray, y: np.ndarray) -> tuple[interpolate.PPoly, str]:
    """A C² smoothing spline through the samples (a piecewise polynomial, knots at ``t``)
    and how its λ was chosen.

    The spline is fitted to the deviation from the mean: on the raw lengths (≈ 8 mm
    carrying a 0.25-mm movement) generalised cross-validation flattens the movement.

    * **Quantisation-limited signals** (a motor's recorded position; :data:`QUANTISED`):
      λ is the one whose residual RMS equals the quantisation noise q/√12, which is known
      exactly (the discrepancy principle; the residual grows with λ, so ``brentq`` finds
      it). GCV is not used there, because its choice on quantised lengths depends on the
      machine. The 0.25-mm, 4-Hz eccentric sinusoid of virtual animal 7 shows it: on one
      machine GCV chose a λ that all but flattened the movement (0.32 mm off, the velocity
      off by its whole amplitude, the truth parameters' force 5.5 % F_max RMS off the data
      instead of 0.3 %), on another it kept the movement but ended 7.4 µm (3 % of the
      amplitude) off. The discrepancy spline is
      2.5 µm off.
    * **Other signals** (white noise above the quantisation): λ by GCV
      (``scipy.interpolate.make_smoothing_spline``). Where the GCV residual exceeds
      :data:`OVERSMOOTHED` noise levels (:func:`noise_level`), λ is instead chosen by the
      discrepancy principle, as above. Known limitation: at the end of a trial that ends
      in fast movement, GCV's spline can be off by a few µm (7 µm for the 4-Hz sinusoid
      above, at white noise of 0.3–3 µm; the discrepancy spline 1–4 µm up to 1 µm noise).
      The noise level of white noise comes from the second differences, which a sharp
      corner in the movement inflates. GCV does not depend on that estimate, so it stays
      the choice there.

    A signal whose near-straight-line fit is already within the noise keeps GCV: there is
    nothing to bracket."""
    from scipy.optimize import brentq      # (lazily: SciPy is slow to import)

    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    mu = float(np.mean(y))
    d = y - mu

    def fit(lam=None):
        return interpolate.make_smoothing_spline(t, d, lam=lam)

    def rms(spl):
        return float(np.sqrt(np.mean((spl(t) - d) ** 2)))

    quant, white = _noise_parts(y)
    quantised = quant > 0 and white <= QUANTISED * quant
    sigma = quant if quantised else max(quant, white)
    lo, hi = -30.0, 10.0        # log10 λ: near interpolation (residual ≈ 0) … near a line
    gcv = None if quantised else fit()     # (not fitted where it is not used)
    if (sigma > 0 and (quantised or rms(gcv) > OVERSMOOTHED * sigma)
            and rms(fit(10.0 ** hi)) > sigma):   # (else a noise-sized signal: GCV stays)
        e = brentq(lambda e: rms(fit(10.0 ** e)) - sigma, lo, hi, xtol=1e-3)
        spl, how = fit(10.0 ** e), f"discrepancy λ={10.0 ** e:.3g}"
    else:
        spl, how = (fit() if gcv is None else gcv), "gcv"
    pp = interpolate.PPoly.from_spline(spl)
    pp.c[-1] += mu
    return pp, how


def _fail(name: str, msg: str):
    raise ValueError(f"trial {name!r}: {msg}")


@dataclass(frozen=True, eq=False)
class Trial:
    """One recording (SI units). Invalid input raises one ``ValueError`` naming the trial.

    Parameters
    ----------
    t : sample times [s], strictly increasing.
    l_mtc : MTC length at the sample times [m].
    pulse_times : start times of the stimulus pulses [s], within the trial.
    force : measured force at the sample times [N] (optional).
    name : the trial's name, used in every message.
    kind : one of :data:`KINDS`.
    meta : condition attributes (amplitude, frequency, phase, …), free form.
    blebbistatin : cross-bridges cannot cycle (docs/model.md §7): no cross-bridge force and
        J1 = J2 = 0, while activation follows the stimulus as before.
    smooth_length : interpolate ``l_mtc`` with a smoothing spline (GCV) instead of an
        interpolating one. Use it for measured, quantised lengths: an interpolating spline
        through 12-bit steps has a jagged velocity, and Huxley forces follow the velocity.
    """

    t: np.ndarray
    l_mtc: np.ndarray
    pulse_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    force: np.ndarray | None = None
    name: str = "trial"
    kind: str = "unknown"
    meta: Mapping[str, Any] = field(default_factory=dict)
    blebbistatin: bool = False
    smooth_length: bool = False

    def __post_init__(self):
        name = self.name
        t = np.asarray(self.t, dtype=float)
        l = np.asarray(self.l_mtc, dtype=float)
        pt = np.atleast_1d(np.asarray(self.pulse_times, dtype=float))
        if t.ndim != 1 or t.size < 4:
            _fail(name, f"t must be a 1-D array of at least 4 samples, got shape {t.shape}")
        if l.shape != t.shape:
            _fail(name, f"l_mtc has {l.size} samples but t has {t.size} (mismatched array lengths)")
        if not np.all(np.isfinite(t)):
            _fail(name, "t contains NaN or inf")
        if np.any(np.diff(t) <= 0):
            i = int(np.argmax(np.diff(t) <= 0))
            _fail(name, f"t is not strictly increasing (sample {i + 1}: {t[i + 1]!r} after {t[i]!r})")
        if not np.all(np.isfinite(l)):
            i = int(np.argmax(~np.isfinite(l)))
            _fail(name, f"l_mtc contains NaN or inf (sample {i})")
        if l.min() < L_MIN or l.max() > L_MAX:
            _fail(name, f"l_mtc spans [{l.min():.4g}, {l.max():.4g}] m: not plausible SI metres "
                        f"(expected within [{L_MIN}, {L_MAX}] m; mm passed as m?)")
        if pt.ndim != 1 or not np.all(np.isfinite(pt)):
            _fail(name, "pulse_times must be a 1-D array of finite times")
        if pt.size and (pt.min() < t[0] or pt.max() > t[-1]):
            _fail(name, f"pulse times [{pt.min():.4g}, {pt.max():.4g}] s lie outside the trial "
                        f"[{t[0]:.4g}, {t[-1]:.4g}] s")
        if np.any(np.diff(pt) < 0):
            _fail(name, "pulse_times are not sorted")
        f = None
        if self.force is not None:
            f = np.asarray(self.force, dtype=float)
            if f.shape != t.shape:
                _fail(name, f"force has {f.size} samples but t has {t.size} (mismatched array lengths)")
            if not np.all(np.isfinite(f)):
                _fail(name, "force contains NaN or inf")
        if self.kind not in KINDS:
            _fail(name, f"unknown kind {self.kind!r} (expected one of {', '.join(KINDS)})")
        for k, v in (("t", t), ("l_mtc", l), ("pulse_times", pt), ("force", f)):
            if v is not None:
                v.setflags(write=False)
            object.__setattr__(self, k, v)
        object.__setattr__(self, "meta", dict(self.meta))

    # -- derived -----------------------------------------------------------------------
    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def stimulus_intervals(self, pulse_width: float) -> np.ndarray:
        """Merged [on, off] intervals of stimulation, clipped to the trial (docs/model.md §1)."""
        out: list[list[float]] = []
        for tp in self.pulse_times:
            on, off = tp, min(tp + pulse_width, self.t[-1])
            if out and on <= out[-1][1]:
                out[-1][1] = max(out[-1][1], off)
            elif off > on:
                out.append([on, off])
        return np.array(out, dtype=float).reshape(-1, 2)

    def stim_at(self, times, pulse_width: float) -> np.ndarray:
        """Stimulus value (0 or 1) on [t, t') intervals starting at ``times``."""
        times = np.asarray(times, dtype=float)
        s = np.zeros_like(times)
        for on, off in self.stimulus_intervals(pulse_width):
            s[(times >= on) & (times < off)] = 1.0
        return s

    @property
    def length_spline(self) -> interpolate.PPoly:
        """C² cubic interpolation of l_MTC(t) as a piecewise polynomial (knots at samples)."""
        return self._length_interpolation[0]

    @property
    def length_interpolation(self) -> str:
        """How ``length_spline`` was made: ``"interpolating"``, ``"gcv"`` (the smoothing
        spline with λ by generalised cross-validation) or ``"discrepancy λ=…"`` (λ by the
        discrepancy principle: quantised lengths, or GCV had flattened the movement; see
        :func:`smoothing_spline`)."""
        return self._length_interpolation[1]

    @cached_property
    def _length_interpolation(self) -> tuple[interpolate.PPoly, str]:
        if self.smooth_length:
            return smoothing_spline(self.t, self.l_mtc)
        return interpolate.CubicSpline(self.t, self.l_mtc, bc_type="not-a-knot"), "interpolating"

    def time_grid(self, pulse_width: float) -> tuple[np.ndarray, np.ndarray]:
        """Integration grid: the sample times plus every stimulus edge inside the trial.

        Returns ``(grid, sample_index)`` where ``grid[sample_index] == t``. Integration
        restarts at every grid point, so stimulus edges are never smeared.
        """
        edges = self.stimulus_intervals(pulse_width).ravel()
        edges = edges[(edges > self.t[0]) & (edges < self.t[-1])]
        grid = np.union1d(self.t, edges)
        # drop edges closer than 1 ns to a sample: they coincide with it
        keep = np.ones(grid.size, dtype=bool)
        d = np.diff(grid)
        keep[1:] = d > 1e-9
        is_sample = np.isin(grid, self.t)
        keep |= is_sample
        grid = grid[keep]
        idx = np.searchsorted(grid, self.t)
        return grid, idx

    def interval_inputs(self, grid: np.ndarray, pulse_width: float) -> np.ndarray:
        """Per interval [grid_k, grid_k+1): stim and the local cubic of l_MTC.

        Row layout: (stim, xb, t_k, a0, a1, a2, a3) with l_MTC(t) = Σ a_i (t − t_k)^i —
        exact for the spline because every sample time (knot) is a grid point; xb is 0 for
        a blebbistatin trial, else 1.
        """
        s = self.length_spline
        tk = grid[:-1]
        mid = 0.5 * (grid[:-1] + grid[1:])
        a0 = s(tk)
        a1 = s(tk, 1)
        a2 = s(tk, 2) / 2.0
        a3 = s(mid, 3) / 6.0
        # at the midpoint: an edge within 1 ns of a sample was merged into it, and the
        # interval start would then sit on the wrong side of a 1-ulp-later edge
        stim = self.stim_at(mid, pulse_width)
        xb = np.full_like(tk, 0.0 if self.blebbistatin else 1.0)
        return np.vstack([stim, xb, tk, a0, a1, a2, a3])
