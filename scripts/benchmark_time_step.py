#!/usr/bin/env python
"""Time-step accuracy of the collocation simulator, for force and energetics
(docs/numerics.md, "Time step"; docs/grid_convergence.md). Prints a table and writes it to
results/time_step.md (and the rows as JSON next to it).

For every virtual animal and one trial of every kind of the protocol (docs/experiment.md):
an isometric train (force–frequency, 150 Hz), the slack-tendon unloading (force–length at
−1 mm), the concentric and the eccentric 2-Hz metabolic sinusoid, the fast 4-Hz concentric
sinusoid (0.25 mm) and the 3-Hz eccentric sinusoid of 0.5 mm (cyclic trials cut to their
first movement cycle, as the energetics simulates them: energetics.first_cycle). Each is
run at the default steps (``simulate``'s: controlled, grown over up to
``simulation.GROWN_SAMPLES`` sample intervals where the estimate allows) and with the steps
of every sample interval cut into 4 (the 4×-finer reference), and with ``--idas`` by IDAS:

* force error: max |F − F_ref| / F_max over the samples;
* J1, J2: relative error of the trial's integral of J1, J2 (the cycle integral of the
  cyclic trials), from the result's ``int_j1``, ``int_j2`` (the integrator's own
  quadrature, what the energetics uses), and, for comparison, of the trapezoidal
  integral of the sampled rates ``j1``;
* against IDAS: the relative difference of the cycle energy ∫ (c1 J1 + c2 J2) dt with
  the published costs of the animal (virtual_lab.published), and of ∫ J1 dt.

Targets: force ≤ 5e-5 F_max, J1 and J2 within 0.2 % of the reference,
cycle energy within 0.3 % of IDAS.

    python scripts/benchmark_time_step.py [--animals 1 … 9] [--idas] [--out results/time_step.md]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import huxley_casadi as hc
from huxley_casadi import protocol, simulation, virtual_lab
from huxley_casadi.energetics import cycles

#: (label, trial name, cut to the first cycle)
TRIALS = (("isometric train", "ff_150Hz", False),
          ("slack-tendon unloading", "fl_-1.00mm", False),
          ("metabolic con", "met_0.25mm_2Hz_con", True),
          ("metabolic ecc", "met_0.25mm_2Hz_ecc", True),
          ("fast 4-Hz con", "sin_0.25mm_4Hz_con", True),
          ("sinusoid ecc 0.5 mm 3 Hz", "sin_0.50mm_3Hz_ecc", True))
REFINE = 4
TARGET_FORCE, TARGET_FLUX, TARGET_IDAS = 5e-5, 2e-3, 3e-3


def run(p, tr, method="collocation", substeps=None, **options):
    """The result and the steps taken (``substeps``: those of every sample interval)."""
    sim = hc.Simulator(tr, method, params_for_grid=p if method == "idas" else None, **options)
    if substeps is not None:
        sim.backend.set_substeps(substeps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        r = sim.run(p)
    return r, (sim.substeps if method == "collocation" else None)


def trapezoid(t, y):
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def measure(k: int, idas: bool, options: dict) -> list[dict]:
    p = hc.Parameters.virtual_animal(k)
    costs = virtual_lab.published(k)
    trials = {t.name: t for t in protocol.protocol_trials(p, repeat=False)}
    rows = []
    for label, name, cut in TRIALS:
        tr = cycles.first_cycle(trials[name]) if cut else trials[name]
        t0 = time.perf_counter()
        r, sub = run(p, tr, **options)
        wall = time.perf_counter() - t0
        # the reference: the steps of every sample interval cut into REFINE (a grown step:
        # each of its intervals), at one step per sample otherwise
        ref, ref_sub = run(p, tr, substeps=REFINE * sub,
                           **dict(options, samples_per_step=1))
        steps, ref_steps = int(r.stats["steps"]), int(ref_sub.sum())
        row = dict(animal=k, kind=label, trial=name, steps=steps, ref_steps=ref_steps,
                   samples=int(tr.t.size - 1),
                   wall=wall,
                   force_err=float(np.max(np.abs(r.force - ref.force)) / p.F_max),
                   j1_err=float(r.int_j1[-1] / ref.int_j1[-1] - 1),
                   j2_err=float(r.int_j2[-1] / ref.int_j2[-1] - 1),
                   j1_sampled_err=float(trapezoid(r.t, r.j1) / ref.int_j1[-1] - 1),
                   n_lost=float(r.n_lost[-1]), n_edge=float(r.n_edge.max()))
        if idas and cut:
            ri, _ = run(p, tr, "idas")
            e = lambda x: costs.c1 * x.int_j1[-1] + costs.c2 * x.int_j2[-1]  # noqa: E731
            row.update(idas_energy=float(e(r) / e(ri) - 1),
                       idas_j1=float(r.int_j1[-1] / ri.int_j1[-1] - 1),
                       idas_force=float(np.max(np.abs(r.force - ri.force)) / p.F_max))
        rows.append(row)
        print(f"animal {k} {name:22s} steps {steps:5d}/{row['samples']:5d}  force {row['force_err']:.2e}  "
              f"J1 {100 * row['j1_err']:+.3f} %  J2 {100 * row['j2_err']:+.3f} %  "
              f"(sampled J1 {100 * row['j1_sampled_err']:+.3f} %)"
              + (f"  vs IDAS: energy {100 * row['idas_energy']:+.3f} %, "
                 f"J1 {100 * row['idas_j1']:+.3f} %" if "idas_energy" in row else ""),
              flush=True)
    return rows


def report(rows: list[dict], elapsed: float) -> str:
    lines = ["# Time-step accuracy of the collocation simulator", "",
             f"Generated by `python scripts/benchmark_time_step.py` (huxley_casadi "
             f"{hc.__version__}; {elapsed:.0f} s). Reference: every step cut into {REFINE}. "
             "J1, J2: relative error of the (cycle) integral from the integrator's "
             "quadrature; sampled: the trapezoidal integral of the sampled J1.", "",
             "| animal | trial | steps | force / F_max | J1 | J2 | sampled J1 | energy vs IDAS "
             "| J1 vs IDAS |", "|---|---|---|---|---|---|---|---|---|"]
    lines[2] += " Steps: the steps taken, over the sample intervals."
    pct = lambda v: "" if v is None else f"{100 * v:+.3f} %"  # noqa: E731
    for r in rows:
        lines.append(f"| {r['animal']} | {r['trial']} | {r['steps']}/{r['samples']} | "
                     f"{r['force_err']:.2e} | "
                     f"{pct(r['j1_err'])} | {pct(r['j2_err'])} | {pct(r['j1_sampled_err'])} | "
                     f"{pct(r.get('idas_energy'))} | {pct(r.get('idas_j1'))} |")
    worst = lambda key: max((abs(r[key]) for r in rows if key in r), default=float("nan"))  # noqa: E731
    lines += ["", f"Worst force error {worst('force_err'):.2e} F_max (target ≤ {TARGET_FORCE:g}); "
                  f"worst J1 {100 * worst('j1_err'):.3f} %, J2 {100 * worst('j2_err'):.3f} % "
                  f"(target ≤ {100 * TARGET_FLUX:g} %); sampled J1 "
                  f"{100 * worst('j1_sampled_err'):.3f} %; cycle energy against IDAS "
                  f"{100 * worst('idas_energy'):.3f} % (target ≤ {100 * TARGET_IDAS:g} %)."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--animals", type=int, nargs="+", default=list(range(1, 10)))
    ap.add_argument("--idas", action="store_true", help="compare the cycles with IDAS too")
    ap.add_argument("--out", type=Path, default=Path("results/time_step.md"))
    ap.add_argument("--atol-force", type=float, default=simulation.ATOL_FORCE,
                    help="the simulator's atol_force (a negative value: no control)")
    ap.add_argument("--rtol-flux", type=float, default=simulation.RTOL_FLUX,
                    help="the simulator's rtol_flux (a negative value: no control)")
    ap.add_argument("--samples-per-step", type=int, default=simulation.GROWN_SAMPLES,
                    help="the sample intervals a controlled step may grow to (1: none)")
    args = ap.parse_args(argv)
    options = dict(atol_force=None if args.atol_force < 0 else args.atol_force,
                   rtol_flux=None if args.rtol_flux < 0 else args.rtol_flux,
                   samples_per_step=args.samples_per_step)
    print(f"tolerances: {options}")
    t0 = time.perf_counter()
    rows = []
    for k in args.animals:
        rows += measure(k, args.idas, options)
        text = report(rows, time.perf_counter() - t0)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
        args.out.with_suffix(".json").write_text(json.dumps(rows, indent=1))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
