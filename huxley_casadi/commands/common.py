"""What every subcommand shares: the option conventions, the parameter source, and the
error handling that turns exceptions into one line and an exit code.

Conventions: the input recording is ``--data FILE``; the output is ``--out``/``-o``;
``--quiet`` prints only errors and the final summary line (and no progress bars, which
the long commands show on a terminal: :func:`huxley_casadi.progress.wanted`); the
parameters of a simulation come from ``--params FILE.json`` (an identification or
energetics result, or a flat JSON of code names), ``--virtual K`` (virtual animal K of docs/experiment.md) or,
where there is a recording, ``--truth`` (the truth its provenance records for the
animal); ``--method`` is the integrator (collocation or idas). Exit codes: see
:mod:`huxley_casadi.errors`.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .. import errors
from ..errors import SolverFailure, UserError
from ..parameters import Parameters
from ..simulation import METHODS

#: the integrators ``--method`` chooses from
SIM_METHODS = METHODS


def add_data(p: argparse.ArgumentParser, *, required: bool = True, default=None,
             extra: str = "") -> None:
    p.add_argument("--data", "-d", required=required and default is None, default=default,
                   metavar="FILE",
                   help="HDF5 recording (docs/data_format.md), e.g. data/virtual_lab.h5"
                        + (f"; {extra}" if extra else "")
                        + (" (default: %(default)s)" if default is not None else ""))


def add_out(p: argparse.ArgumentParser, default=None, *, metavar: str = "DIR",
            what: str = "output directory", required: bool = False) -> None:
    p.add_argument("--out", "-o", default=default, metavar=metavar, required=required,
                   help=what + (" (default: %(default)s)" if default is not None else ""))


def add_quiet(p: argparse.ArgumentParser, what: str = "print only errors and the final "
                                                      "summary line") -> None:
    p.add_argument("--quiet", "-q", action="store_true", help=what)


def add_method(p: argparse.ArgumentParser, what: str = "integrator") -> None:
    p.add_argument("--method", choices=SIM_METHODS, default="collocation",
                   help=f"{what} (default: %(default)s)")


def animal_id(s: str) -> str:
    """An animal id as given (ids are compared as text)."""
    return str(s).strip()


def add_parameter_source(p: argparse.ArgumentParser, *, truth: bool, required: bool) -> None:
    """``--params`` | ``--virtual K`` [| ``--truth``], mutually exclusive."""
    src = p.add_mutually_exclusive_group(required=required)
    src.add_argument("--params", metavar="JSON",
                     help="the parameters: an identification result animal_K.json (sections "
                          "'static'/'dynamic'), an energetics result, or a flat JSON of code "
                          "names -> SI values; unlisted parameters take docs/model.md §9 values")
    src.add_argument("--virtual", type=int, metavar="K",
                     help="the truth parameters of virtual animal K (1..9, docs/experiment.md)")
    if truth:
        src.add_argument("--truth", action="store_true",
                         help="the truth parameters that the recording's /provenance holds "
                              "for the animal (virtual laboratory files)")


def virtual_parameters(k: int) -> Parameters:
    if k not in range(1, 10):
        raise UserError(f"--virtual {k}: must be one of 1..9")
    return Parameters.virtual_animal(k)


def parameters_file(path) -> Parameters:
    """The parameters of a ``--params`` file, read by the one parser of simulate,
    energetics and export (:func:`huxley_casadi.parameters.read_parameters`); errors are
    :class:`UserError` naming the file and the field."""
    try:
        return Parameters.from_result(str(path))
    except UserError:
        raise
    except ValueError as e:
        raise UserError(f"{path}: {e}") from None


def output_directory(path, *, option: str = "--out", empty: bool = False) -> Path:
    """``path`` checked as an output directory before any work: an existing file is
    refused; with ``empty``, so is a non-empty directory (a command's ``--force`` turns
    that check off). Does not create it."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UserError(f"{option} {path}: exists and is not a directory")
    if empty and out.is_dir() and any(out.iterdir()):
        raise UserError(f"{option} {path}: directory exists and is not empty; use --force to "
                        "write into it")
    return out


def make_directory(path, *, option: str = "--out") -> Path:
    """Create the output directory ``path`` (and its parents); a failure is a
    :class:`UserError` naming the option."""
    out = output_directory(path, option=option)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"{option} {path}: cannot create the directory "
                        f"({e.strerror or e})") from None
    return out


def run_command(func, args, prog: str) -> int:
    """``func(args)``'s exit code; a :class:`UserError`, a :class:`SolverFailure` or Ctrl-C
    becomes one line on stderr and its exit code (:mod:`huxley_casadi.errors`)."""
    try:
        return int(func(args) or 0)
    except UserError as e:
        msg = str(e)
        msg = msg[len("error: "):] if msg.startswith("error: ") else msg
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return errors.EXIT_USER_ERROR
    except SolverFailure as e:
        print(f"{prog}: solver failure: {e}", file=sys.stderr)
        return errors.EXIT_SOLVER_FAILURE
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; finished work is kept (rerun to resume)", file=sys.stderr)
        return errors.EXIT_INTERRUPTED


def script_main(module, prog: str, argv=None) -> int:
    """Entry point of a script that is one subcommand (``module``: its
    ``huxley_casadi.commands`` module with ``add_arguments`` and ``run``)."""
    p = argparse.ArgumentParser(prog=prog, description=(module.__doc__ or "").splitlines()[0],
                                epilog=errors.EXIT_CODES_HELP)
    module.add_arguments(p)
    args = p.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    return run_command(module.run, args, prog)
