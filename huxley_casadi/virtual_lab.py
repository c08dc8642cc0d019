"""The virtual laboratory: docs/experiment.md's protocol simulated for the nine virtual animals.

Each trial of :mod:`huxley_casadi.protocol` is simulated with the animal's truth
parameters at the *exact* length; the measurement model of docs/experiment.md then makes the
recording:

* force: white noise of ``FORCE_NOISE`` × F_max (0.3 %), then 12-bit quantisation over
  the ±50 mN transducer range;
* length: 12-bit quantisation over the ±2 mm motor range, centred on l_MTC,opt (the
  motor's zero is placed at the optimum length); the stimulus is exact;
* metabolic power: the model's prediction over the first cycle (docs/model.md §7)
  ``P̄ = r_F (c1 J̄1 + c2 J̄2) + c3 γ̄`` plus N(0, 1.5 W kg⁻¹), with ``r_F ~ U(0.6, 0.8)``
  drawn per trial (also for blebbistatin trials, where it multiplies J̄1 = J̄2 = 0);
* after blebbistatin the simulation has no cross-bridge force (``Trial.blebbistatin``).

The concentric (0.25 mm, 2 Hz) metabolic trial is repeated in 7 of the 9 animals: all
but :data:`ANIMALS_WITHOUT_REPEAT`.

The common factor for c1 and c2 (docs/experiment.md, "Energetics") is determined from one
noise-free pass: the prediction is linear in it, so with ``r_F`` at its mean 0.7,

    factor = (P_target − mean_k c3 γ̄_k) / (0.7 · mean_k (c1,k J̄1,k + c2,k J̄2,k))

over the nine animals' concentric (0.25 mm, 2 Hz) trials, with the published c1, c2
(:func:`~huxley_casadi.parameter_sets.lemaire2025.virtual_animal` with factor 1), and
rounded to 4 significant digits. The cross-bridge fluxes do not depend on c1, c2, c3, so
the simulations serve both the calibration and the recordings.

Truth simulations use the package's default integrator and options. Should a solve fail,
the trial is simulated again on a 2, 4 or 8 times finer time grid and read at the
recorded samples; the refinement is recorded (``/provenance/truth/<id>/
time_grid_refinement``) and reported.

Random numbers: one ``numpy.random.Generator`` (PCG64) per trial, seeded by
``SeedSequence(seed, spawn_key=(animal, crc32(trial name)))``; every trial's stream is
therefore the same whichever subset of animals and trials is generated. Within a trial
the draws are, in order: the force noise, then (metabolic trials) ``r_F`` and the power
noise.
"""
from __future__ import annotations

import dataclasses
import fnmatch
import sys
import time
import warnings
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import casadi
import h5py
import numpy as np

from . import protocol
from .io import Animal, DataError, write_animals
from ._version import MODEL_REVISION, __version__
from .parameter_sets import lemaire2025
from .parameters import Parameters
from .simulation import SimulationError, SimulationResult, simulate
from .trial import Trial

#: bump when the generated data change for the same seed
GENERATOR_VERSION = "1"
DEFAULT_SEED = 20250228
ANIMALS = lemaire2025.ANIMALS
#: animals without the repeated concentric (0.25 mm, 2 Hz) trial ("7 of the 9")
ANIMALS_WITHOUT_REPEAT = (8, 9)
TEMPERATURE = 32.0                 # °C

FORCE_NOISE = 0.003                #: force noise s.d. as a fraction of F_max
FORCE_RANGE = 50e-3                #: transducer range ± [N]
LENGTH_RANGE = 2e-3                #: motor range ± [m] about l_MTC,opt
ADC_BITS = 12
POWER_NOISE = 1.5                  #: metabolic power noise s.d. [W/kg]
R_F_RANGE = (0.6, 0.8)             #: force-decline ratio, uniform per trial
TARGET_POWER = 20.0                #: mean concentric (0.25 mm, 2 Hz) power [W/kg]
POWER_RANGE = (5.0, 40.0)          #: every virtual metabolic power must lie here [W/kg]
FACTOR_DIGITS = 4                  #: significant digits of the c1/c2 factor
REFERENCE_TRIAL = "met_0.25mm_2Hz_con"


