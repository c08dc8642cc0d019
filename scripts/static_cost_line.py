#!/usr/bin/env python
"""The static cost of one animal along the line from an identified static point to the
truth's, on two bond-length grids (a diagnostic of stage 1; docs/identification.md §5).

    python scripts/static_cost_line.py --result DIR/animal_K.json [--data data/virtual_lab.h5]
        [--points 5] [--dxi 0.05,0.025] [--fit DXI]

The stage-1 problem (problems/static.py: the animal's force–length trials, the window
residuals of docs/model.md §8 step 1) is built with the result's parameters as base, and its
cost ½ Σ r² evaluated at the static values (F_max, l_ce_opt, l_see_slack, eps_pee)
z(α) = z_fit + α (z_truth − z_fit), α = 0 … 1, on each grid spacing Δξ [h]: once with the
result's dynamic parameters and once with g2 (the weak direction) at the truth. Printed
with the number of residuals and Δ(Σ r²) / s², s² = Σ r² / (n − 4) at the fitted point:
a difference far above a few units is more than the noise of a four-parameter fit.
``--fit DXI`` then solves stage 1 once, from the result's static values with its dynamic
parameters, on the grid of spacing DXI [h], and prints the static values against the
truth's before and after. Needs virtual data (the truth in the file's provenance).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import warnings

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--result", required=True, help="an identification result, animal_K.json")
    ap.add_argument("--data", default="data/virtual_lab.h5")
    ap.add_argument("--points", type=int, default=5, help="points on the line (default: 5)")
    ap.add_argument("--dxi", default="0.05,0.025", help="grid spacings [h] (default: 0.05,0.025)")
    ap.add_argument("--fit", type=float, default=None, metavar="DXI",
                    help="also solve stage 1 from the result on the grid of spacing DXI [h]")
    args = ap.parse_args(argv)

    import huxley_casadi as hc
    from huxley_casadi import estimation
    from huxley_casadi.errors import UserError
    from huxley_casadi.io import load_animals, read_provenance
    from huxley_casadi.problems import static

    try:
        with open(args.result) as f:
            res = json.load(f)
        k = str(res["animal"])
        fit = hc.Parameters.from_dict(res["parameters"])
        truth = (read_provenance(args.data).get("truth") or {}).get(k)
        if truth is None:
            raise UserError(f"{args.data}: no truth parameters for animal {k} (virtual data only)")
        animal = next(a for kk, a in load_animals(args.data).items() if str(kk) == k)
    except (OSError, ValueError, KeyError, UserError, StopIteration) as e:
        print(f"static_cost_line: {args.result}: {e}", file=sys.stderr)
        return 1
    names = ["F_max", "l_ce_opt", "l_see_slack", "eps_pee"]
    alphas = np.linspace(0.0, 1.0, args.points)
    print(f"animal {k}: static cost ½ Σ r² × 1e6 from the result (α = 0) to the truth's static "
          f"values (α = 1), α = {', '.join(f'{a:g}' for a in alphas)}")
    for label, base in (("result's dynamics", fit),
                        ("g2 at the truth", fit.replace(g2=truth["g2"]))):
        pb = static.prepare(animal.trials, animal.fibre_length_rest, base, animal=k)
        for dxi in (float(v) for v in args.dxi.split(",")):
            ev = estimation.Evaluator(dataclasses.replace(pb, dxi=dxi))
            z0 = pb.space.to_z({n: res["static"][n] for n in names})
            z1 = pb.space.to_z({n: truth[n] for n in names})
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                evs = [ev(z0 + a * (z1 - z0), jacobian=False) for a in alphas]
            if not all(e.ok for e in evs):
                print(f"  {label}, Δξ {dxi:g} h: a simulation failed "
                      f"({next(e.message for e in evs if not e.ok)})")
                continue
            c = np.array([e.cost for e in evs])
            n = evs[0].r.size
            s2 = 2 * c[0] / (n - len(names))
            print(f"  {label}, Δξ {dxi:g} h: " + ", ".join(f"{1e6 * v:.3f}" for v in c)
                  + f"; n = {n}, Δ(Σ r²)/s² truth − result = {2 * (c[-1] - c[0]) / s2:+.1f}",
                  flush=True)
    if args.fit:
        pb = static.prepare(animal.trials, animal.fibre_length_rest, fit, animal=k)
        pb = dataclasses.replace(pb, dxi=args.fit)
        z0 = pb.space.to_z({n: res["static"][n] for n in names})
        r = estimation.solve_start(pb, z0, 0, 1, progress=True, stream=sys.stderr)
        rel = lambda d: ", ".join(f"{n} {100 * (d[n] / truth[n] - 1):+.2f} %" for n in names)  # noqa: E731
        print(f"stage 1 on Δξ {args.fit:g} h from the result: {r.status}, {r.iterations} "
              f"iterations, {r.wall_time:.0f} s, RMSE {r.rmse:.4f} %\n"
              f"  before: {rel(res['static'])}\n  after:  {rel(r.values)}")
        if not r.accepted:
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
