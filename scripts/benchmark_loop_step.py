#!/usr/bin/env python
"""Benchmark of the two layouts of the collocation sensitivity step. Prints, never asserts.

``RadauStepper.sensitivity_step`` is one straight-line SX function whose compiled code
grows with the bond-length window; ``collocation_loop.LoopStepper`` computes the same step
with the per-point work in loops (docs/numerics.md, "The sensitivity step in loops"). For
the benchmark trial of scripts/benchmark_simulation.py (1 s of sinusoid, virtual animal
K) on the grid of spacing DXI: the time to build and compile each layout's step (a cold
cache for both), its time per trial (best of 5, compiled) and the largest relative
difference of the loop layout's outputs and sensitivities from the unrolled one's.

    python scripts/benchmark_loop_step.py [--animal K] [--dxi DXI] [--params f1,g2,...]
"""
import argparse
import os
import sys
import tempfile
import time

import numpy as np

import huxley_casadi as hc
from benchmark_trial import bench_trial
from huxley_casadi.collocation import RadauStepper
from huxley_casadi.collocation_loop import LoopStepper


def _best(F, *args, repeat=5):
    F(*args)
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        F(*args)
        ts.append(time.perf_counter() - t0)
    return min(ts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--animal", type=int, default=1)
    ap.add_argument("--dxi", type=float, default=hc.BondGrid().dxi,
                    help="bond-length grid spacing [h] (default %(default)s)")
    ap.add_argument("--params", default=",".join(hc.DYNAMIC),
                    help="the parameters of the sensitivities (default %(default)s)")
    ap.add_argument("--warm", action="store_true",
                    help="use the compile cache instead of a cold one")
    args = ap.parse_args(argv)
    if not args.warm:
        os.environ["HUXLEY_CASADI_CACHE"] = tempfile.mkdtemp(prefix="hc_cache_")
    from huxley_casadi.jit import compiled

    theta = tuple(args.params.split(","))
    p = hc.Parameters.virtual_animal(args.animal)
    tr = bench_trial(p)
    sim = hc.Simulator(tr, dxi=args.dxi)
    r = sim.run(p)
    ref = sim.stepper
    kw = dict(max_shift=ref.max_shift, outputs="force", iterations=ref.iterations,
              chord=ref.chord)
    X0 = ref.initial_state(r.l_ce[0] / p.l_ce_opt, r.gamma[0], p)
    XS0 = np.concatenate([X0, np.zeros(ref.n_state * len(theta))])
    U, pv, n = sim.Ustep, p.to_vector(), sim.Ustep.shape[1]
    print(f"# Sensitivity step layouts ({tr.name}, virtual animal {args.animal}, {n} steps, "
          f"Δξ = {args.dxi:g} h: window of {ref.N} points; d/d({', '.join(theta)}); "
          f"{'warm' if args.warm else 'cold'} compile cache)")
    ya = None
    for name, cls in (("unrolled (RadauStepper)", RadauStepper), ("loop (LoopStepper)", LoopStepper)):
        st = cls(ref.model, **kw)
        t0 = time.perf_counter()
        f = st.sensitivity_step(theta)
        tb = time.perf_counter() - t0
        t0 = time.perf_counter()
        fc = compiled(f)
        tc = time.perf_counter() - t0
        T = fc.mapaccum("traj", n)
        # the force and its derivatives (the other outputs are residuals and counters)
        k = len(st.output_names)
        yb = np.asarray(T(XS0, U, pv)[1])[[0, *range(k, k + len(theta))]]
        ya = yb if ya is None else ya
        rel = np.max(np.abs(ya - yb), axis=1) / (np.max(np.abs(ya), axis=1) + 1e-300)
        tt = _best(T, XS0, U, pv)
        print(f"{name}: build {tb:.1f} s, compile {tc:.1f} s, {tt * 1e3:.1f} ms per trial "
              f"({tt / n * 1e6:.0f} µs per step); largest relative difference of the force "
              f"and its derivatives from the unrolled layout's {np.max(rel):.2g}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
