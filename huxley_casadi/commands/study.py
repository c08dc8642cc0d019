"""``huxley-casadi study``: the article's whole analysis of a recording, and its report.

A shell over :func:`huxley_casadi.workflows.run_study`: every option is a field of
:class:`~huxley_casadi.workflows.StudySettings`, and its default is read from there.
Identification of every animal (in separate processes or on a Dask scheduler, resumable),
cross-validation, energetics, then ``DIR/report.md`` and ``DIR/report.html`` with figures
and tables.

Progress: on a terminal, bars (:mod:`huxley_casadi.progress`): the animals done, each
running animal's stage, start and iteration, elapsed and estimated remaining time, above
the study's lines; ``--quiet``: only the final summary.
"""
from __future__ import annotations

import argparse
import dataclasses
import io
import sys

from .. import progress
from ..errors import EXIT_USER_ERROR, SolverFailure, UserError
from ..problems.settings import REFINE_SOLVERS
from ..workflows.quick import QUICK
from ..workflows.study import FULL, StudySettings, run_study
from .common import add_method, add_out, add_quiet


def _animals(s: str) -> tuple:
    out = []
    for part in s.split(","):
        part = part.strip()
        a, sep, b = part.partition("-")
        if sep and a.isdigit() and b.isdigit():
            out += [str(k) for k in range(int(a), int(b) + 1)]
        elif part:
            out.append(part)
    if not out:
        raise argparse.ArgumentTypeError(f"{s!r}: expected ids like '1-9' or '1,3,5'")
    return tuple(out)


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = StudySettings()
    p.add_argument("--data", "-d", default=d.data, metavar="FILE",
                   help="HDF5 recording (docs/data_format.md), e.g. data/virtual_lab.h5 "
                        "(required unless --report-only)")
    add_out(p, d.out, what="study directory: results, checkpoints, logs, report.md, "
                           "report.html")
    p.add_argument("--quick", action="store_true",
                   help=f"reduced study: the first {QUICK['animals']} animals (or --animals), "
                        f"per animal the force-length trials nearest "
                        f"{', '.join(f'{o * 1e3:+g}' for o in QUICK['force_length_offsets'])} mm, "
                        f"every metabolic trial, the force-frequency trials nearest "
                        f"{', '.join(f'{r:g}' for r in QUICK['force_frequency_rates'])} Hz and "
                        f"the con/ecc sinusoids nearest "
                        f"{', '.join(f'({a * 1e3:g} mm, {f:g} Hz)' for a, f in QUICK['sinusoids'])}; "
                        f"{QUICK['starts']} start per fit, {QUICK['max_rounds']} static/dynamic round")
    p.add_argument("--animals", type=_animals, default=None, metavar="IDS",
                   help="animals to include, e.g. '1-9' or '2,5' (default: every animal of "
                        "the file; --quick: the first ones)")
    p.add_argument("--workers", type=int, default=d.workers, metavar="N",
                   help="local worker processes; animals run in parallel, one process each "
                        "(default: %(default)s)")
    p.add_argument("--scheduler", default=d.scheduler, metavar="ADDRESS",
                   help="run the per-animal tasks on a dask.distributed scheduler at ADDRESS "
                        "(e.g. tcp://10.0.0.1:8786; needs the [distributed] extra; workers must "
                        "see --data and --out at the same paths; start them with --nthreads 1)")
    p.add_argument("--starts", type=int, default=d.starts, metavar="N",
                   help=f"starts of each animal's dynamic fit (default: {FULL['starts']}, "
                        f"--quick {QUICK['starts']})")
    p.add_argument("--static-starts", type=int, default=d.static_starts, metavar="N",
                   help=f"starts of each static fit (default: {FULL['static_starts']}, "
                        f"--quick {QUICK['static_starts']})")
    p.add_argument("--max-rounds", type=int, default=d.max_rounds, metavar="N",
                   help=f"largest number of static/dynamic rounds (default: "
                        f"{FULL['max_rounds']}, --quick {QUICK['max_rounds']})")
    p.add_argument("--max-iter", type=int, default=d.max_iter, metavar="N",
                   help="IPOPT iteration limit per start (default: the identification's, 100)")
    p.add_argument("--seed", type=int, default=d.seed,
                   help="seed of the identification's starts (default: %(default)s)")
    p.add_argument("--samples-per-step", type=int, default=d.samples_per_step, metavar="K",
                   help="identification, stage 2: collocation steps over up to K samples "
                        "where the force stays within 2e-4 F_max of one step per sample "
                        f"(faster; docs/numerics.md; default: {FULL['samples_per_step']}, "
                        f"--quick {QUICK['samples_per_step']})")
    p.add_argument("--joint", action=argparse.BooleanOptionalAction, default=d.joint,
                   help="end each identification with the joint fit of all parameters to "
                        "every trial (identify --joint; needs 2+ rounds, so not with "
                        "--quick; --no-joint: the static/dynamic alternation alone; "
                        "default: on, except with --quick or --max-rounds 1)")
    p.add_argument("--joint-dxi", type=float, default=d.joint_dxi, metavar="DXI",
                   help="with --joint: grid spacing [h] of the joint fit's second pass "
                        "(default: %(default)g; 0 skips it)")
    p.add_argument("--refine-solver", choices=REFINE_SOLVERS, default=d.refine_solver,
                   help="with --joint: solver of the joint fit's second pass "
                        f"(identify --refine-solver; default: {FULL['refine_solver']})")
    p.add_argument("--joint-single-pass", action=argparse.BooleanOptionalAction,
                   default=d.joint_single_pass,
                   help="with --joint: the joint fit in one pass, on the --joint-dxi grid "
                        "(identify --joint-single-pass; default: "
                        f"{'on' if FULL['joint_single_pass'] else 'off'})")
    p.add_argument("--fresh", action="store_true",
                   help="redo every stage, ignoring earlier results and checkpoints in DIR "
                        "(default: resume)")
    p.add_argument("--report-only", action="store_true",
                   help="only rewrite the report from the results already in DIR")
    add_method(p, "integrator of the energetics simulations")
    add_quiet(p, "print only the final summary")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "study", help="run the whole analysis (identification, cross-validation, "
                      "energetics) and write the report",
        description="Identify every animal (static and dynamic fits, docs/model.md §8), "
                    "cross-validate the dynamic fits (Table 4), fit the energetics c1, c2 "
                    "[J/kg], c3 [W/kg] (docs/model.md §7), and write DIR/report.md and "
                    "DIR/report.html with Fig. 2-4, the Table 4 heatmap, Tables 2-5 beside "
                    "the article's numbers and, on virtual data, the recovered parameters "
                    "against the truth. Rerunning the same command resumes; a stage that "
                    "fails does not stop the others, and the report is written all the same.")
    add_arguments(p)
    p.set_defaults(func=run)


