"""The experimental protocol of docs/experiment.md as :class:`~huxley_casadi.Trial` objects.

Per animal (lengths relative to ``l_MTC,opt = l_CE,opt + l_SEE,0 (1 + ε_SEE)``):

1. force–length: isometric tetani (100 Hz, 0.3 s) at 8 lengths, −1.0 … +0.75 mm;
2. force–frequency: isometric at l_MTC,opt, 0.5-s trains at 10 … 150 Hz;
3. sinusoids: 10 (amplitude, frequency, pulses) conditions × {concentric, eccentric};
4. metabolic: 2-min trials of which the first two cycles are recorded, concentric and
   eccentric at three conditions, a repeat of the concentric (0.25 mm, 2 Hz) one, and
   concentric and eccentric (0.25 mm, 2 Hz) after blebbistatin.

All trials are sampled at 2 kHz (``t = k / fs`` exactly) and start with the bundle at
rest. The lengths built here are exact; the measurement model (quantisation, noise) is
applied by :mod:`huxley_casadi.virtual_lab`.

Timing choices (docs/experiment.md leaves them open; they are fixed here)
-------------------------------------------------------------------
* Isometric trials (force–length, force–frequency): ``REST_BEFORE`` = 0.2 s at rest
  before the first pulse (the passive force is read there, and it serves as the noise
  baseline), then the train, then ``REST_AFTER`` = 0.3 s of relaxation (several τ_deact).
* Sinusoidal and metabolic trials: the length is held for ``HOLD_BEFORE`` = 0.1 s, then
  two movement cycles ``l(t) = l_MTC,opt + s·A·cos(2π f (t − t_m))`` follow, with
  ``t_m = HOLD_BEFORE`` the movement start and ``s = +1`` for concentric, ``−1`` for
  eccentric. A trial ends at the sample nearest to the end of its second cycle (at 3 Hz,
  1/6 ms before it: 2/3 s is not a whole number of 0.5-ms samples). The movement
  therefore starts at the length maximum (concentric) or minimum
  (eccentric) with zero velocity, and each cycle's train starts exactly there: pulses at
  ``t_m + c/f + i/rate``, c = 0, 1 and i = 0 … n−1. The trial ends with the second
  cycle. The *first cycle* of a metabolic trial (docs/model.md §7) is
  ``[t_m, t_m + 1/f]``; ``meta["movement_start"]`` records ``t_m``.
* Pulses are at 100 Hz (``pulse_rate``) unless a trial says otherwise; a train of
  duration D at rate r has ``round(D r)`` pulses at ``i / r``.

Condition attributes (``Trial.meta``, SI units): ``amplitude`` [m], ``frequency`` [Hz]
(movement), ``n_pulses`` (per cycle or per train), ``pulse_rate`` [Hz], ``phase``
("con"/"ecc"), ``offset`` [m] (length relative to l_MTC,opt), ``movement_start`` [s],
``train_duration`` [s], ``repeat`` (0 for the first metabolic trial of a condition).
"""
from __future__ import annotations

import numpy as np

from .parameters import Parameters
from .trial import Trial

FS = 2000.0                       #: sampling rate [Hz] (docs/experiment.md)
PULSE_RATE = 100.0                #: default stimulation rate [Hz]
REST_BEFORE = 0.2                 #: rest before an isometric train [s]
REST_AFTER = 0.3                  #: relaxation after an isometric train [s]
HOLD_BEFORE = 0.1                 #: hold before the movement of a cyclic trial [s]

FL_OFFSETS_MM = (-1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75)
FL_DURATION = 0.3                 #: force–length tetanus duration [s]
FF_RATES = (10.0, 20.0, 30.0, 50.0, 80.0, 100.0, 150.0)
FF_DURATION = 0.5                 #: force–frequency train duration [s]
#: (amplitude mm, movement frequency Hz, pulses per cycle)
SINUSOIDS = ((0.10, 1.0, 4), (0.10, 4.0, 4), (0.25, 0.5, 8), (0.25, 1.0, 6), (0.25, 2.0, 5),
             (0.25, 3.0, 5), (0.25, 4.0, 4), (0.50, 1.0, 8), (0.50, 2.0, 6), (0.50, 3.0, 5))
#: metabolic conditions (amplitude mm, frequency Hz); 5 pulses at 100 Hz per cycle
METABOLIC = ((0.25, 2.0), (0.50, 2.0), (0.25, 3.0))
METABOLIC_PULSES = 5
#: the condition that is repeated, and measured again after blebbistatin
REFERENCE = (0.25, 2.0)
PHASES = ("con", "ecc")
N_CYCLES = 2


