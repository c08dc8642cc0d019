#!/usr/bin/env python
"""RMSE_rel (Eqn 14) of identified parameters on each animal's dynamic trials, simulated
anew: a check that a change of the simulator does not move identification results
without running the identification (an hour of both cores for nine animals).

Run it with two versions of the package (e.g. a checkout of the previous commit on
PYTHONPATH) and compare the printed figures (``--out``: JSON). The simulators apply
``simulate``'s time-step control unless ``--no-control`` (or the package has none).

    python scripts/archive_rmse.py [--data data/virtual_lab.h5]
        [--params-dir results/study_nine_archive] [--animals 1 … 9] [--dxi 0.05]
        [--out results/archive_rmse.json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import huxley_casadi as hc
from huxley_casadi.cost import Eqn14Residual
from huxley_casadi.io import load_animals
from huxley_casadi.problems.dynamic import dynamic_trials


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=Path("data/virtual_lab.h5"))
    ap.add_argument("--params-dir", type=Path, default=Path("results/study_nine_archive"))
    ap.add_argument("--animals", type=int, nargs="+", default=list(range(1, 10)))
    ap.add_argument("--dxi", type=float, default=0.05)
    ap.add_argument("--out", type=Path, default=Path("results/archive_rmse.json"))
    ap.add_argument("--no-control", action="store_true",
                    help="without simulate()'s time-step control (a Simulator's default)")
    args = ap.parse_args(argv)
    control = {}
    if not args.no_control and hasattr(hc.simulation, "ATOL_FORCE"):
        control = dict(atol_force=hc.simulation.ATOL_FORCE, rtol_flux=hc.simulation.RTOL_FLUX)
    animals = load_animals(args.data)
    out = {"package": hc.__file__, "dxi": args.dxi, "control": control, "animals": {}}
    for k in args.animals:
        P = hc.Parameters.from_result(args.params_dir / f"animal_{k}.json")
        trs = dynamic_trials(animals[k].trials, f"animal {k}")
        res = Eqn14Residual([t.t for t in trs], [t.force for t in trs], P.F_max)
        t0 = time.perf_counter()
        forces, steps = [], 0
        for t in trs:
            sim = hc.Simulator(t, dxi=args.dxi, pulse_width=P.pulse_width, **control)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                forces.append(sim.run(P).force)
            steps += int(sim.grid.size - 1)
        rmse = res.rmse(forces)
        out["animals"][k] = dict(rmse_rel=rmse, steps=steps, wall=time.perf_counter() - t0,
                                 trials=len(trs))
        print(f"animal {k}: RMSE_rel {rmse:.6f} % over {len(trs)} dynamic trials, "
              f"{steps} steps, {time.perf_counter() - t0:.1f} s", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
