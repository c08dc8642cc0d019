"""The candidate trials of an experiment design: parameterised families a rig can run.

Three families (docs/design.md says why each, and what the model's validity allows):

* ``sinusoid`` — the shipped protocol's sinusoids (docs/experiment.md §3,
  :func:`huxley_casadi.protocol.cyclic_trial`): two cycles about l_MTC,opt of amplitude
  ≤ ``max_amplitude`` at 0.5–5 Hz, a train of ``n`` pulses per cycle at ≤ ``max_rate``,
  concentric (train at the length maximum) or eccentric (at the minimum);
* ``isometric`` — trains at a length offset (force–length and force–frequency trials,
  :func:`~huxley_casadi.protocol.isometric_trial`): rate, duration, offset. Offsets at
  which the bundle is slack at rest (shorter than ``l_PEE,0 + l_SEE,0``, i.e. below
  ``−ε_SEE · l_SEE,0`` ≈ −0.09 mm) are left out unless ``allow_slack``: there the CE
  first shortens unloaded to take up the slack (Edman's slack test), a phase in which the
  force balance rests on the regularising spring alone and whose model validity no data
  test (docs/design.md §5: the most informative trial about g2 there is);
* ``ramp`` — isovelocity ramps during a tetanus
  (:func:`~huxley_casadi.protocol.ramp_trial`), which the shipped protocol does not use
  (trial kind ``ramp``, which the dynamic fit uses like the sinusoids): shortening or
  lengthening by a distance at a constant speed, with smooth (raised-cosine) speed-up and
  slow-down. A ramp holds the CE at one velocity for tens of ms, where a sinusoid sweeps
  through it; shortening drags attached bridges to x < 0, where the detachment rate is g2
  (docs/model.md §5). Ramps whose steady force (docs/model.md §5,
  :func:`huxley_casadi.force_velocity`) at the ramp's CE velocity falls below
  ``min_force`` × F_max are left out: near zero force the series elastic element goes
  slack, where the model's one-sided spring makes the force balance of Eqn 2 degenerate
  and a measured force says little. Ramps whose steady bond-length distribution reaches
  the edge of the simulation's bond-length window (attached fraction above
  ``max_edge_fraction`` beyond ``x_lo + 0.5`` or ``x_hi − 0.5``, docs/model.md §5 "The
  grid") are left out too: fast lengthening drags bridges past x = 5 h, where the
  simulated force would miss them.

Every candidate's pulses lie on the 2-kHz sample grid (a stimulator triggered by the
acquisition does that; it also makes the protocol CSV's stimulus channel exact). The
limits are a :class:`CandidateSettings`, not constants.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .. import protocol
from ..errors import UserError
from ..parameters import Parameters
from ..records import Settings
from ..grid import DEFAULT_X_HI, DEFAULT_X_LO
from ..steady_state import force_velocity, steady_state, velocity_to_u
from ..trial import Trial

FAMILIES = ("sinusoid", "isometric", "ramp")


@dataclass(frozen=True)
class CandidateSettings(Settings):
    """The candidate grid and the rig's limits (SI units unless the name says mm).

    Attributes
    ----------
    families : which families to generate (of :data:`FAMILIES`).
    max_amplitude_mm, frequency_range, max_rate : the rig's limits: sinusoid amplitude
        [mm], movement frequency [Hz], pulse rate [Hz]; ``max_excursion_mm``: largest
        distance from l_MTC,opt [mm] (the motor's ±2 mm less a margin); ``max_speed_mm_s``:
        the fastest ramp [mm/s].
    amplitudes_mm, frequencies, phases, pulses, rates : the sinusoid grid (a train must
        fit in half a cycle).
    iso_rates, iso_durations, iso_offsets_mm : the isometric grid [Hz, s, mm].
    ramp_speeds_mm_s, ramp_distances_mm, ramp_directions, ramp_rates : the ramp grid
        ([mm/s], [mm], "shorten"/"lengthen", [Hz]); ``ramp_rise``: the speed-up time [s].
    min_force : a ramp is kept when the steady force at its CE velocity is at least this
        fraction of F_max (see the module docstring).
    max_edge_fraction : ... and when its steady attached fraction within 0.5 h of the
        bond-length window's edges stays below this.
    allow_slack : keep isometric trains at lengths where the bundle is slack at rest.
    """

    WHAT = "candidate settings"

    families: tuple[str, ...] = FAMILIES
    max_amplitude_mm: float = 0.5
    frequency_range: tuple[float, float] = (0.5, 5.0)
    max_rate: float = 150.0
    max_excursion_mm: float = 1.0
    max_speed_mm_s: float = 40.0
    amplitudes_mm: tuple[float, ...] = (0.1, 0.25, 0.5)
    frequencies: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0, 5.0)
    phases: tuple[str, ...] = protocol.PHASES
    pulses: tuple[int, ...] = (3, 5, 8)
    rates: tuple[float, ...] = (100.0, 150.0)
    iso_rates: tuple[float, ...] = (20.0, 50.0, 100.0, 150.0)
    iso_durations: tuple[float, ...] = (0.1, 0.3, 0.5)
    iso_offsets_mm: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5)
    ramp_speeds_mm_s: tuple[float, ...] = (5.0, 10.0, 20.0, 40.0)
    ramp_distances_mm: tuple[float, ...] = (0.5, 1.0)
    ramp_directions: tuple[str, ...] = ("shorten", "lengthen")
    ramp_rates: tuple[float, ...] = (100.0, 150.0)
    ramp_rise: float = 5e-3
    min_force: float = 0.2
    max_edge_fraction: float = 1e-5
    allow_slack: bool = False

    def validate(self) -> "CandidateSettings":
        """The settings, checked against the rig's limits (one-line :class:`UserError`)."""
        bad = [f for f in self.families if f not in FAMILIES]
        if bad or not self.families:
            raise UserError(f"candidate families {', '.join(bad) or '(none)'}: expected some "
                            f"of {', '.join(FAMILIES)}")
        lo, hi = self.frequency_range
        checks = [
            ("amplitudes_mm", self.amplitudes_mm, lambda a: 0 < a <= self.max_amplitude_mm,
             f"within (0, {self.max_amplitude_mm:g}] mm"),
            ("frequencies", self.frequencies, lambda f: lo <= f <= hi, f"within {lo:g}–{hi:g} Hz"),
            ("rates", self.rates + self.iso_rates + self.ramp_rates,
             lambda r: 0 < r <= self.max_rate, f"within (0, {self.max_rate:g}] Hz"),
            ("pulses", self.pulses, lambda n: int(n) == n and n >= 1, "whole numbers ≥ 1"),
            ("iso_durations", self.iso_durations, lambda d: d > 0, "> 0 s"),
            ("iso_offsets_mm", self.iso_offsets_mm, lambda o: abs(o) <= self.max_excursion_mm,
             f"within ±{self.max_excursion_mm:g} mm"),
            ("ramp_speeds_mm_s", self.ramp_speeds_mm_s, lambda v: 0 < v <= self.max_speed_mm_s,
             f"within (0, {self.max_speed_mm_s:g}] mm/s"),
            ("ramp_distances_mm", self.ramp_distances_mm,
             lambda d: 0 < d <= 2 * self.max_excursion_mm, f"within (0, "
                                                          f"{2 * self.max_excursion_mm:g}] mm"),
            ("phases", self.phases, lambda p: p in protocol.PHASES, "'con' or 'ecc'"),
            ("ramp_directions", self.ramp_directions, lambda d: d in ("shorten", "lengthen"),
             "'shorten' or 'lengthen'"),
        ]
        for name, values, ok, what in checks:
            for v in values:
                if not ok(v):
                    raise UserError(f"candidate settings: {name} value {v!r} is not {what}")
        if not 0 <= self.min_force < 1:
            raise UserError(f"candidate settings: min_force {self.min_force!r} must be in [0, 1)")
        return self


@dataclass(frozen=True)
class Candidate:
    """One candidate trial: its name, family, condition (lab units: mm, Hz, mm/s) and the
    :class:`Trial` with exact lengths for the animal's parameters."""

    name: str
    family: str
    condition: dict
    trial: Trial = field(repr=False)

    @property
    def duration(self) -> float:
        return self.trial.duration


def on_samples(trial: Trial, fs: float = protocol.FS) -> Trial:
    """``trial`` with every pulse moved to the nearest sample time (duplicates dropped)."""
    k = np.unique(np.round(np.asarray(trial.pulse_times) * fs))
    return Trial(t=trial.t, l_mtc=trial.l_mtc, pulse_times=k / fs, force=trial.force,
                 name=trial.name, kind=trial.kind, meta=trial.meta,
                 blebbistatin=trial.blebbistatin)


def _sinusoids(P: Parameters, s: CandidateSettings) -> list[Candidate]:
    out = []
    for a, f, ph, n, r in itertools.product(s.amplitudes_mm, s.frequencies, s.phases,
                                            s.pulses, s.rates):
        if n / r > 0.5 / f:            # the train must fit in half a cycle
            continue
        name = f"sin_{a:.2f}mm_{f:g}Hz_{ph}_{int(n)}p_{int(r)}Hz"
        tr = protocol.cyclic_trial(P, name, "sinusoid", a * 1e-3, f, int(n), ph, rate=r)
        out.append(Candidate(name, "sinusoid", dict(amplitude_mm=a, frequency_hz=f, phase=ph,
                                                    pulses=int(n), rate_hz=r), on_samples(tr)))
    return out


def _isometric(P: Parameters, s: CandidateSettings) -> list[Candidate]:
    out = []
    slack = -P.eps_see * P.l_see_slack * 1e3        # [mm] below which it is slack at rest
    for r, d, o in itertools.product(s.iso_rates, s.iso_durations, s.iso_offsets_mm):
        n = int(round(d * r))
        if n < 1 or (o < slack and not s.allow_slack):
            continue
        name = f"iso_{o:+.2f}mm_{int(r)}Hz_{d:g}s"
        kind = "force_frequency" if o == 0 else "force_length"
        tr = protocol.isometric_trial(P, name, kind, o * 1e-3, n, r, d)
        out.append(Candidate(name, "isometric", dict(offset_mm=o, rate_hz=r, duration_s=d),
                             on_samples(tr)))
    return out


def ramp_ce_velocity(P: Parameters, speed: float) -> float:
    """The CE velocity [l_CE,opt/s] of a ramp at MTC ``speed`` [m/s] once the force is
    steady (the series element then keeps its length: v_CE = v_MTC)."""
    return speed / P.l_ce_opt


def _ramps(P: Parameters, s: CandidateSettings) -> list[Candidate]:
    out = []
    for v, d, direction, r in itertools.product(s.ramp_speeds_mm_s, s.ramp_distances_mm,
                                                s.ramp_directions, s.ramp_rates):
        sign = -1.0 if direction == "shorten" else 1.0
        vrel = sign * ramp_ce_velocity(P, v * 1e-3)
        if float(force_velocity(P, np.array([vrel]))[0]) < s.min_force:
            continue
        ss = steady_state(P, float(velocity_to_u(P, vrel)))
        edge = (ss.x < DEFAULT_X_LO + 0.5) | (ss.x > DEFAULT_X_HI - 0.5)
        if edge.any() and float(ss.n[edge].max()) > s.max_edge_fraction:
            continue
        name = f"ramp_{direction}_{d:.2f}mm_{v:g}mm_s_{int(r)}Hz"
        # centred on l_MTC,opt: from +d/2 to −d/2 when shortening
        tr = protocol.ramp_trial(P, name, "ramp", -sign * 0.5 * d * 1e-3, sign * d * 1e-3,
                                 v * 1e-3, r, rise=s.ramp_rise)
        out.append(Candidate(name, "ramp", dict(direction=direction, distance_mm=d,
                                                speed_mm_s=v, rate_hz=r,
                                                ce_velocity=vrel), on_samples(tr)))
    return out


def candidate_trials(params: Parameters, settings: CandidateSettings | None = None,
                     names: Sequence[str] | None = None) -> list[Candidate]:
    """Every candidate of ``settings`` (default :class:`CandidateSettings`) for an animal
    with ``params`` (its l_MTC,opt places the lengths; its force–velocity relation screens
    the ramps). ``names``: keep only these candidates (in this order); an unknown name is
    a :class:`UserError`."""
    s = (settings or CandidateSettings()).validate()
    make = dict(sinusoid=_sinusoids, isometric=_isometric, ramp=_ramps)
    out = [c for fam in s.families for c in make[fam](params, s)]
    if names is not None:
        by = {c.name: c for c in out}
        missing = [n for n in names if n not in by]
        if missing:
            raise UserError(f"candidate {missing[0]!r}: not among the {len(out)} candidates "
                            f"of these settings")
        out = [by[n] for n in names]
    return out
