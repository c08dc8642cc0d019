#!/usr/bin/env python
"""Demo: simulate a virtual animal's concentric and eccentric sinusoidal trials from the
shipped dataset and draw model against measurement, with the work loops.

    python scripts/demo.py [--data data/virtual_lab.h5] [--animal 1] [--out results/demo.png]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import huxley_casadi as hc  # noqa: E402
from huxley_casadi.cost import rmse_rel  # noqa: E402
from huxley_casadi.io import load_animals  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="data/virtual_lab.h5")
    ap.add_argument("--animal", type=int, default=1)
    ap.add_argument("--condition", default="sin_0.50mm_2Hz", help="trial name stem")
    ap.add_argument("--out", type=Path, default=Path("results/demo.png"))
    args = ap.parse_args(argv)
    animals = load_animals(args.data)
    animal = animals[args.animal]
    params = hc.Parameters.virtual_animal(args.animal)
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    for col, phase in enumerate(("con", "ecc")):
        trial = animal.trial(f"{args.condition}_{phase}")
        t0 = time.perf_counter()
        r = hc.simulate(params, trial)
        wall = time.perf_counter() - t0
        err = rmse_rel([trial.t], [r.force], [trial.force], params.F_max)
        print(f"animal {args.animal} {trial.name}: {trial.duration:.2f} s simulated in "
              f"{wall:.2f} s; RMSE_rel against the recording {err:.2f} % F_max")
        ax = axes[0, col]
        ax.plot(trial.t, trial.force * 1e3, color="0.6", lw=0.8, label="measured")
        ax.plot(r.t, r.force * 1e3, color="C0", label="model")
        for tp in trial.pulse_times:
            ax.axvline(tp, color="C3", lw=0.3, alpha=0.4)
        ax.set(title=f"{trial.name} (RMSE_rel {err:.1f} %)", xlabel="time [s]", ylabel="force [mN]")
        ax.legend(loc="upper right", fontsize=8)
        ax = axes[1, col]
        ax.plot(trial.l_mtc * 1e3, trial.force * 1e3, color="0.6", lw=0.8, label="measured")
        ax.plot(trial.l_mtc * 1e3, r.force * 1e3, color="C0", label="model")
        ax.set(title="work loop", xlabel="MTC length [mm]", ylabel="force [mN]")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"figure written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
