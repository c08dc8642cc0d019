"""The checks of a recording: every problem of an animal and its trials, in the words
that both the HDF5 checker and the CSV import report."""
from __future__ import annotations

import math

import numpy as np

from ..trial import DYNAMIC_KINDS, KINDS, L_MAX, L_MIN
from .animal import RawAnimal, RawTrial, animal_id, to_trial
from .format import (ANIMAL_ATTRS, DATASETS, DT_IRREGULAR, DT_MAX, FIBRE_RANGE,
                     FORCE_FACTOR_MAX, MASS_RANGE, NON_SI, PHASES, DENSITY, SI_ALIASES,
                     SPECIFIC_TENSION, TEMPERATURE_RANGE, TRIAL_ATTRS, COUNT_ATTRS,
                     INT_MAX, INT_MIN, RATE_MAX, id_problem)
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


#: attributes that hold text: a number or an array there is a file written wrongly
STRING_ATTRS = ("kind", "phase", "notes")


def _shorten(text: str, n: int = 40) -> str:
    return text if len(text) <= n else text[:n - 1] + "…"


def describe(v) -> str:
    """A short description of a value for a message (an array by its shape and type)."""
    if isinstance(v, np.ndarray):
        return f"an array of shape {v.shape} ({v.dtype})"
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


def _isnum(v) -> bool:
    return (isinstance(v, (int, float, np.integer, np.floating))
            and not isinstance(v, (bool, np.bool_)))


def _finite(v) -> bool:
    """Whether ``v`` is a finite real number (an integer too large for a float is not)."""
    try:
        return _isnum(v) and math.isfinite(float(v))
    except OverflowError:
        return False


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
        if not _finite(v):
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
    msg = id_problem(animal_id(raw))
    if msg:
        report.error(src, a, None, "id", msg)
    if "notes" in raw.attrs and not isinstance(raw.attrs["notes"], str):
        report.error(src, a, None, "notes", f"attribute 'notes' must be a string, not "
                                            f"{describe(raw.attrs['notes'])}")
    f_est = None
    if "mass" in meta_ok and "fibre_length_rest" in meta_ok:
        f_est = estimated_f_max(meta_ok["mass"], meta_ok["fibre_length_rest"])
    names = [tr.name for tr in raw.trials]
    for n in names:
        if not n or "/" in n or n == ".":
            report.error(src, a, n, "name", "a trial name cannot contain '/' or be empty")
    for n in sorted({n for n in names if names.count(n) > 1}):
        report.error(src, a, n, None, "duplicate trial name")
    if not raw.trials:
        report.error(src, a, None, "trials", "the animal has no trials")
        return
    kinds = []
    for tr in raw.trials:
        kind = tr.attrs.get("kind")
        kinds.append(kind if isinstance(kind, str) else None)
        if not tr.unreadable:
            check_trial(tr, a, report, f_est=f_est,
                        fibre_length=meta_ok.get("fibre_length_rest"))
    if "force_length" not in kinds:
        report.error(src, a, None, "kind", "no force_length trials: the static fit "
                                           "(docs/model.md §8.1) needs them")
    if not any(k in kinds for k in DYNAMIC_KINDS):
        report.warning(src, a, None, "kind", f"no {', '.join(DYNAMIC_KINDS[:-1])} or "
                                             f"{DYNAMIC_KINDS[-1]} trials: the dynamic fit "
                                             f"(docs/model.md §8.2) is not possible")


def check_animals(raws: list[RawAnimal], report: Report) -> None:
    """Append every problem of ``raws`` to ``report``: each animal's, and ids that two
    animals share (loading would keep only one of them)."""
    by_id: dict[str, list[RawAnimal]] = {}
    for raw in raws:
        check_animal(raw, report)
        by_id.setdefault(str(animal_id(raw)), []).append(raw)
    for i, same in by_id.items():
        if len(same) > 1:
            groups = " and ".join(f"/animals/{r.key}" for r in same)
            files = ", ".join(dict.fromkeys(r.source for r in same))
            report.error(files, None, None, "id", f"groups {groups} have the same id {i!r}: "
                                                  f"loading would keep only one of them")


