"""``huxley-casadi identify``: one animal's identification (docs/model.md §8 steps 1–2).

A shell over :func:`huxley_casadi.workflows.identify`: every option is a field of
:class:`~huxley_casadi.problems.settings.IdentifySettings`, and its default is read from
there. Writes ``DIR/animal_K.json``, ``DIR/animal_K_static.csv``,
``DIR/animal_K_dynamic.csv``, ``DIR/animal_K_starts.csv`` and keeps
``DIR/animal_K.checkpoint.json`` so that rerunning the same command resumes.

Progress: on a terminal, bars (:mod:`huxley_casadi.progress`) of the stages, starts and
iterations with the elapsed and the estimated remaining time, then the summary; otherwise
(stderr redirected) the progress lines of :func:`~huxley_casadi.workflows.identify`.
``--quiet``: neither.
"""
from __future__ import annotations

import argparse

from .. import progress
from ..estimation import Checkpoint
from ..problems.settings import REFINE_SOLVERS, IdentifySettings
from ..workflows.identify import identify
from .common import add_out, add_quiet, animal_id, output_directory

DEFAULT_OUT = "results/identification"


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = IdentifySettings()
    p.add_argument("--data", "-d", required=True, metavar="FILE",
                   help="HDF5 recording (docs/data_format.md), e.g. data/virtual_lab.h5")
    p.add_argument("--animal", required=True, type=animal_id, metavar="K",
                   help="animal id in the file")
    p.add_argument("--starts", type=int, default=d.starts, metavar="N",
                   help="starts of the dynamic fit, seeded Sobol points (default: %(default)s)")
    p.add_argument("--static-starts", type=int, default=d.static_starts, metavar="N",
                   help="starts of the static fit (default: %(default)s)")
    add_out(p, DEFAULT_OUT)
    p.add_argument("--workers", type=int, default=d.workers, metavar="W",
                   help="worker processes for the starts; 1 runs them in this process "
                        "(default: %(default)s)")
    p.add_argument("--scheduler", default=d.scheduler, metavar="ADDRESS",
                   help="run the starts on a dask.distributed scheduler at ADDRESS "
                        "(needs the [distributed] extra) instead of local processes")
    p.add_argument("--seed", type=int, default=d.seed,
                   help="seed of the starts (default: %(default)s)")
    p.add_argument("--max-rounds", type=int, default=d.max_rounds,
                   help="largest number of static/dynamic rounds (default: %(default)s)")
    p.add_argument("--static-rtol", type=float, default=d.static_rtol,
                   help="stop the rounds when no static parameter differs by more than "
                        "this relative amount [-] from the values the last dynamic fit "
                        "assumed (default: %(default)s)")
    p.add_argument("--fixed-fmax", action="store_true", default=not d.free_F_max,
                   help="hold F_max at the static estimate in every dynamic fit (the "
                        "article's procedure); by default the first dynamic fit also fits "
                        "F_max, which the 100-Hz plateau (q < 1) leaves coupled to the "
                        "activation parameters")
    p.add_argument("--joint", action=argparse.BooleanOptionalAction, default=d.joint,
                   help="stop the alternation after round 2's static fit and fit all "
                        "parameters together to every trial (problems/joint.py; needs 2+ "
                        "rounds; --no-joint: the alternation alone; default: %(default)s)")
    p.add_argument("--joint-dxi", type=float, default=d.joint_dxi, metavar="DXI",
                   help="with --joint: grid spacing [h] of the joint fit's pass on the "
                        "refined grid (the only pass with --joint-single-pass; otherwise "
                        "the second, from the first pass's optimum on the default grid); 0 "
                        "skips it (default: %(default)s)")
    p.add_argument("--refine-solver", choices=REFINE_SOLVERS, default=d.refine_solver,
                   help="with --joint: solver of the joint fit's pass on the refined grid: "
                        "IPOPT, or scipy's trust-region least squares (Gauss-Newton steps; "
                        "default: %(default)s)")
    p.add_argument("--joint-single-pass", action=argparse.BooleanOptionalAction,
                   default=d.joint_single_pass,
                   help="with --joint: no first pass on the default grid; the joint fit runs "
                        "once, on the --joint-dxi grid with the --refine-solver, from round "
                        "2's static fit (docs/identification.md; --no-joint-single-pass: a "
                        "first pass on the default grid with IPOPT, then the second; "
                        "default: %(default)s)")
    p.add_argument("--samples-per-step", type=int, default=d.samples_per_step, metavar="K",
                   help="stage 2: collocation steps over up to K samples where the force "
                        "stays within 2e-4 F_max of one step per sample (faster fits; "
                        "docs/numerics.md; default: %(default)s)")
    p.add_argument("--max-iter", type=int, default=d.max_iter,
                   help="IPOPT iteration limit per start (default: 100)")
    p.add_argument("--command-lengths", default=d.command_lengths, metavar="PROTOCOL.csv",
                   help="fit the trials this protocol CSV names (e.g. huxley-casadi design's "
                        "protocol_K.csv, recorded with lab --protocol) on its command lengths "
                        "instead of the recorded, smoothed ones, placed by the one offset "
                        "that matches the recorded lengths best (docs/design.md §4: designed "
                        "ramps need lengths better than a µm)"),
    p.add_argument("--fresh", action="store_true",
                   help="ignore (and overwrite) an existing checkpoint")
    add_quiet(p, "no progress display")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "identify", help="identify one animal's static and dynamic parameters",
        description="Fit the static parameters (F_max [N], l_ce_opt [m], l_see_slack [m], "
                    "eps_pee) to the force-length trials and the dynamic ones (f1, g2, g3 [1/s], "
                    "tau_act, tau_deact [s], kappa) to the sinusoid, force-frequency and ramp "
                    "trials "
                    "(RMSE_rel, docs/model.md Eqn 14) as IPOPT problems, multi-start, "
                    "alternating the two stages, then all of them jointly. Shows progress; "
                    "writes a checkpoint after every start (rerun to resume; Ctrl-C keeps "
                    "finished starts).")
    add_arguments(p)
    p.set_defaults(func=run)


def settings_from(args) -> IdentifySettings:
    """The :class:`IdentifySettings` of parsed ``identify`` arguments."""
    return IdentifySettings(
        starts=args.starts, static_starts=args.static_starts, seed=args.seed,
        max_rounds=args.max_rounds, static_rtol=args.static_rtol, max_iter=args.max_iter,
        free_F_max=not args.fixed_fmax, joint=args.joint, joint_dxi=args.joint_dxi,
        refine_solver=args.refine_solver, joint_single_pass=args.joint_single_pass,
        samples_per_step=args.samples_per_step, workers=args.workers, scheduler=args.scheduler,
        command_lengths=args.command_lengths)


def run(args) -> int:
    settings = settings_from(args).validate()        # every option, before any work
    out = output_directory(args.out)
    if not args.fresh:
        Checkpoint(out / f"animal_{args.animal}.checkpoint.json")   # a bad one, before work
    with progress.console(progress.wanted(args.quiet)):
        identify(args.data, args.animal, settings, out=args.out, fresh=args.fresh,
                 progress=not args.quiet)
    return 0
