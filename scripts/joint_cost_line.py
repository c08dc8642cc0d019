#!/usr/bin/env python
"""The joint fit's cost on the straight line from a fitted point to the truth (virtual data).

    python scripts/joint_cost_line.py --result results/identification_joint/animal_2.json
        [--data data/virtual_lab.h5] [--dxi 0.05,0.025] [--alphas -0.2:1.2:0.1] [--pass 1]

Evaluates ½‖r‖² of the joint problem (problems/joint.py: the dynamic trials' Eqn 14 and
the static window means) at ``z_fit + α (z_truth − z_fit)`` in the fit's scaled
coordinates, for every α and every grid spacing ``dxi`` [h], and prints one table: α = 0
is the fitted point, α = 1 the truth recorded in the file's provenance. It tells a
discretisation ripple (dimples where the cost rises and falls again; the second
differences change sign) from a smooth well (constant second differences), which is why
the joint fit ends with a pass on a finer grid (docs/identification.md §5).

``--pass 1`` takes the values of the joint fit's first pass (default grid), ``--pass 2``
(default) those reported. ``--result`` may also be an identification without the joint
fit (its static and dynamic values are the line's start). ``--per-trial`` adds, for the
first two grids, each trial's share: the range over the line of its cost difference
between the grids (the trials whose discretisation error varies with the parameters).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def _alphas(s: str) -> list[float]:
    if ":" in s:
        a, b, h = (float(x) for x in s.split(":"))
        return [float(x) for x in np.round(np.arange(a, b + h / 2, h), 12)]
    return [float(x) for x in s.split(",")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--result", required=True, help="animal_K.json of an identify --joint run")
    ap.add_argument("--data", default="data/virtual_lab.h5")
    ap.add_argument("--dxi", default="0.05,0.025", help="grid spacings [h], comma-separated")
    ap.add_argument("--alphas", type=_alphas, default=_alphas("-0.2:1.2:0.1"),
                    help="points on the line: a list 0,0.5,1 or a range start:stop:step")
    ap.add_argument("--per-trial", action="store_true",
                    help="also rank the trials by how much their grid error varies on the line")
    ap.add_argument("--pass", dest="which", type=int, choices=(1, 2), default=2,
                    help="the joint pass whose values are the line's start (default: 2, "
                         "the reported values)")
    args = ap.parse_args(argv)

    import huxley_casadi as hc
    from huxley_casadi import io
    from huxley_casadi.estimation import Evaluator
    from huxley_casadi.problems import joint as jp

    d = json.loads(Path(args.result).read_text())
    k = str(d["animal"])
    prov = io.read_provenance(args.data)
    if "truth" not in prov or k not in prov["truth"]:
        print(f"{args.data}: no truth for animal {k} in the provenance", file=sys.stderr)
        return 1
    T = hc.Parameters.from_dict({n: v for n, v in prov["truth"][k].items()
                                 if n in hc.Parameters.NAMES})
    joints = [r for r in d.get("rounds", []) if str(r["stage"]).startswith("joint")]
    fitted = (joints[min(args.which, len(joints)) - 1]["values"] if joints
              else {**d["static"], **d["dynamic"]})
    animal = next(a for kk, a in io.load_animals(args.data).items() if str(kk) == k)
    # the problem's base (its F_max normalises the residual) is the fitted point, as in a fit
    base = T.replace(**fitted)
    base = base.replace(l_pee_slack=base.l_ce_opt)
    rows, per_trial = {}, {}
    for dxi in (float(x) for x in args.dxi.split(",")):
        pb = jp.prepare(animal.trials, animal.fibre_length_rest, base, animal=k, dxi=dxi)
        ev = Evaluator(pb)
        z0 = np.asarray(pb.space.to_z(fitted))
        z1 = np.asarray(pb.space.to_z({n: getattr(T, n) for n in pb.space.names}))
        for a in args.alphas:
            t0 = time.perf_counter()
            e = ev(z0 + a * (z1 - z0), jacobian=False)
            if not e.ok:
                print(f"dxi {dxi:g} h, alpha {a:+.3f}: {e.message}", file=sys.stderr)
                return 2
            rows.setdefault(a, {})[dxi] = c = e.cost
            per_trial.setdefault(dxi, {})[a] = {
                tr.name: 0.5 * float(np.sum(pb.residual.trial_residual(i, F) ** 2))
                for i, (tr, F) in enumerate(zip(pb.trials, e.forces))}
            print(f"  dxi {dxi:g} h, alpha {a:+.3f}: cost {c:.10e} ({time.perf_counter() - t0:.1f} s)",
                  file=sys.stderr, flush=True)
    dxis = sorted({x for r in rows.values() for x in r}, reverse=True)
    print(f"# joint cost on the line fit → truth, animal {k} ({args.result}, pass {args.which})")
    print()
    print("line: z(α) = z_fit + α (z_truth − z_fit) in the fit's scaled parameters; "
          "Δ: cost − cost at α = 0 [1e-6]; Δ²: second difference [1e-6]")
    print()
    print("| α | " + " | ".join(f"cost (Δξ {x:g} h) | Δ | Δ²" for x in dxis) + " |")
    print("|---|" + "---|---|---|" * len(dxis))
    al = sorted(rows)
    ref = {x: rows[0.0][x] if 0.0 in rows else rows[al[0]][x] for x in dxis}
    for i, a in enumerate(al):
        cells = []
        for x in dxis:
            c = rows[a][x]
            d2 = ((rows[al[i + 1]][x] - 2 * c + rows[al[i - 1]][x]) * 1e6
                  if 0 < i < len(al) - 1 else None)
            cells += [f"{c:.8e}", f"{(c - ref[x]) * 1e6:+.3f}",
                      "" if d2 is None else f"{d2:+.3f}"]
        print(f"| {a:+.2f} | " + " | ".join(cells) + " |")
    if args.per_trial and len(dxis) >= 2:
        ga, gb = dxis[:2]
        print()
        print(f"per trial: range over the line of cost(Δξ {ga:g} h) − cost(Δξ {gb:g} h) [1e-8], "
              "largest first; Δ: the trial's cost change over the line on Δξ "
              f"{gb:g} h [1e-8]")
        print()
        print("| trial | range of the difference | Δ |")
        print("|---|---|---|")
        names = list(per_trial[ga][al[0]])
        diff = {n: [per_trial[ga][a][n] - per_trial[gb][a][n] for a in al] for n in names}
        for n in sorted(names, key=lambda n: -np.ptp(diff[n])):
            change = per_trial[gb][al[-1]][n] - per_trial[gb][al[0]][n]
            print(f"| {n} | {np.ptp(diff[n]) * 1e8:.2f} | {change * 1e8:+.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