def check_trial(raw: RawTrial, animal: str, report: Report, *, f_est: float | None = None,
                fibre_length: float | None = None) -> None:
    """Append every problem of one trial to ``report`` (see :func:`check_file`)."""
    src, a, n = raw.source, animal, raw.name
    n_err0 = len(report.errors)
    err = lambda fld, msg: report.error(src, a, n, fld, msg)     # noqa: E731
    warn = lambda fld, msg: report.warning(src, a, n, fld, msg)  # noqa: E731

    # -- kind and flags ---------------------------------------------------------------
    for k, v in raw.attrs.items():
        if (isinstance(v, int) and not isinstance(v, bool) and k not in COUNT_ATTRS
                and not INT_MIN <= v <= INT_MAX):      # (counts have their own check)
            err(k, f"{k} = {_shorten(str(v))} does not fit in a 64-bit integer")
    for k in STRING_ATTRS:
        if k in raw.attrs and not isinstance(raw.attrs[k], str):
            err(k, f"attribute {k!r} must be a string, not {describe(raw.attrs[k])}")
    kind = raw.attrs.get("kind")
    if not isinstance(kind, (str, type(None))):
        kind = "unknown"     # (reported above)
    elif kind is None:
        err("kind", "attribute 'kind' is missing")
    elif kind not in KINDS:
        err("kind", f"unknown kind {kind!r} (expected one of {', '.join(KINDS)})")
    elif kind == "unknown":
        warn("kind", "kind 'unknown': no fit uses this trial")
    bleb = raw.attrs.get("blebbistatin", None)
    if bleb is not None and not isinstance(bleb, (bool, np.bool_)):
        err("blebbistatin", f"blebbistatin = {describe(bleb)} must be a boolean")

    # -- datasets: presence, shape, numbers, units ------------------------------------
    arrays: dict[str, np.ndarray] = {}
    for name, unit in DATASETS.items():
        if name not in raw.data:
            err(name, f"dataset {name!r} is missing")
            continue
        v = np.asarray(raw.data[name])
        if np.iscomplexobj(v):
            err(name, f"dataset {name!r} holds complex numbers: a recording is real")
            continue
        try:
            v = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            err(name, f"dataset {name!r} is not numeric")
            continue
        if v.ndim != 1:
            err(name, f"wrong shape {v.shape}: expected a 1-D array")
            continue
        if v.size == 0 and name != "pulse_times":
            err(name, f"dataset {name!r} is empty (no samples)")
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
        if 0 < t.size < 4:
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
        if pt.size == 0 and kind in ("force_length", "metabolic") + DYNAMIC_KINDS:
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
        if not _finite(v):
            err(k, f"{k} = {describe(v)} is not a finite number")
            continue
        if k in COUNT_ATTRS and not (float(v) == int(v) and 0 <= v <= COUNT_ATTRS[k]):
            err(k, f"{k} = {describe(v)} is not a plausible count (a whole number, "
                   f"0 … {COUNT_ATTRS[k]})")
            continue
        if k == "pulse_rate" and not 0 < float(v) <= RATE_MAX:
            err(k, f"pulse rate {float(v):g} Hz is not plausible (expected 0 … {RATE_MAX:g} Hz)")
            continue
        if aunits is not None:
            msg = _unit_problem(aunits.get(k), TRIAL_ATTRS[k], f"no unit declared for {k}")
            if msg:
                err(k, msg)
    phase = raw.attrs.get("phase")
    if isinstance(phase, str) and phase not in PHASES:
        err("phase", f"phase {phase!r} must be 'con' or 'ecc'")
    amp = raw.attrs.get("amplitude")
    l_ok = l is not None and L_MIN <= l.min() and l.max() <= L_MAX
    if _finite(amp) and l_ok:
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
    if kind == "ramp":
        _check_ramp(raw, l if l_ok else None, err, warn)
    f = raw.attrs.get("frequency")
    if _finite(f) and not 0 < float(f) <= RATE_MAX:
        err("frequency", f"movement frequency {float(f):g} Hz is not plausible")
    elif t is not None:
        _check_cycle(raw, kind, t, err, warn)

    # -- metabolic trials ----------------------------------------------------------------------
    if kind == "metabolic":
        if "p_met" not in raw.attrs:
            err("p_met", "metabolic trial without its measured mean metabolic power p_met [W/kg]")
        elif _finite(raw.attrs["p_met"]) and not -10 <= float(raw.attrs["p_met"]) <= 1e3:
            warn("p_met", f"p_met = {float(raw.attrs['p_met']):g} W/kg is outside "
                          f"-10 … 1000 W/kg")
        if "r_F" not in raw.attrs:
            err("r_F", "metabolic trial without its force-decline ratio r_F (docs/model.md §7)")
        elif _finite(raw.attrs["r_F"]) and not 0 < float(raw.attrs["r_F"]) <= 1.5:
            warn("r_F", f"r_F = {float(raw.attrs['r_F']):g} is outside (0, 1.5]")
        if bleb is None:
            warn("blebbistatin", "metabolic trial without a blebbistatin flag; False assumed")

    # -- whatever else the Trial itself refuses ----------------------------------------------
    if len(report.errors) == n_err0:
        try:
            to_trial(raw)
        except ValueError as e:
            msg = str(e)
            prefix = f"trial {n!r}: "
            err(None, msg[len(prefix):] if msg.startswith(prefix) else msg)


