"""Features of a metabolic trial's first contraction cycle (docs/model.md §7).

A metabolic trial lasts two minutes; only its first contraction cycle is simulated. From
that cycle come the time averages J̄1, J̄2, γ̄ (:class:`CycleFeatures`) that the linear
metabolic model of :mod:`.costs` weights with c1, c2, c3.

Units: fluxes in s⁻¹, γ dimensionless, work in J, mass in kg, times in s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ..cost import trial_mse
from ..errors import UserError
from ..parameters import Parameters
from ..simulation import SimulationResult, simulate
from ..trial import Trial

#: meta key of a trial's movement frequency [Hz]
FREQUENCY_KEY = "frequency"
#: meta key of the time at which the movement starts [s] (optional; default: the first sample)
START_KEY = "movement_start"
#: two times closer than this (× the period) are the same time
_TIME_RTOL = 1e-9


# -- the first cycle ---------------------------------------------------------------------
def cycle_period(trial: Trial, period: float | None = None) -> float:
    """The movement period of ``trial`` [s]: ``period`` if given, else 1 / meta['frequency']."""
    if period is not None:
        T = float(period)
        if not (math.isfinite(T) and T > 0):
            raise UserError(f"trial {trial.name!r}: cycle period {period!r} s must be finite and > 0")
        return T
    f = trial.meta.get(FREQUENCY_KEY)
    try:
        f = float(f)
    except (TypeError, ValueError):
        raise UserError(f"trial {trial.name!r}: no movement frequency (meta[{FREQUENCY_KEY!r}] "
                        f"[Hz] is {f!r}); give the cycle period explicitly") from None
    if not (math.isfinite(f) and f > 0):
        raise UserError(f"trial {trial.name!r}: movement frequency meta[{FREQUENCY_KEY!r}] = "
                        f"{f!r} Hz must be finite and > 0")
    return 1.0 / f


def cycle_window(trial: Trial, period: float | None = None) -> tuple[float, float]:
    """The first movement cycle ``[t0, t0 + T]`` of ``trial`` [s].

    ``t0`` is ``meta['movement_start']`` when the trial records it (the protocol holds the
    length before the movement starts), else the trial's first sample; ``T`` is
    :func:`cycle_period`.
    """
    T = cycle_period(trial, period)
    t = trial.t
    eps = _TIME_RTOL * max(T, 1.0)
    t0 = float(t[0])
    if trial.meta.get(START_KEY) is not None:
        try:
            t0 = float(trial.meta[START_KEY])
        except (TypeError, ValueError):
            t0 = math.nan
        if not (math.isfinite(t0) and t[0] - eps <= t0 <= t[-1]):
            raise UserError(f"trial {trial.name!r}: movement start meta[{START_KEY!r}] = "
                            f"{trial.meta[START_KEY]!r} s lies outside the trial "
                            f"[{t[0]:.6g}, {t[-1]:.6g}] s")
    if t[-1] < t0 + T - eps:
        raise UserError(f"trial {trial.name!r}: lasts {t[-1] - t0:.6g} s from the movement "
                        f"start, shorter than one movement cycle ({T:.6g} s)")
    return t0, t0 + T


def _window(t: np.ndarray, y: np.ndarray, t0: float, t1: float, at=None):
    """Samples of ``y`` on [t0, t1], with values added at t0 and t1 when they fall between
    samples (from ``at(time)``, default linear interpolation)."""
    eps = _TIME_RTOL * max(t1 - t0, 1.0)
    at = at or (lambda x: float(np.interp(x, t, y)))
    keep = (t >= t0 - eps) & (t <= t1 + eps)
    tc, yc = t[keep], np.asarray(y, dtype=float)[keep]
    if tc.size == 0 or tc[0] > t0 + eps:
        tc, yc = np.insert(tc, 0, t0), np.insert(yc, 0, at(t0))
    if tc[-1] < t1 - eps:
        tc, yc = np.append(tc, t1), np.append(yc, at(t1))
    return tc, yc


def cycle_signal(trial: Trial, y, period: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Samples ``(t, y)`` of a signal on ``trial``'s sample times, restricted to the first
    movement cycle ``[t0, t0 + T]`` (:func:`cycle_window`), values at its ends interpolated
    linearly when they fall between samples: what the cycle averages and the work use.
    """
    y = np.asarray(y, dtype=float)
    if y.shape != trial.t.shape:
        raise ValueError(f"trial {trial.name!r}: signal has shape {y.shape}, the trial's "
                         f"times {trial.t.shape}")
    t0, t1 = cycle_window(trial, period)
    return _window(trial.t, y, t0, t1)


