#!/usr/bin/env python
"""Benchmark of one animal's dynamic fit (docs/identification.md): prints, does not assert.

    python scripts/benchmark_identification.py [--data data/virtual_lab.h5] [--animal 1]
        [--starts 4] [--workers 2] [--evals 3]

Measures, on the animal's sinusoid and force-frequency trials with its static parameters
taken as known (the truth from the file's provenance when present, else a stage-1 fit):

* the time of one cost-and-gradient evaluation (all trials: simulations + forward
  sensitivities + residual and Jacobian), split into simulation and the rest;
* the time of a plain cost evaluation (simulations only), for comparison;
* stage 2 with ``--starts`` seeded Sobol starts on ``--workers`` processes: wall time, per
  start the IPOPT status, iterations, evaluations, and the split between evaluation
  (simulation) and IPOPT itself;
* peak memory (resident set) of this process and of the worker processes.
"""
from __future__ import annotations

import argparse
import resource
import sys
import time

import numpy as np


def peak_rss_mb(who) -> float:
    kb = resource.getrusage(who).ru_maxrss
    return kb / 1024.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="data/virtual_lab.h5")
    ap.add_argument("--animal", default="1")
    ap.add_argument("--starts", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--evals", type=int, default=3, help="repetitions of the timed evaluations")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--quiet", action="store_true", help="no per-iteration progress")
    ap.add_argument("--samples-per-step", type=int, default=1,
                    help="collocation steps over up to this many samples in the sensitivity "
                         "passes (LeastSquaresProblem.samples_per_step)")
    ap.add_argument("--no-fit", action="store_true", help="time the evaluations only")
    args = ap.parse_args(argv)

    import huxley_casadi as hc
    from huxley_casadi import estimation
    from huxley_casadi import io
    from huxley_casadi.problems import dynamic as dynamic_problem

    animals = io.load_animals(args.data)
    a = next(v for k, v in animals.items() if str(k) == args.animal)
    truth = io.read_provenance(args.data).get("truth", {}).get(str(a.id))
    if truth:
        P = hc.Parameters.from_dict({k: v for k, v in truth.items() if k in hc.Parameters.NAMES})
        src = "truth (provenance)"
    else:
        from huxley_casadi.problems import static as static_problem

        sp = static_problem.prepare(a.trials, a.fibre_length_rest, hc.Parameters().replace(
            **dynamic_problem.PRIOR), animal=a.id)
        P = estimation.fit(sp, static_problem.starts(sp, a.fibre_length_rest, 1, 0)).params
        src = "stage-1 fit"
    pb = dynamic_problem.prepare(a.trials, P, animal=a.id,
                                 samples_per_step=args.samples_per_step)
    n_sim = sum(tr.duration for tr in pb.trials)
    print(f"animal {a.id}: {len(pb.trials)} dynamic trials, {n_sim:.1f} s simulated, "
          f"{pb.residual.size} residuals; static parameters: {src}")

    t0 = time.perf_counter()
    wt = estimation.warm_up(pb)
    ev = estimation.Evaluator(pb)
    print(f"set-up: simulators and compiled steps {time.perf_counter() - t0:.1f} s "
          f"(warm-up {wt:.1f} s)")
    z = pb.space.to_z({n: getattr(P, n) for n in hc.DYNAMIC})
    rng = np.random.default_rng(0)
    t_cg, t_sim = [], []
    for k in range(args.evals):
        zk = z + 0.05 * rng.standard_normal(z.size)
        s0 = ev.stats["sim_time"]
        t1 = time.perf_counter()
        e = ev(zk)
        t_cg.append(time.perf_counter() - t1)
        t_sim.append(ev.stats["sim_time"] - s0)
        if not e.ok:
            print(f"  evaluation {k} failed: {e.message}")
    t_c = []
    for k in range(args.evals):
        t1 = time.perf_counter()
        Pk = pb.params(z + 0.05 * rng.standard_normal(z.size))
        for sim in ev.sims:
            sim.run(Pk)
        t_c.append(time.perf_counter() - t1)
    print(f"cost + gradient (+ Gauss–Newton Hessian) per evaluation: {np.median(t_cg):.2f} s "
          f"(simulation + sensitivities {np.median(t_sim):.2f} s; "
          f"{np.median(t_cg) / n_sim * 1e3:.0f} ms per simulated second)")
    print(f"cost alone (plain simulations): {np.median(t_c):.2f} s; ratio "
          f"{np.median(t_cg) / np.median(t_c):.1f}")
    if ev.stats["n_fd"]:
        print(f"  note: {ev.stats['n_fd']} trial evaluations fell back to finite differences")

    if args.no_fit:
        return 0
    starts = dynamic_problem.starts(pb, args.starts, args.seed)
    t1 = time.perf_counter()
    res = estimation.run_starts(pb, starts, workers=args.workers, progress=not args.quiet)
    wall = time.perf_counter() - t1
    print(f"\nstage 2, {args.starts} starts on {args.workers} worker process(es): {wall:.0f} s wall "
          f"({wall / 60:.1f} min)")
    print(f"{'start':>5} {'status':<28} {'iter':>4} {'evals':>5} {'RMSE %':>7} {'wall s':>7} "
          f"{'eval s':>7} {'sim s':>7} {'IPOPT s':>7} {'s/eval':>7}")
    for r in res:
        print(f"{r.index + 1:>5} {r.status:<28} {r.iterations:>4} {r.n_eval:>5} {r.rmse:7.3f} "
              f"{r.wall_time:7.0f} {r.eval_time:7.0f} {r.sim_time:7.0f} "
              f"{r.wall_time - r.eval_time:7.1f} {r.eval_time / max(r.n_eval, 1):7.1f}")
    ok = [r for r in res if r.accepted]
    if ok:
        b = min(ok, key=lambda r: r.cost)
        print("best: " + ", ".join(f"{n} = {b.values[n]:.4g} ({b.values[n] / getattr(P, n) - 1:+.1%})"
                                   if truth else f"{n} = {b.values[n]:.4g}" for n in hc.DYNAMIC))
    print(f"peak memory: this process {peak_rss_mb(resource.RUSAGE_SELF):.0f} MB, largest worker "
          f"{peak_rss_mb(resource.RUSAGE_CHILDREN):.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