def _times(duration: float, fs: float) -> np.ndarray:
    n = int(round(duration * fs)) + 1
    return np.arange(n) / fs


def _train(start: float, n: int, rate: float, fs: float = FS) -> np.ndarray:
    """Pulse times; those within 1e-6 sample of a sample time are put exactly on it, so
    that a sampled stimulus channel (CSV export) has its rising edge at the pulse."""
    p = start + np.arange(n) / rate
    k = np.round(p * fs)
    return np.where(np.abs(p * fs - k) < 1e-6, k / fs, p)


def _mm(x: float) -> str:
    return f"{x:+.2f}mm" if x else "0.00mm"


def isometric_trial(params: Parameters, name: str, kind: str, offset: float, n_pulses: int,
                    rate: float, train_duration: float, fs: float = FS) -> Trial:
    """An isometric train at ``l_MTC,opt + offset`` [m]: rest, train, relaxation."""
    t = _times(REST_BEFORE + train_duration + REST_AFTER, fs)
    l = np.full_like(t, params.l_mtc_opt + offset)
    pulses = _train(REST_BEFORE, n_pulses, rate, fs)
    meta = dict(offset=offset, pulse_rate=rate, n_pulses=n_pulses, train_duration=train_duration)
    return Trial(t=t, l_mtc=l, pulse_times=pulses, name=name, kind=kind, meta=meta)


def force_length_trials(params: Parameters, fs: float = FS) -> list[Trial]:
    """Isometric tetani (100 Hz, 0.3 s) at l_MTC,opt − 1.0 … + 0.75 mm (docs/experiment.md §1)."""
    n = int(round(FL_DURATION * PULSE_RATE))
    return [isometric_trial(params, f"fl_{_mm(d)}", "force_length", d * 1e-3, n, PULSE_RATE,
                            FL_DURATION, fs) for d in FL_OFFSETS_MM]


def force_frequency_trials(params: Parameters, fs: float = FS) -> list[Trial]:
    """Isometric 0.5-s trains at l_MTC,opt, 10 … 150 Hz (docs/experiment.md §2)."""
    return [isometric_trial(params, f"ff_{int(r):03d}Hz", "force_frequency", 0.0,
                            int(round(FF_DURATION * r)), r, FF_DURATION, fs) for r in FF_RATES]


def cyclic_trial(params: Parameters, name: str, kind: str, amplitude: float, frequency: float,
                 n_pulses: int, phase: str, rate: float = PULSE_RATE, fs: float = FS,
                 **meta) -> Trial:
    """Two sinusoidal cycles about l_MTC,opt, a train per cycle (see module docstring).

    Parameters
    ----------
    amplitude : [m]; frequency : movement frequency [Hz]; n_pulses : pulses per cycle;
    phase : "con" (train at the length maximum) or "ecc" (train at the length minimum).
    """
    if phase not in PHASES:
        raise ValueError(f"trial {name!r}: phase {phase!r} must be 'con' or 'ecc'")
    period = 1.0 / frequency
    t = _times(HOLD_BEFORE + N_CYCLES * period, fs)
    sign = 1.0 if phase == "con" else -1.0
    tm = np.maximum(t - HOLD_BEFORE, 0.0)
    l = params.l_mtc_opt + sign * amplitude * np.cos(2.0 * np.pi * frequency * tm)
    pulses = np.concatenate([_train(HOLD_BEFORE + c * period, n_pulses, rate, fs)
                             for c in range(N_CYCLES)])
    meta = dict(amplitude=amplitude, frequency=frequency, n_pulses=n_pulses, pulse_rate=rate,
                phase=phase, movement_start=HOLD_BEFORE, **meta)
    return Trial(t=t, l_mtc=l, pulse_times=pulses, name=name, kind=kind, meta=meta)


def sinusoid_trials(params: Parameters, fs: float = FS) -> list[Trial]:
    """The 20 sinusoidal trials (10 conditions × con/ecc, docs/experiment.md §3)."""
    return [cyclic_trial(params, f"sin_{a:.2f}mm_{f:g}Hz_{ph}", "sinusoid", a * 1e-3, f, n, ph,
                         fs=fs)
            for a, f, n in SINUSOIDS for ph in PHASES]