# ---------------------------------------------------------------------------------------
# the measurement model
# ---------------------------------------------------------------------------------------
def quantise(x, lo: float, hi: float, bits: int = ADC_BITS) -> np.ndarray:
    """An A/D converter: ``2**bits`` levels ``lo + k (hi − lo) / 2**bits``, saturating."""
    step = (hi - lo) / 2 ** bits
    code = np.clip(np.round((np.asarray(x, dtype=float) - lo) / step), 0, 2 ** bits - 1)
    return lo + code * step


def trial_rng(seed: int, animal: int, name: str) -> np.random.Generator:
    """The random stream of one trial (independent of which subset is generated)."""
    ss = np.random.SeedSequence(seed, spawn_key=(int(animal), zlib.crc32(name.encode())))
    return np.random.Generator(np.random.PCG64(ss))


def measured_force(force: np.ndarray, F_max: float, rng: np.random.Generator) -> np.ndarray:
    """Transducer output: white noise of 0.3 % F_max, then 12 bits over ±50 mN [N]."""
    noisy = force + rng.normal(0.0, FORCE_NOISE * F_max, size=force.shape)
    return quantise(noisy, -FORCE_RANGE, FORCE_RANGE)


def measured_length(l_mtc: np.ndarray, l_mtc_opt: float) -> np.ndarray:
    """Motor position: 12 bits over ±2 mm about l_MTC,opt [m]."""
    return quantise(l_mtc, l_mtc_opt - LENGTH_RANGE, l_mtc_opt + LENGTH_RANGE)


@dataclass(frozen=True)
class FirstCycle:
    """Time averages over the first cycle of a metabolic trial (docs/model.md §7), from the
    sampled rates (trapezoidal). The shipped recording's c1/c2 factor and oxygen
    consumptions are defined with these means; the energetics fits use the integrals the
    integrator computes (``int_j1``, ``int_j2``, ``int_gamma``), which differ from these by
    up to 0.5 % on the metabolic trials of the large-g2 animals (docs/numerics.md)."""

    j1: float       # J̄1 [1/s]
    j2: float       # J̄2 [1/s]
    gamma: float    # γ̄ [-]

    @classmethod
    def of(cls, result: SimulationResult, trial: Trial) -> "FirstCycle":
        t0, t1 = protocol.first_cycle(trial)
        m = lambda y: protocol.cycle_mean(result.t, y, t0, t1)  # noqa: E731
        return cls(m(result.j1), m(result.j2), m(result.gamma))

    def power(self, params: Parameters, r_F: float) -> float:
        """P̄_pred = r_F (c1 J̄1 + c2 J̄2) + c3 γ̄ [W/kg] (docs/model.md §7)."""
        return r_F * (params.c1 * self.j1 + params.c2 * self.j2) + params.c3 * self.gamma


def published(k: int) -> Parameters:
    """Virtual animal k with the published c1, c2 (factor 1)."""
    return Parameters(**lemaire2025.virtual_animal(k, c12_factor=1.0))


def truth(k: int, c12_factor: float) -> Parameters:
    """Virtual animal k with c1, c2 scaled by the common factor."""
    return Parameters(**lemaire2025.virtual_animal(k, c12_factor=c12_factor))


def solve_c12_factor(cycles: dict[int, FirstCycle], target: float = TARGET_POWER,
                     r_F: float = float(np.mean(R_F_RANGE))) -> float:
    """The common c1/c2 factor making the mean noise-free reference power ``target``.

    ``cycles`` maps each animal to its reference-trial :class:`FirstCycle`; the result
    is rounded to :data:`FACTOR_DIGITS` significant digits.
    """
    act = np.mean([published(k).c3 * c.gamma for k, c in cycles.items()])
    cb = np.mean([published(k).c1 * c.j1 + published(k).c2 * c.j2 for k, c in cycles.items()])
    if not cb > 0:
        raise ValueError("reference trials have no cross-bridge flux: the factor is undefined")
    factor = (target - act) / (r_F * cb)
    if not factor > 0:
        raise ValueError(f"activation alone gives {act:.3g} W/kg ≥ the target {target} W/kg")
    return float(f"{factor:.{FACTOR_DIGITS}g}")


