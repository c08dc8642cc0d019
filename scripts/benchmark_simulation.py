#!/usr/bin/env python
"""Benchmark of ``simulate`` (issue: core model, speed targets). Prints, never asserts.

The trial: 1 s of sinusoid, 0.5 mm at 2 Hz, concentric, 5 pulses per cycle at 100 Hz,
virtual animal 1, sampled at 2 kHz. Reported: build and compile times, wall time per
simulated second for collocation (compiled and in the CasADi VM) and IDAS, forward
sensitivities w.r.t. the six dynamic parameters, the number of states, and a plain scipy
``solve_ivp`` implementation of the same equations at the same accuracy, with ratios.

    python scripts/benchmark_simulation.py [--repeat 5] [--no-scipy] [--out FILE]
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

import huxley_casadi as hc
from benchmark_trial import bench_trial
from huxley_casadi import simulation
from huxley_casadi.collocation import RadauStepper


def reference_loop() -> float:
    """Wall time of a fixed pure-Python workload: machines differ by factors of 3-4 here."""
    t0 = time.perf_counter()
    s = 0
    for i in range(10_000_000):
        s += i
    return time.perf_counter() - t0


def reference_compiled(repeat: int = 5) -> float:
    """Nanoseconds per instruction of a fixed compiled SX kernel (gcc, the project's flags).

    The pure-Python loop does not track compiled code: it has run 1.25 s where it had
    run 0.99 s on the same host, while the compiled collocation step ran 2.3× faster. The kernel is
    what the step is made of — straight-line multiply–adds with erf and exp — so this is
    the figure to compare the step's times by across machines."""
    from huxley_casadi.jit import compiled

    x = ca.SX.sym("x", 64)
    y = x
    for _ in range(40):
        y = 0.5 * y + 0.3 * ca.erf(y) + 0.2 * ca.exp(-y * y)
    sx = ca.Function("reference_kernel", [x], [y])
    f = compiled(sx)
    F = f.mapaccum("reference_traj", 1000)
    x0 = np.linspace(-1.0, 1.0, 64)
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        F(x0)
        ts.append(time.perf_counter() - t0)
    return min(ts) / 1000 / sx.n_instructions() * 1e9


def truncated(tr: hc.Trial, duration: float) -> hc.Trial:
    """The first ``duration`` seconds of ``tr`` (for the slow scipy baseline)."""
    keep = tr.t <= tr.t[0] + duration + 1e-12
    return hc.Trial(t=tr.t[keep], l_mtc=tr.l_mtc[keep],
                    pulse_times=tr.pulse_times[tr.pulse_times < tr.t[keep][-1]],
                    name=f"{tr.name} (first {duration:g} s)")


def library_mb(fun: ca.Function) -> float:
    """Size [MB] of ``fun``'s compiled library in the cache (0 if it is not there)."""
    from huxley_casadi.jit import _Job
    so = _Job(fun).so
    return so.stat().st_size / 1e6 if so.exists() else 0.0


def best_of(f, repeat):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t0)
    return min(ts), float(np.median(ts)), out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-scipy", action="store_true", help="skip the (slow) scipy baseline")
    ap.add_argument("--scipy-duration", type=float, default=None, metavar="S",
                    help="simulate only the first S seconds with scipy (it takes minutes per "
                         "simulated second); its time is reported per simulated second "
                         "(default: the whole trial)")
    ap.add_argument("--out", type=Path, help="also write the report to this file")
    args = ap.parse_args(argv)
    p = hc.Parameters.virtual_animal(1)
    tr = bench_trial(p)
    T = tr.duration
    lines = [f"# Simulation benchmark (huxley_casadi {hc.__version__}, CasADi {ca.__version__}, "
             f"Python {platform.python_version()}, {os.cpu_count()} cores)",
             f"trial: {tr.name}, {T:.2f} s simulated, {tr.t.size} samples, animal 1",
             f"load average at start: {os.getloadavg()[0]:.2f} (other work on the machine "
             f"slows every figure below)",
             f"machine reference (to compare figures across machines): {reference_loop():.2f} s "
             f"for a pure-Python loop of 1e7 additions; {reference_compiled():.2f} ns per "
             f"instruction of a compiled SX kernel of multiply-adds, erf and exp", ""]

    def say(s=""):
        print(s, flush=True)
        lines.append(s)

    for s in lines:
        print(s)
    # build: symbolic model + step (SX), then compile (cold cache: a fresh directory)
    import tempfile
    cold = tempfile.mkdtemp(prefix="hc_cache_")
    old = os.environ.get("HUXLEY_CASADI_CACHE")
    os.environ["HUXLEY_CASADI_CACHE"] = cold
    simulation._stepper.cache_clear(), simulation._compiled_step.cache_clear()
    simulation._trajectory.cache_clear(), simulation._compiled_sens_step.cache_clear()
    simulation._sens_trajectory.cache_clear()
    t0 = time.perf_counter()
    stepper = simulation._stepper(hc.BondGrid().n_points, 0.05, -1.0, 63, "unrolled")
    stepper.step
    t_build = time.perf_counter() - t0
    # (the step is compiled on the first run, not when the Simulator is made)
    t0 = time.perf_counter()
    sim = hc.Simulator(tr)
    r = sim.run(p)
    t_compile = time.perf_counter() - t0
    say(f"model build (the step, layout {sim.layout!r}: "
        f"{type(stepper).__name__}, {stepper.iterations} Newton + {stepper.chord} chord "
        f"iterations): {t_build:.2f} s; compile (gcc, cold cache) and first run: "
        f"{t_compile:.2f} s, a {library_mb(stepper.step):.2f} MB library; later builds load "
        f"the cached library")
    t0 = time.perf_counter()
    hc.Simulator(tr)
    say(f"Simulator construction with a warm cache: {time.perf_counter() - t0:.3f} s")
    say("")
    tmin, tmed, r = best_of(lambda: sim.run(p), args.repeat)
    say(f"collocation (Radau IIA, moving window, compiled): {tmin / T * 1e3:.1f} ms per simulated s "
        f"(median {tmed / T * 1e3:.1f}); states {r.n_states} (window of {sim.model.N} points + γ + l_CE); "
        f"steps {r.stats['steps']} ({r.stats['newton_extra']} extra Newton iterations in all); "
        f"max residual {r.max_residual / p.F_max:.1e} F_max")
    # with the time-step control and the growth that simulate() applies by default
    # (docs/numerics.md, "Time step"): its first run finds the steps, later runs keep them
    for label, spp in (("", simulation.GROWN_SAMPLES), (", not grown", 1)):
        sim_c = hc.Simulator(tr, atol_force=simulation.ATOL_FORCE, rtol_flux=simulation.RTOL_FLUX,
                             samples_per_step=spp)
        t0 = time.perf_counter()
        sim_c.run(p)
        t_first = time.perf_counter() - t0
        tmin_c, tmed_c, r_c = best_of(lambda: sim_c.run(p), args.repeat)
        say(f"collocation with simulate()'s time-step control{label} (atol_force "
            f"{simulation.ATOL_FORCE:g}, rtol_flux {simulation.RTOL_FLUX:g}, samples_per_step "
            f"{spp}): {tmin_c / T * 1e3:.1f} ms per simulated s (median {tmed_c / T * 1e3:.1f}); "
            f"steps {r_c.stats['steps']}; its first run, finding the steps: "
            f"{t_first / T * 1e3:.1f} ms per simulated s; force against the uncontrolled run "
            f"{np.max(np.abs(r_c.force - r.force)) / p.F_max:.1e} F_max")
    tmin_s, tmed_s, _ = best_of(lambda: hc.simulate(p, tr), args.repeat)
    say(f"hc.simulate (a one-off: a new Simulator, its first run): {tmin_s / T * 1e3:.1f} ms "
        f"per simulated s (median {tmed_s / T * 1e3:.1f})")
    # the other layout, side by side: the unrolled straight-line SX step (its code grows
    # with the window; docs/numerics.md, "The plain step in loops")
    sim_u = hc.Simulator(tr, layout="unrolled")
    assert type(sim_u.stepper) is RadauStepper
    t0 = time.perf_counter()
    sim_u.run(p)
    t_u = time.perf_counter() - t0
    tmin_u, tmed_u, _ = best_of(lambda: sim_u.run(p), args.repeat)
    say(f"collocation, unrolled layout (RadauStepper: {sim_u.stepper.fused_instructions['radau']} "
        f"SX instructions, a {library_mb(sim_u.stepper.step):.2f} MB library; compile and first "
        f"run {t_u:.1f} s): {tmin_u / T * 1e3:.1f} ms per simulated s (median "
        f"{tmed_u / T * 1e3:.1f}); the default layout is {tmin_u / tmin:.2f}× faster")
    sim_vm = hc.Simulator(tr, jit=False)
    tmin_vm, _, _ = best_of(lambda: sim_vm.run(p), max(1, args.repeat // 2))
    say(f"collocation in the CasADi VM (no compile): {tmin_vm / T * 1e3:.1f} ms per simulated s "
        f"(compiling wins {tmin_vm / tmin:.1f}×)")
    sim_rf = hc.Simulator(tr, newton="rootfinder", jit=False)
    trf, _, _ = best_of(lambda: sim_rf.run(p), 1)
    say(f"collocation with CasADi rootfinder per step (first version): {trf / T * 1e3:.0f} ms per "
        f"simulated s (unrolled + pruned + compiled wins {trf / tmin:.0f}×)")
    sim.sensitivities(p, hc.DYNAMIC)           # compile the sensitivity step (cold)
    ts, tsm, (f, J) = best_of(lambda: sim.sensitivities(p, hc.DYNAMIC), args.repeat)
    ratio = ts / tmin
    fresh = hc.Simulator(tr)
    t0 = time.perf_counter()
    fresh.sensitivities(p, hc.DYNAMIC)
    t_first = time.perf_counter() - t0
    say(f"forward sensitivities w.r.t. {', '.join(hc.DYNAMIC)} (force and its 6 derivatives): "
        f"{ts / T * 1e3:.1f} ms per simulated s (median {tsm / T * 1e3:.1f}), {ratio:.1f}× a "
        f"simulation (target ≤ 5×); the first call of a new Simulator also runs the nominal "
        f"trajectory once to fix its substeps: {t_first / T * 1e3:.1f} ms")
    say("")
    t0 = time.perf_counter()
    si = hc.Simulator(tr, "idas", params_for_grid=p)
    t_ib = time.perf_counter() - t0
    ti, _, ri = best_of(lambda: si.run(p), 1)
    err = np.max(np.abs(ri.force - r.force)) / p.F_max
    say(f"IDAS (fixed grid covering the excursion, csparse, nonlin_conv_coeff 0.01): "
        f"{ti / T * 1e3:.0f} ms per simulated s; states {ri.n_states}; build {t_ib:.2f} s; "
        f"steps {ri.stats.get('nsteps')}; |F_IDAS − F_colloc| ≤ {err:.1e} F_max")
    if not args.no_scipy:
        from scipy_baseline import simulate_scipy
        ts_tr = tr if args.scipy_duration is None else truncated(tr, args.scipy_duration)
        Ts = ts_tr.duration
        t0 = time.perf_counter()
        fs_, info = simulate_scipy(p, ts_tr)
        tsp = (time.perf_counter() - t0) / Ts * T      # per simulated second, like the others
        err_s = np.max(np.abs(fs_ - ri.force[:fs_.size])) / p.F_max
        say(f"scipy solve_ivp (BDF, same grid as IDAS, l_CE by brentq in every RHS call; "
            f"{Ts:.2f} s simulated): {tsp / T:.1f} s per simulated s; {info['nfev']} RHS "
            f"evaluations; |F_scipy − F_IDAS| ≤ {err_s:.1e} F_max")
        say(f"ratio scipy / collocation: {tsp / tmin:.0f}× (target ≥ 50×)")
    say("")
    say(f"targets: ≤ 50 ms per simulated s → {tmin / T * 1e3:.1f} ms; sensitivities ≤ 5× → "
        f"{ratio:.1f}×")
    say(f"machine reference at the end: {reference_compiled():.2f} ns per instruction of the "
        f"compiled kernel, load average {os.getloadavg()[0]:.2f}")
    if old is None:
        os.environ.pop("HUXLEY_CASADI_CACHE", None)
    else:
        os.environ["HUXLEY_CASADI_CACHE"] = old
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