def metabolic_trials(params: Parameters, repeat: bool = True, fs: float = FS) -> list[Trial]:
    """The recorded first two cycles of the 2-min metabolic trials (docs/experiment.md §4).

    Concentric and eccentric at each of :data:`METABOLIC`; with ``repeat`` a second
    concentric trial at :data:`REFERENCE` (``repeat=1``); then after blebbistatin
    concentric and eccentric at :data:`REFERENCE` (``Trial.blebbistatin``). The measured
    power and ``r_F`` are added by the virtual laboratory (or come with a recording).
    """
    out = []
    for a, f in METABOLIC:
        for ph in PHASES:
            out.append(cyclic_trial(params, f"met_{a:.2f}mm_{f:g}Hz_{ph}", "metabolic", a * 1e-3,
                                    f, METABOLIC_PULSES, ph, fs=fs, repeat=0))
    a, f = REFERENCE
    if repeat:
        out.append(cyclic_trial(params, f"met_{a:.2f}mm_{f:g}Hz_con_r1", "metabolic", a * 1e-3, f,
                                METABOLIC_PULSES, "con", fs=fs, repeat=1))
    for ph in PHASES:
        tr = cyclic_trial(params, f"met_bleb_{a:.2f}mm_{f:g}Hz_{ph}", "metabolic", a * 1e-3, f,
                          METABOLIC_PULSES, ph, fs=fs, repeat=0)
        out.append(_with_blebbistatin(tr))
    return out


def _with_blebbistatin(tr: Trial) -> Trial:
    return Trial(t=tr.t, l_mtc=tr.l_mtc, pulse_times=tr.pulse_times, name=tr.name, kind=tr.kind,
                 meta=tr.meta, blebbistatin=True)


def protocol_trials(params: Parameters, repeat: bool = True, fs: float = FS) -> list[Trial]:
    """Every trial of one animal's protocol, in the order of docs/experiment.md."""
    return (force_length_trials(params, fs) + force_frequency_trials(params, fs)
            + sinusoid_trials(params, fs) + metabolic_trials(params, repeat, fs))


def first_cycle(trial: Trial) -> tuple[float, float]:
    """The first movement cycle ``[t_m, t_m + 1/f]`` of a cyclic trial [s] (docs/model.md §7).

    ``t_m`` is ``meta["movement_start"]`` when recorded, else the first sample (the same
    rule as :func:`huxley_casadi.energetics.cycle_window`); ``f`` is ``meta["frequency"]``.
    """
    if "frequency" not in trial.meta:
        raise ValueError(f"trial {trial.name!r}: meta lacks 'frequency', needed for the first "
                         f"cycle")
    f = float(trial.meta["frequency"])
    t0 = float(trial.meta.get("movement_start", trial.t[0]))
    return t0, t0 + 1.0 / f


