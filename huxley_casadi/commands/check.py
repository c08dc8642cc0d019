"""``huxley-casadi check --data FILE…``: print every problem of recordings; non-zero on errors."""
from __future__ import annotations

from ..io import check_file
from .common import add_quiet


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "check", help="check HDF5 recordings and list every problem",
        description="Check HDF5 recordings (docs/data_format.md) and print every problem, "
                    "naming file, animal, trial and field. Exit code 1 when there are errors "
                    "(or warnings, with --strict), 0 otherwise.")
    p.add_argument("--data", "-d", nargs="+", required=True, metavar="FILE",
                   help="HDF5 recording(s) (docs/data_format.md)")
    p.add_argument("--strict", action="store_true", help="treat warnings as errors")
    add_quiet(p, "print only the summary line(s)")
    p.set_defaults(func=run)


def run(args) -> int:

    bad = False
    for path in args.data:
        report = check_file(path)
        print(report.summary() if args.quiet else report)
        bad |= not report.ok or (args.strict and bool(report.warnings))
    return 1 if bad else 0