def first_cycle(trial: Trial, period: float | None = None) -> Trial:
    """``trial`` cut to its first movement cycle ``[t0, t0 + T]`` (:func:`cycle_window`).

    The cut ends exactly at ``t0 + T``: when no sample falls there, one is added, its
    length from the trial's own length interpolation and its force (if measured)
    interpolated linearly, so that averages and work are over one whole period. Pulses
    starting at or after ``t0 + T`` belong to the next cycle and are dropped. The hold
    before ``t0`` is dropped too when it has no pulses: the bundle is then at rest at
    ``t0``, which is where a simulation starts anyway (docs/model.md §6); with pulses before
    ``t0`` the cut starts at the trial's start.
    """
    t0, t1 = cycle_window(trial, period)
    t = trial.t
    eps = _TIME_RTOL * max(t1 - t0, 1.0)
    if np.any(trial.pulse_times < t0 - eps):
        t0 = float(t[0])
    tc, lc = _window(t, trial.l_mtc, t0, t1, lambda x: float(trial.length_spline(x)))
    fc = None if trial.force is None else _window(t, trial.force, t0, t1)[1]
    pt = trial.pulse_times
    pulses = pt[(pt >= t0 - eps) & (pt < t1 - eps)]
    return Trial(t=tc, l_mtc=lc, pulse_times=pulses, force=fc, name=trial.name, kind=trial.kind,
                 meta=trial.meta, blebbistatin=trial.blebbistatin,
                 smooth_length=trial.smooth_length)


# -- features of a simulated cycle ---------------------------------------------------------
@dataclass(frozen=True)
class CycleFeatures:
    """What the energetics needs from the simulated first cycle of a metabolic trial.

    Attributes
    ----------
    trial : the trial's name.
    period : the cycle period T [s].
    j1, j2 : time averages of the detachment fluxes J1, J2 over the cycle [s⁻¹] (Eqn 11);
        exactly 0 after blebbistatin.
    gamma : time average of the free Ca²⁺ concentration γ over the cycle [-] (Eqn 12).
    work : net mechanical work done by the muscle over the cycle, −∮ F_SEE dl_MTC [J]
        (positive when it shortens under force: concentric > 0, eccentric < 0).
    mech_power : mean mechanical power over the cycle, work / T [W].
    blebbistatin : the trial was recorded after blebbistatin.
    mass : bundle mass [kg] (None when unknown; the per-kg values are then NaN).
    force_ms : mean squared difference between simulated and measured force over the
        cycle [N²], (1/T) ∫ (F_model − F_meas)² dt (the inner term of Eqn 14); None when
        the trial has no measured force.
    meta : the trial's condition attributes.
    """

    trial: str
    period: float
    j1: float
    j2: float
    gamma: float
    work: float
    mech_power: float
    blebbistatin: bool = False
    mass: float | None = None
    force_ms: float | None = None
    meta: Mapping[str, Any] = field(default_factory=dict)

    @property
    def work_per_kg(self) -> float:
        """Net mechanical work per cycle per kg of muscle [J kg⁻¹] (NaN without a mass)."""
        return self.work / self.mass if self.mass else math.nan

    @property
    def mech_power_per_kg(self) -> float:
        """Mean mechanical power per kg of muscle [W kg⁻¹] (NaN without a mass)."""
        return self.mech_power / self.mass if self.mass else math.nan


