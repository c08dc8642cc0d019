#!/usr/bin/env python
"""Compile cost of the joint fit's sensitivity steps on a grid: time, C size, gcc memory.

    python scripts/benchmark_compile.py [--dxi 0.025] [--data data/virtual_lab.h5]
        [--animal 1] [--cache DIR]

Builds the collocation sensitivity step of each sensitivity group of the joint problem
(problems/joint.py: ``SENS_GROUPS``) on the grid of spacing ``dxi`` [h] and compiles it
into an empty cache directory (``--cache``, default a new temporary one, so nothing is
re-used), printing per step: the SX build time, the size of the generated C and of its
longest function, the compile time and the peak memory of the compiler so far
(``getrusage(RUSAGE_CHILDREN)``). Run it on a quiet machine: compile times double beside
other jobs.
"""
from __future__ import annotations

import argparse
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dxi", type=float, default=0.025, help="grid spacing [h]")
    ap.add_argument("--data", default="data/virtual_lab.h5")
    ap.add_argument("--animal", default="1", help="whose first sinusoid trial sizes the window")
    ap.add_argument("--cache", default=None, help="compile cache directory (default: a new one)")
    args = ap.parse_args(argv)
    cache = Path(args.cache or tempfile.mkdtemp(prefix="huxley_compile_"))
    os.environ["HUXLEY_CASADI_CACHE"] = str(cache)     # read by jit.cache_dir() at each compile

    import casadi as ca
    import huxley_casadi as hc
    from huxley_casadi import collocation, io, jit
    from huxley_casadi.collocation_loop import LoopStepper
    from huxley_casadi.problems import joint as jp

    cc = jit.compiler()
    if cc is None:
        print("benchmark_compile: no C compiler found", file=sys.stderr)
        return 1
    animals = io.load_animals(args.data)
    animal = next((a for k, a in animals.items() if str(k) == str(args.animal)), None)
    if animal is None:
        print(f"{args.data}: no animal {args.animal}", file=sys.stderr)
        return 1
    tr = next(t for t in animal.trials if t.kind == "sinusoid")
    sim = hc.Simulator(tr, dxi=args.dxi)
    st = sim.sens_stepper
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.split("\n")[0]
    print(f"# compile cost of the sensitivity steps, grid Δξ = {args.dxi:g} h")
    print()
    if isinstance(st, LoopStepper):
        layout = "loop layout: collocation_loop.LoopStepper"
    else:
        layout = (f"unrolled layout, {'fused' if st.N <= collocation.SENS_FUSE_POINTS else 'split'} "
                  f"step, SENS_FUSE_POINTS {collocation.SENS_FUSE_POINTS}, SENS_DIRECTIONS "
                  f"{collocation.SENS_DIRECTIONS}")
    print(f"window {st.N} points ({layout}); flags {' '.join(jit.SMALL_CODE_FLAGS)} for C up "
          f"to {jit.SMALL_CODE_BYTES / 1e6:g} MB, else {' '.join(jit.DEFAULT_FLAGS)}; {version}; "
          f"CasADi {ca.__version__}; {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.2f} at start; cache {cache}")
    print()
    print("| parameters | SX build [s] | C [MB] | longest C function [lines] | compile [s] "
          "| compiler peak so far [GB] |")
    print("|---|---|---|---|---|---|")
    for theta in jp.SENS_GROUPS:
        t0 = time.perf_counter()
        f = st.sensitivity_step(tuple(theta))
        t_build = time.perf_counter() - t0
        cg = ca.CodeGenerator("step_code", {"with_header": False})
        cg.add(f)
        code = cg.dump()
        longest = jit.longest_function(code)
        t0 = time.perf_counter()
        jit.compiled(f)
        t_cc = time.perf_counter() - t0
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024 ** 2
        print(f"| {', '.join(theta)} | {t_build:.1f} | {len(code) / 1e6:.1f} | {longest} | "
              f"{t_cc:.0f} | {peak:.2f} |", flush=True)
    if args.cache is None:
        shutil.rmtree(cache, ignore_errors=True)
    print()
    print(f"(Python {platform.python_version()})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