def _check_ramp(raw: RawTrial, l: np.ndarray | None, err, warn) -> None:
    """A ramp's conditions (``protocol.ramp_trial``): ``distance`` [m] and ``speed``
    [m s⁻¹] present (a warning: the fit does not need them, a reader of the file does),
    the distance the recorded length change (within 0.8–1.25 × it, as an amplitude) and
    the speed positive."""
    for k in ("distance", "speed"):
        if k not in raw.attrs:
            warn(k, f"condition attribute {k!r} is missing")
        elif not _finite(raw.attrs[k]):
            err(k, f"{k} = {describe(raw.attrs[k])} is not a finite number")
    v = raw.attrs.get("speed")
    if _finite(v) and not float(v) > 0:
        err("speed", f"ramp speed {float(v):g} m/s must be > 0")
    d = raw.attrs.get("distance")
    if _finite(d) and l is not None:
        span = float(l.max() - l.min())
        if not 0.8 * span <= abs(float(d)) <= 1.25 * span:
            warn("distance", f"distance {abs(float(d)):.4g} m does not match the recorded "
                             f"length change ({span:.4g} m)")


def _check_cycle(raw: RawTrial, kind, t: np.ndarray, err, warn) -> None:
    """``movement_start`` within the trial, and the first movement cycle
    ``[movement_start, movement_start + 1/frequency]`` within the samples: an error for a
    metabolic trial (the energetics average over that cycle, docs/model.md §7), a warning
    for the others."""
    t0, t1 = float(t[0]), float(t[-1])
    eps = 1e-9 * max(1.0, t1 - t0)
    start = raw.attrs.get("movement_start")
    if _finite(start):
        start = float(start)
        if not t0 - eps <= start <= t1 + eps:
            err("movement_start", f"movement start {start:.6g} s lies outside the trial "
                                  f"[{t0:.6g}, {t1:.6g}] s (ms passed as s?)")
            return
    else:
        start = t0
    f = raw.attrs.get("frequency")
    if not _finite(f) or kind not in ("sinusoid", "metabolic"):
        return
    period = 1.0 / float(f)
    if start + period > t1 + eps:
        (err if kind == "metabolic" else warn)(
            "frequency", f"movement frequency {float(f):g} Hz: one cycle ({period:.6g} s) from "
                         f"the movement start {start:.6g} s does not fit in the trial, which "
                         f"ends at {t1:.6g} s")
