"""The checks of a recording: every problem of an animal and its trials, in the words
that both the HDF5 checker and the CSV import report."""
from __future__ import annotations

import math

import numpy as np

from ..trial import KINDS, L_MAX, L_MIN
from .animal import RawAnimal, RawTrial, to_trial
from .format import (ANIMAL_ATTRS, DATASETS, DT_IRREGULAR, DT_MAX, FIBRE_RANGE,
                     FORCE_FACTOR_MAX, MASS_RANGE, NON_SI, PHASES, DENSITY, SI_ALIASES,
                     SPECIFIC_TENSION, TEMPERATURE_RANGE, TRIAL_ATTRS)
from .report import Report


DEFAULT_MISSING = "'units' attribute missing"


def _unit_problem(unit: str | None, expected: str, missing: str | None = None) -> str | None:
    """None when ``unit`` spells ``expected``; else the message to report.

    ``missing`` is the message when no unit is given (default: a missing dataset
    ``units`` attribute).
    """
    if unit is None:
        return f"{missing or DEFAULT_MISSING} (expected {expected!r})"
    u = str(unit).strip()
    if u in SI_ALIASES[expected]:
        return None
    if u in NON_SI and NON_SI[u][0] == expected:
        factor = NON_SI[u][1]
        hint = (f"multiply by {factor:g}" if math.isfinite(factor) else "convert")
        return (f"units {u!r} are not SI (expected {expected!r}: {hint}; or declare the unit "
                f"in a CSV manifest and use `huxley-casadi import`)")
    return f"units {u!r} are not the expected {expected!r}"


def _isnum(v) -> bool:
    return (isinstance(v, (int, float, np.integer, np.floating))
            and not isinstance(v, (bool, np.bool_)))


def estimated_f_max(mass: float, fibre_length: float) -> float:
    """F_max estimated from mass and fibre length (specific tension 150 kN m⁻²) [N]."""
    return SPECIFIC_TENSION * mass / (DENSITY * fibre_length)


def check_animal(raw: RawAnimal, report: Report) -> None:
    """Append every problem of one animal (metadata and trials) to ``report``."""
    src, a = raw.source, raw.key
    units = raw.attr_units
    if units is None:
        report.error(src, a, None, "units", "animal attribute 'units' (JSON: unit of each "
                                            "metadata attribute) is missing")
        units = {}
    meta_ok: dict[str, float] = {}
    for name, (lo, hi) in (("mass", MASS_RANGE), ("fibre_length_rest", FIBRE_RANGE),
                           ("temperature", TEMPERATURE_RANGE)):
        exp = ANIMAL_ATTRS[name]
        if name not in raw.attrs:
            sev = report.warning if name == "temperature" else report.error
            sev(src, a, None, name, f"metadata {name} [{exp}] is missing")
            continue
        v = raw.attrs[name]
        if not _isnum(v) or not math.isfinite(float(v)):
            report.error(src, a, None, name, f"{name} = {v!r} is not a finite number")
            continue
        if raw.attr_units is not None:
            msg = _unit_problem(units.get(name), exp, f"no unit declared for {name}")
            if msg:
                report.error(src, a, None, name, msg)
                continue
        v = float(v)
        if not lo <= v <= hi:
            hint = {"mass": "mg passed as kg?", "fibre_length_rest": "mm passed as m?",
                    "temperature": "kelvin passed as °C?"}[name]
            report.error(src, a, None, name, f"{name} = {v:g} {exp} is not plausible "
                                             f"(expected {lo:g} … {hi:g} {exp}; {hint})")
            continue
        meta_ok[name] = v
    if "id" not in raw.attrs:
        report.warning(src, a, None, "id", "attribute 'id' missing; the group name is used")
    f_est = None
    if "mass" in meta_ok and "fibre_length_rest" in meta_ok:
        f_est = estimated_f_max(meta_ok["mass"], meta_ok["fibre_length_rest"])
    names = [tr.name for tr in raw.trials]
    for n in sorted({n for n in names if names.count(n) > 1}):
        report.error(src, a, n, None, "duplicate trial name")
    if not raw.trials:
        report.error(src, a, None, "trials", "the animal has no trials")
        return
    kinds = []
    for tr in raw.trials:
        kinds.append(tr.attrs.get("kind"))
        if not tr.unreadable:
            check_trial(tr, a, report, f_est=f_est,
                        fibre_length=meta_ok.get("fibre_length_rest"))
    if "force_length" not in kinds:
        report.error(src, a, None, "kind", "no force_length trials: the static fit "
                                           "(docs/model.md §8.1) needs them")
    if "force_frequency" not in kinds and "sinusoid" not in kinds:
        report.warning(src, a, None, "kind", "no force_frequency or sinusoid trials: the "
                                             "dynamic fit (docs/model.md §8.2) is not possible")