def settings_from(args) -> StudySettings:
    """The :class:`StudySettings` of parsed ``study`` arguments (its fields' names are the
    options' names)."""
    names = [f.name for f in dataclasses.fields(StudySettings) if f.name != "sim_method"]
    return StudySettings(sim_method=args.method, **{n: getattr(args, n) for n in names})


def run(args) -> int:
    stream = io.StringIO() if args.quiet else sys.stderr
    with progress.console(progress.wanted(args.quiet)):
        s = run_study(settings_from(args), stream=stream)
    if s.report:
        print(f"report: {s.report['markdown']} and {s.report['html']}")
    if not s.errors:
        return 0
    lines = "; ".join(f"{'animal ' + str(e['animal']) + ' ' if e.get('animal') else ''}"
                      f"{e['stage']}: {e['message']}" for e in s.errors)
    internal = [e for e in s.errors if e["kind"] == "internal"]
    if internal:           # a bug, not bad input nor a solver failure: its traceback is logged
        raise RuntimeError(f"internal error ({lines}); tracebacks in {args.out}/logs/")
    if s.exit_code == EXIT_USER_ERROR:
        raise UserError(f"{len(s.errors)} stage(s) failed: {lines}")
    raise SolverFailure(f"{len(s.errors)} stage(s) failed: {lines}")
