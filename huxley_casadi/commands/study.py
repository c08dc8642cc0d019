"""``huxley-casadi study``: the article's whole analysis of a recording, and its report.

Identification of every animal (in separate processes or on a Dask scheduler, resumable),
cross-validation, energetics, then ``DIR/report.md`` and ``DIR/report.html`` with figures
and tables (:mod:`huxley_casadi.study`, :mod:`huxley_casadi.report`).
"""
from __future__ import annotations

import argparse
import sys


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
    from ..study import FULL, QUICK
    from .identify import JOINT_REFINED_DXI, REFINE_SOLVERS

    p.add_argument("--data", metavar="FILE",
                   help="HDF5 recording (docs/data_format.md), e.g. data/virtual_lab.h5 "
                        "(required unless --report-only)")
    p.add_argument("--out", default="results", metavar="DIR",
                   help="study directory: results, checkpoints, logs, report.md, report.html "
                        "(default: %(default)s)")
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
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="local worker processes; animals run in parallel, one process each "
                        "(default: %(default)s)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the per-animal tasks on a dask.distributed scheduler at ADDRESS "
                        "(e.g. tcp://10.0.0.1:8786; needs the [distributed] extra; workers must "
                        "see --data and --out at the same paths; start them with --nthreads 1)")
    p.add_argument("--starts", type=int, default=None, metavar="N",
                   help=f"starts of each animal's dynamic fit (default: {FULL['starts']}, "
                        f"--quick {QUICK['starts']})")
    p.add_argument("--static-starts", type=int, default=None, metavar="N",
                   help=f"starts of each static fit (default: {FULL['static_starts']}, "
                        f"--quick {QUICK['static_starts']})")
    p.add_argument("--max-rounds", type=int, default=None, metavar="N",
                   help=f"largest number of static/dynamic rounds (default: "
                        f"{FULL['max_rounds']}, --quick {QUICK['max_rounds']})")
    p.add_argument("--max-iter", type=int, default=None, metavar="N",
                   help="IPOPT iteration limit per start (default: the identification's, 100)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the identification's starts (default: %(default)s)")
    p.add_argument("--samples-per-step", type=int, default=None, metavar="K",
                   help="identification, stage 2: collocation steps over up to K samples "
                        "where the force stays within 2e-4 F_max of one step per sample "
                        f"(faster; docs/numerics.md; default: {FULL['samples_per_step']}, "
                        f"--quick {QUICK['samples_per_step']})")
    p.add_argument("--joint", action=argparse.BooleanOptionalAction, default=None,
                   help="end each identification with the joint fit of all parameters to "
                        "every trial (identify --joint; needs 2+ rounds, so not with "
                        "--quick; --no-joint: the static/dynamic alternation alone; "
                        "default: on, except with --quick or --max-rounds 1)")
    p.add_argument("--joint-dxi", type=float, default=JOINT_REFINED_DXI, metavar="DXI",
                   help="with --joint: grid spacing [h] of the joint fit's second pass "
                        "(default: %(default)g; 0 skips it)")
    p.add_argument("--refine-solver", choices=REFINE_SOLVERS, default=None,
                   help="with --joint: solver of the joint fit's second pass "
                        f"(identify --refine-solver; default: {FULL['refine_solver']})")
    p.add_argument("--joint-single-pass", action=argparse.BooleanOptionalAction, default=None,
                   help="with --joint: the joint fit in one pass, on the --joint-dxi grid "
                        "(identify --joint-single-pass; default: "
                        f"{'on' if FULL['joint_single_pass'] else 'off'})")
    p.add_argument("--fresh", action="store_true",
                   help="redo every stage, ignoring earlier results and checkpoints in DIR "
                        "(default: resume)")
    p.add_argument("--report-only", action="store_true",
                   help="only rewrite the report from the results already in DIR")
    p.add_argument("--quiet", action="store_true", help="print only the final summary")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "study", help="run the whole analysis (identification, cross-validation, "
                      "energetics) and write the report",
        description="Identify every animal (static and dynamic fits, MODEL.md §8), "
                    "cross-validate the dynamic fits (Table 4), fit the energetics c1, c2 "
                    "[J/kg], c3 [W/kg] (MODEL.md §7), and write DIR/report.md and "
                    "DIR/report.html with Fig. 2-4, the Table 4 heatmap, Tables 2-5 beside "
                    "the article's numbers and, on virtual data, the recovered parameters "
                    "against the truth. Rerunning the same command resumes. Exit codes: 0 "
                    "ok, 1 bad input, 2 solver failure (the report is written all the same).")
    add_arguments(p)
    p.set_defaults(func=run)


def options_from_args(args):
    from ..study import StudyOptions

    return StudyOptions(data=args.data, out=args.out, quick=args.quick, animals=args.animals,
                        starts=args.starts, static_starts=args.static_starts,
                        max_rounds=args.max_rounds, max_iter=args.max_iter, seed=args.seed,
                        workers=args.workers, scheduler=args.scheduler, fresh=args.fresh,
                        report_only=args.report_only, samples_per_step=args.samples_per_step,
                        joint=args.joint, joint_dxi=args.joint_dxi,
                        refine_solver=args.refine_solver,
                        joint_single_pass=args.joint_single_pass)


def run(args) -> int:
    import io

    from ..errors import SolverFailure, UserError
    from ..study import run as run_study

    stream = io.StringIO() if args.quiet else sys.stderr
    s = run_study(options_from_args(args), stream=stream)
    if s.report:
        print(f"report: {s.report['markdown']} and {s.report['html']}")
    if not s.errors:
        return 0
    lines = "; ".join(f"{'animal ' + str(e['animal']) + ' ' if e.get('animal') else ''}"
                      f"{e['stage']}: {e['message']}" for e in s.errors)
    internal = [e for e in s.errors if e["kind"] == "internal"]
    if internal:           # a bug, not bad input nor a solver failure: its traceback is logged
        raise RuntimeError(f"internal error ({lines}); tracebacks in {args.out}/logs/")
    if s.exit_code == 1:
        raise UserError(f"{len(s.errors)} stage(s) failed: {lines}")
    raise SolverFailure(f"{len(s.errors)} stage(s) failed: {lines}")


def main(argv=None, prog: str = "run_study.py") -> int:
    """Entry point of ``scripts/run_study.py`` (same options and exit codes as the CLI)."""
    from ..errors import SolverFailure, UserError

    p = argparse.ArgumentParser(
        prog=prog, description="Run the whole study (identification, cross-validation, "
        "energetics [c1, c2 in J/kg, c3 in W/kg]) on a recording and write DIR/report.md and "
        "DIR/report.html; the same as `huxley-casadi study`. Exit codes: 0 ok, 1 bad input, "
        "2 solver failure.")
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run(args)
    except UserError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 1
    except SolverFailure as e:
        print(f"{prog}: solver failure: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
