"""The ``huxley-casadi`` console script.

Each subcommand lives in its own module ``huxley_casadi.commands.<name>`` exposing
``register(subparsers)`` (adds its parser, with ``--help`` text stating units and
defaults, and sets ``func``). The options follow one convention and the exit codes are
those of :mod:`huxley_casadi.errors` (0 ok, 1 bad input, 2 usage, 3 solver failure, 130
interrupted); :mod:`huxley_casadi.commands.common` says both.
"""
from __future__ import annotations

import argparse
import sys

from ._version import __version__
from .commands import (check, crossval, design, energetics, export, identify, import_csv, lab,
                       plot, simulate, study)
from .commands.common import run_command
from .errors import EXIT_CODES_HELP, EXIT_USER_ERROR

#: the subcommands' modules, in the order of ``--help``
COMMANDS = (simulate, check, import_csv, plot, lab, identify, crossval, energetics, study,
            design, export)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="huxley-casadi",
        description="Huxley-type cross-bridge MTC model: simulate, check and import data, "
                    "identify parameters, energetics, export. SI units throughout unless an "
                    "option says otherwise.", epilog=EXIT_CODES_HELP)
    parser.add_argument("--version", action="version", version=f"huxley_casadi {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in COMMANDS:
        mod.register(sub)
    for p in sub.choices.values():
        p.epilog = EXIT_CODES_HELP
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USER_ERROR
    args.argv = list(sys.argv[1:] if argv is None else argv)
    return run_command(args.func, args, f"huxley-casadi {args.command}")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
