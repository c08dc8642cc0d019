"""``huxley-casadi crossval``: the 9 × 9 cross-validation matrix (the article's Table 4)."""
from __future__ import annotations

import argparse
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, metavar="FILE", help="HDF5 recording of the animals")
    p.add_argument("--results", default="results/identification", metavar="DIR",
                   help="directory of the animal_K.json identification results "
                        "(default: %(default)s)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output directory (default: the results directory)")
    p.add_argument("--workers", type=int, default=2, metavar="W",
                   help="worker processes, one matrix row each (default: %(default)s)")
    p.add_argument("--quiet", action="store_true", help="print only the summary")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "crossval", help="cross-validate the animals' dynamic fits (Table 4)",
        description="Simulate each animal's sinusoid and force-frequency trials with every "
                    "animal's dynamic parameters (the target's static parameters) and write "
                    "the RMSE_rel matrix [% of the target's F_max] as crossval.csv, "
                    "crossval.json and a heatmap crossval.png.")
    add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from .. import io
    from ..errors import UserError
    from problems import crossval

    if args.workers < 1:
        raise UserError(f"--workers {args.workers}: need at least 1")
    fits = crossval.load_fits(args.results)
    animals = io.load_animals(args.data)
    trials = {str(k): a.trials for k, a in animals.items()}
    cv = crossval.crossval_matrix(trials, fits, workers=args.workers)
    paths = crossval.write(cv, args.out or args.results,
                           dict(data=str(args.data), results=str(args.results),
                                workers=args.workers))
    if not args.quiet:
        w = max(len(a) for a in cv.animals)
        print("data \\ params " + " ".join(f"{a:>6}" for a in cv.animals))
        for a, row in zip(cv.animals, cv.matrix):
            print(f"{a:>{max(w, 13)}} " + " ".join(f"{v:6.2f}" for v in row))
        for f in cv.failures:
            print(f"failed: {f}", file=sys.stderr)
        for w in cv.warnings:
            print(f"warning: {w}", file=sys.stderr)
    print(f"cross-validation: off-diagonal RMSE_rel {cv.mean:.2f} ± {cv.sd:.2f} % "
          f"({len(cv.animals)} animals, {cv.wall_time:.0f} s); wrote {paths['csv']}, "
          f"{paths['figure']}")
    return 0


def main(argv=None) -> int:
    """Entry point of ``scripts/crossvalidate.py``."""
    from ..errors import SolverFailure, UserError

    p = argparse.ArgumentParser(prog="crossvalidate.py", description=__doc__.splitlines()[0])
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run(args)
    except UserError as e:
        print(f"crossvalidate.py: error: {e}", file=sys.stderr)
        return 1
    except SolverFailure as e:
        print(f"crossvalidate.py: solver failure: {e}", file=sys.stderr)
        return 2