# ---------------------------------------------------------------------------------------
# generation
# ---------------------------------------------------------------------------------------
@dataclass
class LabSummary:
    """What a generation did: the factor, the powers, the range check, the run time."""

    path: str
    seed: int
    c12_factor: float
    n_trials: int
    simulated_time: float                       # [s] of trials
    run_time: float                             # wall [s]
    powers: dict[tuple[int, str], float] = field(default_factory=dict)   # measured
    predicted: dict[tuple[int, str], float] = field(default_factory=dict)  # noise-free
    out_of_range: list[tuple[int, str, float]] = field(default_factory=list)
    refined: dict[tuple[int, str], int] = field(default_factory=dict)
    reference_mean: float | None = None         # calibration check [W/kg]

    def condition_means(self) -> dict[str, float]:
        """Mean measured power per condition (repeats pooled with their condition)."""
        groups: dict[str, list[float]] = {}
        for (_, name), p in self.powers.items():
            groups.setdefault(name.removesuffix("_r1"), []).append(p)
        return {c: float(np.mean(v)) for c, v in groups.items()}

    def __str__(self) -> str:
        lines = [f"{self.path}: {self.n_trials} trials, {self.simulated_time:.1f} s simulated, "
                 f"run time {self.run_time:.1f} s",
                 f"c1/c2 factor: {self.c12_factor!r}"]
        for c, p in self.condition_means().items():
            lines.append(f"  mean measured power {c:28s} {p:7.2f} W/kg")
        if self.reference_mean is not None:
            lines.append(f"  mean noise-free {REFERENCE_TRIAL} power of the nine animals at "
                         f"r_F = {np.mean(R_F_RANGE):g}: {self.reference_mean:.3f} W/kg")
        if self.refined:
            lines.append(f"{len(self.refined)} trial(s) simulated on a refined time grid: " +
                         ", ".join(f"{k}/{n} ×{r}" for (k, n), r in self.refined.items()))
        if self.out_of_range:
            lines.append(f"WARNING: {len(self.out_of_range)} metabolic power(s) outside "
                         f"{POWER_RANGE[0]:g}–{POWER_RANGE[1]:g} W/kg:")
            lines += [f"  animal {k} {n}: {p:.2f} W/kg" for k, n, p in self.out_of_range]
        else:
            lines.append(f"every metabolic power lies within {POWER_RANGE[0]:g}–"
                         f"{POWER_RANGE[1]:g} W/kg")
        return "\n".join(lines)


class _Progress:
    """One line per trial (or a rewritten line on a terminal) with elapsed time and ETA."""

    def __init__(self, total_sim: float, n: int, stream=None, enabled: bool = True):
        self.total, self.n, self.done, self.i = total_sim, n, 0.0, 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self.t0 = time.perf_counter()

    def step(self, label: str, sim_seconds: float):
        self.i += 1
        self.done += sim_seconds
        if not self.enabled:
            return
        el = time.perf_counter() - self.t0
        eta = el / self.done * (self.total - self.done) if self.done > 0 else float("nan")
        msg = (f"[{self.i:3d}/{self.n}] {label:38s} elapsed {_hms(el)}  ETA {_hms(eta)}")
        self.stream.write(("\r" + msg + "\033[K") if self.tty else msg + "\n")
        self.stream.flush()

    def close(self):
        if self.enabled and self.tty:
            self.stream.write("\n")


def _hms(s: float) -> str:
    if not np.isfinite(s):
        return "--:--"
    m, s = divmod(int(round(s)), 60)
    return f"{m}:{s:02d}"


def select_trials(params: Parameters, k: int, patterns: Sequence[str] | None) -> list[Trial]:
    """Animal k's protocol trials, filtered by fnmatch ``patterns`` (None: all)."""
    trials = protocol.protocol_trials(params, repeat=k not in ANIMALS_WITHOUT_REPEAT)
    if patterns:
        trials = [tr for tr in trials if any(fnmatch.fnmatchcase(tr.name, p) for p in patterns)]
    return trials


#: time-grid refinements tried in turn when a truth simulation fails
REFINEMENTS = (1, 2, 4, 8)


def _protocol_trial(P: Parameters, k: int, name: str, fs: float) -> Trial | None:
    """The protocol trial ``name`` on a grid of rate ``fs``; None for a trial that is not
    in the protocol (one read from a protocol CSV: its samples are all there is)."""
    trs = protocol.protocol_trials(P, repeat=k not in ANIMALS_WITHOUT_REPEAT, fs=fs)
    return next((tr for tr in trs if tr.name == name), None)