def check_trial(raw: RawTrial, animal: str, report: Report, *, f_est: float | None = None,
                fibre_length: float | None = None) -> None:
    """Append every problem of one trial to ``report`` (see :func:`check_file`)."""
    src, a, n = raw.source, animal, raw.name
    n_err0 = len(report.errors)
    err = lambda fld, msg: report.error(src, a, n, fld, msg)     # noqa: E731
    warn = lambda fld, msg: report.warning(src, a, n, fld, msg)  # noqa: E731

    # -- kind and flags ---------------------------------------------------------------
    kind = raw.attrs.get("kind")
    if kind is None:
        err("kind", "attribute 'kind' is missing")
    elif kind not in KINDS:
        err("kind", f"unknown kind {kind!r} (expected one of {', '.join(KINDS)})")
    elif kind == "unknown":
        warn("kind", "kind 'unknown': no fit uses this trial")
    bleb = raw.attrs.get("blebbistatin", None)
    if bleb is not None and not isinstance(bleb, (bool, np.bool_)):
        err("blebbistatin", f"blebbistatin = {bleb!r} must be a boolean")

    # -- datasets: presence, shape, numbers, units ------------------------------------
    arrays: dict[str, np.ndarray] = {}
    for name, unit in DATASETS.items():
        if name not in raw.data:
            err(name, f"dataset {name!r} is missing")
            continue
        v = raw.data[name]
        try:
            v = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            err(name, f"dataset {name!r} is not numeric")
            continue
        if v.ndim != 1:
            err(name, f"wrong shape {v.shape}: expected a 1-D array")
            continue
        bad = ~np.isfinite(v)
        if np.any(bad):
            i = int(np.argmax(bad))
            err(name, f"{int(bad.sum())} NaN/inf value(s), first at sample {i}")
            continue
        msg = _unit_problem(raw.units.get(name), unit)
        if msg:
            err(name, msg)
            continue
        arrays[name] = v
    t = arrays.get("t")
    if t is not None:
        if t.size < 4:
            err("t", f"wrong shape {t.shape}: at least 4 samples are needed")
            t = None
    for name in ("l_mtc", "force"):
        v = arrays.get(name)
        if v is not None and t is not None and v.shape != t.shape:
            err(name, f"wrong shape {v.shape}: t has shape {t.shape}")
            arrays.pop(name)

    # -- time ------------------------------------------------------------------------
    if t is not None:
        d = np.diff(t)
        if np.any(d <= 0):
            i = int(np.argmax(d <= 0))
            err("t", f"time is not strictly increasing (sample {i + 1}: {float(t[i + 1])!r} s "
                     f"after {float(t[i])!r} s)")
        else:
            dt = float(np.median(d))
            if dt > DT_MAX:
                err("t", f"sampling interval {dt:g} s is not plausible SI seconds (ms passed "
                         f"as s?; expected ≤ {DT_MAX:g} s)")
            dev = np.abs(d - dt) / dt
            if np.any(dev > DT_IRREGULAR):
                i = int(np.argmax(dev))
                warn("t", f"irregular sampling: interval {d[i]:.6g} s at sample {i + 1} vs "
                          f"median {dt:.6g} s ({int((dev > DT_IRREGULAR).sum())} irregular "
                          f"interval(s); dropped samples?)")

    # -- plausibility of lengths and forces -----------------------------------------------
    l = arrays.get("l_mtc")
    if l is not None:
        if l.min() < L_MIN or l.max() > L_MAX:
            err("l_mtc", f"l_mtc spans [{l.min():.4g}, {l.max():.4g}] m: not plausible SI metres "
                         f"(expected within [{L_MIN:g}, {L_MAX:g}] m; mm passed as m?)")
        elif fibre_length is not None and not 0.5 * fibre_length <= l.mean() <= 10 * fibre_length:
            warn("l_mtc", f"mean l_mtc {l.mean():.4g} m is far from the fibre length at rest "
                          f"{fibre_length:.4g} m")
    F = arrays.get("force")
    if F is not None:
        fmax = float(np.max(np.abs(F))) if F.size else 0.0
        if f_est is not None and fmax > FORCE_FACTOR_MAX * f_est:
            err("force", f"|force| reaches {fmax:.4g} N, {fmax / f_est:.3g} × the F_max estimated "
                         f"from mass and fibre length ({f_est:.3g} N): not plausible SI newtons "
                         f"(mN passed as N?)")
        elif f_est is None and fmax > 1e3:
            err("force", f"|force| reaches {fmax:.4g} N: not plausible SI newtons "
                         f"(mN passed as N?)")

    # -- pulses ------------------------------------------------------------------------
    pt = arrays.get("pulse_times")
    if pt is not None:
        if np.any(np.diff(pt) < 0):
            err("pulse_times", "pulse times are not sorted")
        if t is not None and pt.size and (pt.min() < t[0] or pt.max() > t[-1]):
            out = int(((pt < t[0]) | (pt > t[-1])).sum())
            err("pulse_times", f"{out} pulse(s) outside the trial: pulses span "
                               f"[{pt.min():.6g}, {pt.max():.6g}] s, the trial "
                               f"[{t[0]:.6g}, {t[-1]:.6g}] s")
        if pt.size == 0 and kind in ("force_length", "force_frequency", "sinusoid", "metabolic"):
            warn("pulse_times", f"no stimulus pulses in a {kind} trial")

    # -- condition attributes ----------------------------------------------------------------
    aunits = raw.attr_units
    declared = [k for k in TRIAL_ATTRS if k in raw.attrs]
    if aunits is None and declared:
        err("units", f"trial attribute 'units' (JSON) is missing; it must declare the units of "
                     f"{', '.join(declared)}")
        aunits = None
    for k in declared:
        v = raw.attrs[k]
        if not _isnum(v) or not math.isfinite(float(v)):
            err(k, f"{k} = {v!r} is not a finite number")
            continue
        if aunits is not None:
            msg = _unit_problem(aunits.get(k), TRIAL_ATTRS[k], f"no unit declared for {k}")
            if msg:
                err(k, msg)
    phase = raw.attrs.get("phase")
    if phase is not None and phase not in PHASES:
        err("phase", f"phase {phase!r} must be 'con' or 'ecc'")
    amp = raw.attrs.get("amplitude")
    l_ok = l is not None and L_MIN <= l.min() and l.max() <= L_MAX
    if _isnum(amp) and l_ok:
        amp = abs(float(amp))
        ref = fibre_length if fibre_length is not None else float(np.mean(l))
        half = 0.5 * float(l.max() - l.min())
        if amp > 0.5 * ref:
            err("amplitude", f"amplitude {amp:.4g} m is not plausible for a muscle of "
                             f"{ref:.4g} m (mm passed as m?)")
        elif kind in ("sinusoid", "metabolic") and not 0.8 * half <= amp <= 1.25 * half:
            warn("amplitude", f"amplitude {amp:.4g} m does not match the recorded length "
                              f"change (half range {half:.4g} m)")
    if kind in ("sinusoid", "metabolic"):
        for k in ("amplitude", "frequency", "phase"):
            if k not in raw.attrs:
                (err if (kind == "metabolic" and k == "frequency") else warn)(
                    k, f"condition attribute {k!r} is missing"
                       + (" (needed for the first cycle, docs/model.md §7)" if k == "frequency"
                          else ""))
    f = raw.attrs.get("frequency")
    if _isnum(f) and not 0 < float(f) <= 1e3:
        err("frequency", f"movement frequency {float(f):g} Hz is not plausible")

    # -- metabolic trials ----------------------------------------------------------------------
    if kind == "metabolic":
        if "p_met" not in raw.attrs:
            err("p_met", "metabolic trial without its measured mean metabolic power p_met [W/kg]")
        elif _isnum(raw.attrs["p_met"]) and not -10 <= float(raw.attrs["p_met"]) <= 1e3:
            warn("p_met", f"p_met = {float(raw.attrs['p_met']):g} W/kg is outside "
                          f"-10 … 1000 W/kg")
        if "r_F" not in raw.attrs:
            err("r_F", "metabolic trial without its force-decline ratio r_F (docs/model.md §7)")
        elif _isnum(raw.attrs["r_F"]) and not 0 < float(raw.attrs["r_F"]) <= 1.5:
            warn("r_F", f"r_F = {float(raw.attrs['r_F']):g} is outside (0, 1.5]")
        if bleb is None:
            warn("blebbistatin", "metabolic trial without a blebbistatin flag; False assumed")

    # -- whatever else the Trial itself refuses ----------------------------------------------
    if len(report.errors) == n_err0:
        try:
            to_trial(raw)
        except ValueError as e:
            err(None, str(e))
