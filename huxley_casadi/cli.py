"""The ``huxley-casadi`` console script.

Each subcommand lives in its own module ``huxley_casadi.commands.<name>`` exposing
``register(subparsers)`` (adds its parser, with ``--help`` text stating units and defaults,
and sets ``func``) and the function it sets. Exit codes: 0 ok, 1 user error (one-line
message), 2 solver failure (with its status).
"""
from __future__ import annotations

import argparse
import importlib
import sys

from .errors import SolverFailure, UserError

#: subcommand → module under huxley_casadi.commands
COMMANDS = ("simulate", "check", "import_csv", "plot", "lab", "identify", "crossval",
            "energetics", "study", "export")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="huxley-casadi",
        description="Huxley-type cross-bridge MTC model: simulate, check and import data, "
                    "identify parameters, energetics, export. SI units throughout unless an "
                    "option says otherwise.")
    from . import __version__
    parser.add_argument("--version", action="version", version=f"huxley_casadi {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            mod = importlib.import_module(f".commands.{name}", __package__)
        except ModuleNotFoundError as e:
            if e.name == f"{__package__}.commands.{name}":
                continue          # not (yet) part of this installation
            raise
        mod.register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    try:
        rc = args.func(args)
    except UserError as e:
        msg = str(e)
        msg = msg[len("error: "):] if msg.startswith("error: ") else msg
        print(f"huxley-casadi {args.command}: error: {msg}", file=sys.stderr)
        return 1
    except SolverFailure as e:
        print(f"huxley-casadi {args.command}: solver failure: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"huxley-casadi {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