def _subsample(result: SimulationResult, r: int, n: int) -> SimulationResult:
    """The first ``n`` of every r-th sample of a simulation on an r-times finer grid."""
    m = result.t.size
    return dataclasses.replace(result, **{
        f.name: getattr(result, f.name)[..., ::r][..., :n] for f in dataclasses.fields(result)
        if isinstance(getattr(result, f.name), np.ndarray)
        and getattr(result, f.name).shape[-1:] == (m,)})


#: the time steps of the truth simulations: one step per sample interval, no step control
#: (docs/numerics.md, "Time step: error estimate and control"). The shipped recording was
#: generated so and regenerates bit for bit from its seed; controlled steps move its forces
#: by up to 3e-4 F_max, below the force noise but enough to flip quantisation levels.
UNCONTROLLED = {"collocation": dict(atol_force=None, rtol_flux=None)}


def _simulate(params: Parameters, trial: Trial, k: int, method: str,
              log=None) -> tuple[SimulationResult, int]:
    """The truth simulation of a protocol trial on its samples, and the refinement used.

    When a solve fails, the same trial is rebuilt on a 2, 4, 8 times finer time grid
    (:data:`REFINEMENTS`; the sample times of the recording are a subset of it, bitwise)
    and the outputs are read at the recorded samples: smaller steps help the integrator
    through the fast slack take-up of a stimulated slack bundle.
    """
    log = log or (lambda msg: print(msg, file=sys.stderr))
    last = None
    for r in REFINEMENTS:
        tr = trial if r == 1 else _protocol_trial(params, k, trial.name, protocol.FS * r)
        if tr is None:      # (a trial from a protocol CSV: no finer grid to try)
            raise SimulationError(f"animal {k}: {last}")
        if r > 1 and not np.array_equal(tr.t[::r][:trial.t.size], trial.t):
            raise RuntimeError(f"trial {trial.name!r}: refined grid misses the samples")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                res = simulate(params, tr, method=method, **UNCONTROLLED.get(method, {}))
            except SimulationError as e:
                last = e
                log(f"animal {k}: {e}; retrying on a finer time grid")
                continue
        for w in caught:
            log(f"animal {k}: {w.message}")
        return (res if r == 1 else _subsample(res, r, trial.t.size)), r
    raise SimulationError(f"animal {k}: {last} (also with time grids refined up to "
                          f"{REFINEMENTS[-1]}×)")


def reference_cycle(k: int, method: str = "collocation") -> FirstCycle:
    """First-cycle averages of animal k's concentric (0.25 mm, 2 Hz) trial (noise-free)."""
    P = published(k)
    tr = next(t for t in protocol.metabolic_trials(P) if t.name == REFERENCE_TRIAL)
    return FirstCycle.of(_simulate(P, tr, k, method)[0], tr)


def calibrate(*, method: str = "collocation", progress: bool = True,
              stream=None) -> tuple[float, float]:
    """Determine the c1/c2 factor alone: (factor, resulting mean reference power [W/kg])."""
    dur = protocol.HOLD_BEFORE + protocol.N_CYCLES / protocol.REFERENCE[1]
    prog = _Progress(dur * len(ANIMALS), len(ANIMALS), stream, progress)
    cycles = {}
    for k in ANIMALS:
        cycles[k] = reference_cycle(k, method)
        prog.step(f"animal {k} {REFERENCE_TRIAL} (calibration)", dur)
    prog.close()
    factor = solve_c12_factor(cycles)
    r_F = float(np.mean(R_F_RANGE))
    return factor, float(np.mean([c.power(truth(k, factor), r_F) for k, c in cycles.items()]))