def cycle_mean(t: np.ndarray, y: np.ndarray, t0: float, t1: float) -> float:
    """Time average (1/(t1 − t0)) ∫ y dt over [t0, t1] of the sampled ``y`` [same unit].

    Trapezoidal on the samples inside the window, with values at ``t0`` and ``t1``
    interpolated linearly when they fall between samples (as
    :func:`huxley_casadi.energetics.cycle_features` does), so that the average is over
    exactly one period.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    eps = 1e-9 * max(1.0, t1 - t0)
    if not t[0] - eps <= t0 < t1 <= t[-1] + eps:
        raise ValueError(f"cycle [{t0:g}, {t1:g}] s is not within the samples "
                         f"[{t[0]:g}, {t[-1]:g}] s")
    m = (t >= t0 - eps) & (t <= t1 + eps)
    tc, yc = t[m], y[m]
    if tc.size == 0 or tc[0] > t0 + eps:
        tc, yc = np.insert(tc, 0, t0), np.insert(yc, 0, np.interp(t0, t, y))
    if tc[-1] < t1 - eps:
        tc, yc = np.append(tc, t1), np.append(yc, np.interp(t1, t, y))
    return float(np.sum(0.5 * (yc[1:] + yc[:-1]) * np.diff(tc)) / (t1 - t0))


def smooth_ramp(t, start: float, distance: float, speed: float, rise: float) -> np.ndarray:
    """Displacement [m] at ``t`` of a ramp of ``distance`` [m, signed] at ``speed`` [m/s,
    > 0] beginning at ``start`` [s], whose velocity rises from 0 to ``speed`` (and falls back
    to 0 at the end) along a raised cosine of duration ``rise`` [s].

    The length is C² (the acceleration is continuous), so the interpolating spline of its
    samples (:class:`~huxley_casadi.Trial`) follows it without overshoot, and a servomotor
    with finite acceleration can follow it. The ramp lasts ``|distance|/speed + rise``.
    """
    if not (speed > 0 and rise > 0):
        raise ValueError(f"ramp: speed {speed!r} m/s and rise {rise!r} s must be > 0")
    t = np.asarray(t, dtype=float)
    total = abs(distance) / speed + rise           # ramp duration [s]
    flat = total - 2.0 * rise                      # time at full speed [s]
    if flat < 0:
        raise ValueError(f"ramp: distance {distance!r} m is shorter than the speed-up and "
                         f"slow-down at {speed!r} m/s over {rise!r} s each")

    def up(tau):        # ∫₀^τ (1 − cos(π s / rise)) / 2 ds
        return 0.5 * tau - rise / (2.0 * np.pi) * np.sin(np.pi * tau / rise)

    tau = np.clip(t - start, 0.0, total)
    d = np.where(tau < rise, up(tau),
                 np.where(tau <= rise + flat, 0.5 * rise + (tau - rise),
                          0.5 * rise + flat + (0.5 * rise - up(np.maximum(total - tau, 0.0)))))
    return np.sign(distance) * speed * d


def ramp_trial(params: Parameters, name: str, kind: str, offset: float, distance: float,
               speed: float, rate: float, *, delay: float = 0.15, hold: float = 0.05,
               rise: float = 5e-3, fs: float = FS) -> Trial:
    """An isovelocity ramp during a tetanus: rest (``REST_BEFORE``) at
    ``l_MTC,opt + offset`` [m], a train at ``rate`` [Hz]; ``delay`` [s] after its first
    pulse the length moves by ``distance`` [m] (< 0: shortening) at ``speed`` [m/s]
    (:func:`smooth_ramp`), the train goes on ``hold`` [s] after the ramp, then
    ``REST_AFTER`` of relaxation. ``meta``: offset, distance, speed, pulse_rate, n_pulses,
    train_duration, movement_start."""
    ramp = abs(distance) / speed + rise
    train = delay + ramp + hold
    t = _times(REST_BEFORE + train + REST_AFTER, fs)
    t_m = REST_BEFORE + delay
    l = params.l_mtc_opt + offset + smooth_ramp(t, t_m, distance, speed, rise)
    n = int(round(train * rate))
    pulses = _train(REST_BEFORE, n, rate, fs)
    meta = dict(offset=offset, distance=distance, speed=speed, pulse_rate=rate, n_pulses=n,
                train_duration=train, movement_start=t_m)
    return Trial(t=t, l_mtc=l, pulse_times=pulses, name=name, kind=kind, meta=meta)


# ---------------------------------------------------------------------------------------
# a protocol as a CSV a rig can run (time, length, stimulus), and back
# ---------------------------------------------------------------------------------------
#: the columns of a protocol CSV
PROTOCOL_COLUMNS = ("trial", "kind", "t", "dl_mtc", "stim")
_META = "# meta "


def write_protocol_csv(path, trials, l_mtc_opt: float, pulse_width: float | None = None) -> None:
    """Write ``trials`` as one protocol CSV: a row per sample with the trial's name and
    kind, ``t`` [s], ``dl_mtc = l_MTC − l_MTC,opt`` [m] and ``stim`` (1 while a pulse of
    ``pulse_width`` [s], default docs/model.md §9's 4 ms, is on, else 0). Pulses must lie
    on samples (their rising edges are the pulses, :func:`read_protocol_csv`); each
    trial's conditions go on a ``# meta {json}`` comment line."""
    import csv
    import json
    from pathlib import Path

    pw = Parameters().pulse_width if pulse_width is None else float(pulse_width)
    lines = ["# huxley_casadi protocol: t [s] from the trial's start; dl_mtc [m] = l_MTC - "
             "l_MTC,opt; stim 1 while a stimulus pulse is on (rising edge = pulse)"]
    rows = []
    for tr in trials:
        fs = 1.0 / float(np.median(np.diff(tr.t)))
        k = np.round(np.asarray(tr.pulse_times) * fs)
        if np.any(np.abs(np.asarray(tr.pulse_times) * fs - k) > 1e-6):
            raise ValueError(f"trial {tr.name!r}: pulses off the sample grid cannot be "
                             f"written as a stimulus channel")
        gaps = np.diff(np.asarray(tr.pulse_times))
        if gaps.size and gaps.min() < pw + 1.5 / fs:
            raise ValueError(f"trial {tr.name!r}: pulses {gaps.min() * 1e3:.2f} ms apart merge "
                             f"in a stimulus channel of {pw * 1e3:g}-ms pulses")
        stim = tr.stim_at(tr.t, pw)
        lines.append(_META + json.dumps(dict(trial=tr.name, kind=tr.kind, **tr.meta)))
        rows += [(tr.name, tr.kind, f"{t:.6f}", f"{dl:.9e}", int(s))
                 for t, dl, s in zip(tr.t, tr.l_mtc - l_mtc_opt, stim)]
    path = Path(path)
    with path.open("w", newline="") as fh:
        fh.write("\n".join(lines) + "\n")
        w = csv.writer(fh)
        w.writerow(PROTOCOL_COLUMNS)
        w.writerows(rows)


def read_protocol_csv(path, l_mtc_opt: float) -> list[Trial]:
    """The trials of a protocol CSV (:func:`write_protocol_csv`) for a bundle whose
    l_MTC,opt is ``l_mtc_opt`` [m], in file order; pulses at the rising edges of ``stim``.
    A trial of kind ``unknown`` whose conditions are a ramp's (``distance`` and ``speed``
    on its ``# meta`` line, :func:`ramp_trial`) is read as kind ``ramp``, so that a
    protocol that labels its ramps ``unknown`` still records trials the dynamic fit uses.
    A malformed file raises ``ValueError`` naming the file, line and field."""
    import csv
    import json
    from pathlib import Path

    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ValueError(f"{path}: cannot read the protocol ({e.strerror or e})") from None
    meta: dict[str, dict] = {}
    body = []
    for i, ln in enumerate(text.splitlines(), 1):
        if ln.startswith(_META):
            try:
                m = json.loads(ln[len(_META):])
                meta[str(m.pop("trial"))] = m
            except (ValueError, KeyError, AttributeError):
                raise ValueError(f"{path}: line {i}: a '# meta' line that is not "
                                 f"JSON with a 'trial'") from None
        elif ln.strip() and not ln.lstrip().startswith("#"):
            body.append((i, ln))
    if not body:
        raise ValueError(f"{path}: no header and rows (expected {', '.join(PROTOCOL_COLUMNS)})")
    header = [h.strip() for h in next(csv.reader([body[0][1]]))]
    missing = [c for c in PROTOCOL_COLUMNS if c not in header]
    if missing:
        raise ValueError(f"{path}: column(s) {', '.join(missing)} missing (expected "
                         f"{', '.join(PROTOCOL_COLUMNS)})")
    col = {c: header.index(c) for c in PROTOCOL_COLUMNS}
    groups: dict[str, dict] = {}
    for (i, _), row in zip(body[1:], csv.reader(ln for _, ln in body[1:])):
        name = row[col["trial"]].strip()
        g = groups.setdefault(name, dict(kind=row[col["kind"]].strip(), t=[], dl=[], stim=[]))
        for key, c in (("t", "t"), ("dl", "dl_mtc"), ("stim", "stim")):
            try:
                g[key].append(float(row[col[c]]))
            except (ValueError, IndexError):
                raise ValueError(f"{path}: line {i}: trial {name!r}: field {c!r} is not a "
                                 f"number") from None
    out = []
    for name, g in groups.items():
        t, s = np.array(g["t"]), np.array(g["stim"]) >= 0.5
        rising = s & ~np.concatenate([[False], s[:-1]])
        m = {k: v for k, v in meta.get(name, {}).items() if k != "kind"}
        kind = g["kind"]
        if kind == "unknown" and {"distance", "speed"} <= set(m):
            kind = "ramp"
        try:
            out.append(Trial(t=t, l_mtc=l_mtc_opt + np.array(g["dl"]), pulse_times=t[rising],
                             name=name, kind=kind, meta=m))
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None
    return out


# ---------------------------------------------------------------------------------------
# a recording's lengths replaced by the motor's command (the protocol CSV)
# ---------------------------------------------------------------------------------------
#: RMS difference [m] between a recorded length and its command (after the offset) above
#: which the command is not the movement recorded (another trial of that name, another
#: protocol, a motor that does not follow): 10 µm, ten times the virtual lab's 12-bit
#: step over ±2 mm and three times the smoothing spline's largest error during a ramp
COMMAND_MISMATCH = 10e-6


def with_command_lengths(trials, path, *, animal="?") -> tuple[list[Trial], dict]:
    """``trials`` (a recording's) with the length of every trial that the protocol CSV
    ``path`` names replaced by its command, and a record of what was done.

    Why: a recorded motor position is quantised (12 bits over ±2 mm in the virtual lab)
    and is read through a smoothing spline, which is up to 3 µm off during a ramp's
    speed-up; in fast shortening, with the stiff series element, that is a force error of
    several noise levels and biases g2 (docs/design.md §4). The command is exact, so a
    replaced trial is interpolated, not smoothed (``smooth_length=False``). Its force,
    pulses, kind (``ramp`` where the recording says ``unknown`` and the protocol
    ``ramp``), conditions and sample times stay the recording's.

    The offset: the protocol's lengths are ``dl = l_MTC − l_MTC,opt`` about the rig's
    zero, which a recording does not state (l_MTC,opt is a parameter the fit estimates).
    ``l = dl + c`` with the one ``c`` [m] that matches the recorded lengths of all the
    replaced trials best in least squares (their mean difference): one offset, because the
    motor has one zero for the session; from every sample, so that the quantisation
    averages out (to well under a µm), and no parameter is needed.

    Checks (a ``ValueError`` of one line naming the file, animal, trial and field): a
    named trial's samples must be the recording's (the same count, each time within 1 %
    of a sampling interval); its recorded length must follow the command within
    :data:`COMMAND_MISMATCH` RMS; and at least one trial of the protocol must be in the
    recording. Protocol trials that the recording lacks are left out.

    The record: ``file``, ``sha256``, ``offset`` [m], ``trials`` (the names replaced) and
    ``rms_difference`` [m] per trial (recorded − command, after the offset).
    """
    from .records import file_sha256

    where = f"{path}: animal {animal}"
    recorded = list(trials)
    # (read about a recorded length, so that the Trial's check of SI metres applies)
    ref = float(np.median(np.concatenate([tr.l_mtc for tr in recorded]))) if recorded else 0.0
    command = {tr.name: tr for tr in read_protocol_csv(path, ref)}
    hits = [tr for tr in recorded if tr.name in command]
    if not hits:
        raise ValueError(f"{where}: none of the protocol's trials "
                         f"({', '.join(list(command)[:5])}{', …' if len(command) > 5 else ''}) "
                         f"is in the recording")
    for tr in hits:
        cmd = command[tr.name]
        if cmd.t.size != tr.t.size:
            raise ValueError(f"{where}: trial {tr.name!r}: field 't': {cmd.t.size} samples in "
                             f"the protocol, {tr.t.size} in the recording")
        tol = 0.01 * float(np.median(np.diff(tr.t)))
        bad = np.abs((cmd.t - cmd.t[0]) - (tr.t - tr.t[0])) > tol
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"{where}: trial {tr.name!r}: field 't': sample {i} at "
                             f"{cmd.t[i] - cmd.t[0]:.6g} s from the start in the protocol, "
                             f"{tr.t[i] - tr.t[0]:.6g} s in the recording")
    diff = np.concatenate([tr.l_mtc - (command[tr.name].l_mtc - ref) for tr in hits])
    c = float(np.mean(diff))
    out, rms = [], {}
    for tr in recorded:
        cmd = command.get(tr.name)
        if cmd is None:
            out.append(tr)
            continue
        l = (cmd.l_mtc - ref) + c
        rms[tr.name] = float(np.sqrt(np.mean((tr.l_mtc - l) ** 2)))
        if rms[tr.name] > COMMAND_MISMATCH:
            raise ValueError(f"{where}: trial {tr.name!r}: field 'l_mtc': the recorded length "
                             f"is {rms[tr.name] * 1e6:.3g} µm RMS off the command (at most "
                             f"{COMMAND_MISMATCH * 1e6:g} µm): not the movement recorded")
        kind = cmd.kind if tr.kind == "unknown" else tr.kind
        out.append(Trial(t=tr.t, l_mtc=l, pulse_times=tr.pulse_times, force=tr.force,
                         name=tr.name, kind=kind, meta=tr.meta, blebbistatin=tr.blebbistatin,
                         smooth_length=False))
    record = dict(file=str(path), sha256=file_sha256(path), offset=c,
                  trials=[tr.name for tr in hits], rms_difference=rms)
    return out, record
