"""``huxley-casadi crossval``: the cross-validation matrix (the article's Table 4).

A shell over :func:`huxley_casadi.workflows.cross_validate`. On a terminal a bar shows
the pairs and the elapsed time (:mod:`huxley_casadi.progress`); not with ``--quiet``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .. import progress
from ..workflows.crossval import cross_validate
from .common import add_data, add_out, add_quiet

DEFAULT_RESULTS = "results/identification"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_data(p)
    p.add_argument("--results", default=DEFAULT_RESULTS, metavar="DIR",
                   help="directory of the animal_K.json identification results "
                        "(default: %(default)s)")
    add_out(p, what="output directory (default: the results directory)")
    p.add_argument("--workers", type=int, default=2, metavar="W",
                   help="worker processes, one matrix row each (default: %(default)s)")
    add_quiet(p, "print only the summary")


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
    out = Path(args.out or args.results)
    with progress.console(progress.wanted(args.quiet)):
        cv = cross_validate(args.data, args.results, workers=args.workers, out=out,
                            options=dict(data=str(args.data), results=str(args.results),
                                         workers=args.workers))
    if not args.quiet:
        w = max(len(a) for a in cv.animals)
        print("data \\ params " + " ".join(f"{a:>6}" for a in cv.animals))
        for a, row in zip(cv.animals, cv.matrix):
            print(f"{a:>{max(w, 13)}} " + " ".join(f"{v:6.2f}" for v in row))
        for f in cv.failures:
            print(f"failed: {f}", file=sys.stderr)
        for warning in cv.warnings:
            print(f"warning: {warning}", file=sys.stderr)
    print(f"cross-validation: off-diagonal RMSE_rel {cv.mean:.2f} ± {cv.sd:.2f} % "
          f"({len(cv.animals)} animals, {cv.wall_time:.0f} s); wrote {out / 'crossval.csv'}, "
          f"{out / 'crossval.png'}")
    return 0