def generate(out, *, seed: int = DEFAULT_SEED, animals: Iterable[int] = ANIMALS,
             trials: Sequence[str] | None = None, c12_factor: float | None = None,
             force: bool = False, method: str = "collocation", progress: bool = True,
             stream=None, protocol_file=None) -> LabSummary:
    """Generate the virtual-lab recording ``out`` (HDF5) and return its :class:`LabSummary`.

    Parameters
    ----------
    out : the HDF5 file to write (atomically; an existing file needs ``force``).
    seed : the root seed (recorded).
    animals : virtual animals to include (1…9).
    trials : fnmatch patterns of trial names to include (None: the whole protocol).
    c12_factor : the common c1/c2 factor; None determines it from the nine animals'
        reference trials (simulating those not generated anyway). Give the shipped file's
        factor to regenerate a subset of it identically.
    method : integrator of the truth simulations.
    protocol_file : a protocol CSV (:func:`huxley_casadi.protocol.read_protocol_csv`, e.g.
        the trials ``huxley-casadi design`` recommends): its trials are added to each
        animal's selected ones, placed at the animal's l_MTC,opt, and measured the same
        way (their random streams are keyed by their names like any trial's). A failed
        solve of such a trial is not retried on a finer grid (it has no finer samples).
    """
    t_start = time.perf_counter()
    out = Path(out)
    if out.exists() and not force:
        raise DataError(f"{out}: file exists; use --force (force=True) to overwrite it")
    animals = [int(k) for k in animals]
    for k in animals:
        if k not in ANIMALS:
            raise DataError(f"animal {k}: the virtual animals are 1..9")
    plan = {k: select_trials(published(k), k, trials) for k in animals}
    if protocol_file is not None:
        for k in animals:
            try:
                extra = protocol.read_protocol_csv(protocol_file, published(k).l_mtc_opt)
            except ValueError as e:
                raise DataError(str(e)) from None
            names = {tr.name for tr in plan[k]}
            clash = [tr.name for tr in extra if tr.name in names]
            if clash:
                raise DataError(f"{protocol_file}: trial {clash[0]!r} is also a selected "
                                f"protocol trial of animal {k}; rename it")
            plan[k] = plan[k] + extra
    for k, trs in plan.items():
        # the file must pass the checker: an animal needs its force–length trials
        if not any(tr.kind == "force_length" for tr in trs):
            raise DataError(f"animal {k}: the trials selected by {' '.join(trials or [])!r} "
                            f"include no force_length trial (a recording needs one; add e.g. "
                            f"'fl_0.00mm')")
    calib = [] if c12_factor is not None else \
        [k for k in ANIMALS if not any(tr.name == REFERENCE_TRIAL for tr in plan.get(k, []))]
    ref_duration = protocol.HOLD_BEFORE + protocol.N_CYCLES / protocol.REFERENCE[1]
    total = sum(tr.duration for v in plan.values() for tr in v) + len(calib) * ref_duration
    prog = _Progress(total, sum(map(len, plan.values())) + len(calib), stream, progress)

    # 1. truth simulations (exact lengths, published c1/c2: the outputs do not depend on c)
    results: dict[int, list[tuple[Trial, SimulationResult]]] = {}
    cycles: dict[tuple[int, str], FirstCycle] = {}
    refined: dict[tuple[int, str], int] = {}
    for k, trs in plan.items():
        P = published(k)
        results[k] = []
        for tr in trs:
            r, refine = _simulate(P, tr, k, method)
            if refine > 1:
                refined[(k, tr.name)] = refine
            results[k].append((tr, r))
            if tr.kind == "metabolic":
                cycles[(k, tr.name)] = FirstCycle.of(r, tr)
            prog.step(f"animal {k} {tr.name}", tr.duration)
    for k in calib:
        cycles[(k, REFERENCE_TRIAL)] = reference_cycle(k, method)
        prog.step(f"animal {k} {REFERENCE_TRIAL} (calibration)", ref_duration)
    prog.close()

    # 2. the common c1/c2 factor
    if c12_factor is None:
        c12_factor = solve_c12_factor({k: cycles[(k, REFERENCE_TRIAL)] for k in ANIMALS})
    c12_factor = float(c12_factor)
    ref_cycles = {k: cycles.get((k, REFERENCE_TRIAL)) for k in ANIMALS}

    # 3. the measurement model
    summary = LabSummary(path=str(out), seed=seed, c12_factor=c12_factor,
                         n_trials=sum(map(len, plan.values())), simulated_time=0.0, run_time=0.0,
                         refined=refined)
    lab_animals, truth_tree = [], {}
    for k, pairs in results.items():
        P = truth(k, c12_factor)
        rec, fc_tree = [], {}
        for tr, r in pairs:
            rng = trial_rng(seed, k, tr.name)
            F = measured_force(r.force, P.F_max, rng)
            meta = dict(tr.meta)
            if tr.kind == "metabolic":
                fc = cycles[(k, tr.name)]
                r_F = float(rng.uniform(*R_F_RANGE))
                p_pred = fc.power(P, r_F)
                p_met = p_pred + float(rng.normal(0.0, POWER_NOISE))
                meta.update(p_met=p_met, r_F=r_F)
                summary.powers[(k, tr.name)] = p_met
                summary.predicted[(k, tr.name)] = p_pred
                if not POWER_RANGE[0] <= p_met <= POWER_RANGE[1]:
                    summary.out_of_range.append((k, tr.name, p_met))
                fc_tree[tr.name] = dict(j1_mean=fc.j1, j2_mean=fc.j2, gamma_mean=fc.gamma,
                                        p_pred=p_pred,
                                        units=dict(j1_mean="1/s", j2_mean="1/s",
                                                   gamma_mean="1", p_pred="W/kg"))
            rec.append(Trial(t=tr.t, l_mtc=measured_length(tr.l_mtc, P.l_mtc_opt),
                             pulse_times=tr.pulse_times, force=F, name=tr.name, kind=tr.kind,
                             meta=meta, blebbistatin=tr.blebbistatin))
            summary.simulated_time += tr.duration
        lab_animals.append(Animal(id=k, mass=P.mass,
                                  fibre_length_rest=lemaire2025.fibre_length_at_rest(k),
                                  temperature=TEMPERATURE,
                                  notes=f"virtual animal {k} (docs/experiment.md), generated by "
                                        f"huxley_casadi.virtual_lab {GENERATOR_VERSION}",
                                  trials=rec))
        tt = dict(P.to_dict())
        tt["units"] = {n: Parameters.unit(n) for n in Parameters.NAMES}
        if fc_tree:
            tt["first_cycle"] = fc_tree
        ref_k = {n: r for (kk, n), r in refined.items() if kk == k}
        if ref_k:
            tt["time_grid_refinement"] = ref_k
        truth_tree[str(k)] = tt

    if all(ref_cycles.values()):
        r_cal = float(np.mean(R_F_RANGE))
        summary.reference_mean = float(np.mean(
            [c.power(truth(k, c12_factor), r_cal) for k, c in ref_cycles.items()]))
    summary.run_time = time.perf_counter() - t_start
    provenance = dict(
        generator="huxley_casadi.virtual_lab", generator_version=GENERATOR_VERSION,
        package_version=__version__, model_revision=MODEL_REVISION,
        casadi_version=casadi.__version__,
        numpy_version=np.__version__, h5py_version=h5py.__version__,
        seed=int(seed), bit_generator="PCG64",
        streams="SeedSequence(seed, spawn_key=(animal, zlib.crc32(trial name)))",
        simulation_method=method, sampling_rate=protocol.FS,
        c12_factor=c12_factor, c12_target_power=TARGET_POWER,
        c12_r_F=float(np.mean(R_F_RANGE)), c12_reference_trial=REFERENCE_TRIAL,
        force_noise_rel=FORCE_NOISE, force_range=FORCE_RANGE, length_range=LENGTH_RANGE,
        adc_bits=ADC_BITS, power_noise=POWER_NOISE, r_F_low=R_F_RANGE[0],
        r_F_high=R_F_RANGE[1], power_range_low=POWER_RANGE[0],
        power_range_high=POWER_RANGE[1], power_range_ok=not summary.out_of_range,
        animals_without_repeat=",".join(map(str, ANIMALS_WITHOUT_REPEAT)),
        trial_patterns=",".join(trials) if trials else "*",
        protocol_file="" if protocol_file is None else str(protocol_file),
        run_time=summary.run_time,
        units=dict(sampling_rate="Hz", c12_target_power="W/kg", force_range="N",
                   length_range="m", power_noise="W/kg", power_range_low="W/kg",
                   power_range_high="W/kg", run_time="s", c12_factor="1"),
        truth=truth_tree,
    )
    write_animals(out, lab_animals, force=force, provenance=provenance)
    summary.run_time = time.perf_counter() - t_start
    return summary
