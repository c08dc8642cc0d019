#!/usr/bin/env python
"""Memory and time of the joint fit's Jacobian evaluations, grid after grid, in one process.

    python scripts/benchmark_memory.py --animal 2 [--data data/virtual_lab.h5]
        [--dxi 0.05,0.025] [--chunk N] [--result results/identification_joint/animal_2.json]

Builds the joint problem (problems/joint.py: every dynamic trial, both sensitivity groups)
on each grid spacing ``dxi`` [h] in turn and evaluates the residual and its Jacobian once,
as one iteration of an identify --joint fit does, without freeing the previous grid's
simulators (the fit's second pass runs in the process of the first). After each grid it
prints the process's resident memory and its peak (Linux /proc/self/status).

``--chunk`` sets ``simulation.steps.CHUNK_STEPS`` (steps per compiled-trajectory evaluation);
``--chunk 0`` integrates each trial in one ``mapaccum``, as before chunking. The point is
the joint first pass's values from ``--result`` if given, else the animal's truth from the
file's provenance.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np


def _memory() -> tuple[float, float]:
    """(resident, peak resident) [GB] of this process."""
    d = {}
    for ln in Path("/proc/self/status").read_text().splitlines():
        if ln.startswith(("VmRSS:", "VmHWM:")):
            k, v = ln.split(":")
            d[k] = int(v.split()[0]) / 1024 ** 2
    return d["VmRSS"], d["VmHWM"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--animal", required=True)
    ap.add_argument("--data", default="data/virtual_lab.h5")
    ap.add_argument("--dxi", default="0.05,0.025", help="grid spacings [h], comma-separated")
    ap.add_argument("--chunk", type=int, default=None,
                    help="steps per trajectory evaluation (0: a whole trial at once)")
    ap.add_argument("--result", default=None, help="animal_K.json of an identify --joint run")
    args = ap.parse_args(argv)
    if not Path("/proc/self/status").exists():
        print("benchmark_memory: needs Linux (/proc/self/status)", file=sys.stderr)
        return 1

    import casadi as ca
    import huxley_casadi as hc
    from huxley_casadi import io, simulation
    from huxley_casadi.estimation import Evaluator
    from huxley_casadi.problems import joint as jp

    if args.chunk is not None:
        simulation.steps.CHUNK_STEPS = args.chunk if args.chunk > 0 else 10 ** 12
    animals = io.load_animals(args.data)
    animal = next((a for k, a in animals.items() if str(k) == str(args.animal)), None)
    if animal is None:
        print(f"{args.data}: no animal {args.animal}", file=sys.stderr)
        return 1
    if args.result:
        d = json.loads(Path(args.result).read_text())
        joints = [r for r in d["rounds"] if str(r["stage"]).startswith("joint")]
        if not joints:
            print(f"{args.result}: no joint fit in the rounds", file=sys.stderr)
            return 1
        values, where = joints[0]["values"], f"joint first pass of {args.result}"
    else:
        prov = io.read_provenance(args.data)
        truth = prov.get("truth", {}).get(str(args.animal))
        if truth is None:
            print(f"{args.data}: no truth for animal {args.animal}; give --result",
                  file=sys.stderr)
            return 1
        values = {n: truth[n] for n in jp.NAMES}
        where = "the truth"
    base = hc.Parameters().replace(**values)
    base = base.replace(l_pee_slack=base.l_ce_opt)
    chunk = simulation.steps.CHUNK_STEPS
    print(f"# memory of the joint fit's Jacobian evaluations, animal {args.animal}")
    print()
    print(f"at {where}; {len(animal.trials)} trials; chunk "
          f"{'whole trial' if chunk >= 10 ** 12 else f'{chunk} steps'}; CasADi "
          f"{ca.__version__}, Python {platform.python_version()}, {platform.machine()}")
    print()
    print("| grid Δξ [h] | residual rows × parameters | evaluation [s] | resident after [GB] "
          "| peak so far [GB] |")
    print("|---|---|---|---|---|")
    r0, _ = _memory()
    print(f"| (start) | | | {r0:.2f} | |", flush=True)
    for dxi in (float(x) for x in args.dxi.split(",")):
        pb = jp.prepare(animal.trials, animal.fibre_length_rest, base, animal=args.animal,
                        dxi=dxi)
        z = np.asarray(pb.space.to_z(values))
        t0 = time.perf_counter()
        e = Evaluator(pb)(z, jacobian=True)
        dt = time.perf_counter() - t0
        if not e.ok:
            print(f"animal {args.animal}, grid {dxi:g} h: evaluation failed: {e.message}",
                  file=sys.stderr)
            return 1
        rss, peak = _memory()
        print(f"| {dxi:g} | {e.J.shape[0]} × {e.J.shape[1]} | {dt:.1f} | {rss:.2f} | "
              f"{peak:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