def _trapezoid(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def _integral(t: np.ndarray, cum: np.ndarray, t0: float, t1: float) -> float:
    """∫_{t0}^{t1} y dt from the cumulative integral ``cum`` of y on the sample times
    ``t`` (exact at samples; linear between them)."""
    return float(np.interp(t1, t, cum) - np.interp(t0, t, cum))


def cycle_features(result: SimulationResult, trial: Trial, period: float | None = None,
                   *, mass: float | None = None) -> CycleFeatures:
    """Time averages J̄1, J̄2, γ̄ and the net work over the first cycle (docs/model.md §7).

    Parameters
    ----------
    result : the simulation of ``trial`` (outputs on its sample times).
    trial : the simulated trial; it must last at least one period from its movement start
        ``t0`` (:func:`cycle_window`). Only ``[t0, t0 + T]`` is used, values at its ends
        interpolated linearly when they fall between samples.
    period : the cycle period T [s]; default 1 / ``trial.meta['frequency']``.
    mass : bundle mass [kg], for the per-kg work and power.

    Notes
    -----
    The averages of J1, J2 and γ are the integrator's own integrals over the cycle,
    (1/T) ∫ y dt from the result's cumulative ``int_j1``, ``int_j2``, ``int_gamma`` (the
    collocation's quadrature over every step, IDAS's quadrature states): the flux the
    integration used, not samples of it, which on x < 0 vary faster than the sampling
    (docs/numerics.md, "Energetics"). A result without them (built by hand) is averaged
    trapezoidally over the samples. The work is
    W = −Σ ½ (F_k + F_{k+1}) (l_{k+1} − l_k), the trapezoidal −∮ F_SEE dl_MTC, so that it is
    positive for work done by the muscle. After blebbistatin J̄1 = J̄2 = 0 by definition
    (docs/model.md §7), whatever the simulation's fluxes.
    """
    if result.t.shape != trial.t.shape or not np.allclose(result.t, trial.t, rtol=0, atol=1e-12):
        raise ValueError(f"trial {trial.name!r}: the simulation result ({result.trial!r}) is not "
                         f"on this trial's sample times")
    if mass is not None and not (math.isfinite(mass) and mass > 0):
        raise ValueError(f"trial {trial.name!r}: bundle mass {mass!r} kg must be finite and > 0")
    t0, t1 = cycle_window(trial, period)
    T = cycle_period(trial, period)
    t = trial.t

    def mean(y):
        tc, yc = _window(t, y, t0, t1)
        return _trapezoid(yc, tc) / T

    _, F = _window(t, result.force, t0, t1)
    _, L = _window(t, trial.l_mtc, t0, t1)
    work = -float(np.sum(0.5 * (F[1:] + F[:-1]) * np.diff(L)))
    bleb = bool(trial.blebbistatin)

    def integral_mean(cum, y):
        return mean(y) if cum is None else _integral(t, cum, t0, t1) / T

    j1 = 0.0 if bleb else integral_mean(result.int_j1, result.j1)
    j2 = 0.0 if bleb else integral_mean(result.int_j2, result.j2)
    gamma = integral_mean(result.int_gamma, result.gamma)
    force_ms = None
    if trial.force is not None:
        # the summand of Eqn 14 over the cycle (cost.trial_mse: the same trapezoidal rule)
        tc, Fc = _window(t, result.force, t0, t1)
        force_ms = trial_mse(tc, Fc, _window(t, trial.force, t0, t1)[1])
    return CycleFeatures(trial=trial.name, period=T, j1=j1, j2=j2, gamma=gamma,
                         work=work, mech_power=work / T, blebbistatin=bleb, mass=mass,
                         force_ms=force_ms, meta=dict(trial.meta))


def simulate_first_cycle(params: Parameters, trial: Trial, period: float | None = None,
                         method: str = "collocation", **options) -> tuple[SimulationResult, Trial]:
    """Simulate the first contraction cycle of a metabolic trial (docs/model.md §7).

    ``period`` [s] defaults to 1 / ``trial.meta['frequency']``; ``method`` and ``options`` go
    to :func:`huxley_casadi.simulate`. Returns the result and the cut trial it belongs to.
    """
    cut = first_cycle(trial, period)
    return simulate(params, cut, method, **options), cut


def first_cycle_features(params: Parameters, trial: Trial, period: float | None = None,
                         method: str = "collocation", *, mass: float | None = None,
                         **options) -> CycleFeatures:
    """:func:`cycle_features` of the simulated first cycle of ``trial`` with ``params``.

    The features do not depend on c1–c3 (they only weight the outputs), so ``params``
    need not carry the costs. ``mass`` [kg] is the bundle mass for the per-kg work
    (default ``params.mass``, from F_max and l_CE,opt; a recording's own mass is better).
    """
    T = cycle_period(trial, period)
    result, cut = simulate_first_cycle(params, trial, T, method, **options)
    return cycle_features(result, cut, T, mass=params.mass if mass is None else mass)
