"""``huxley-casadi identify``: per-animal identification (MODEL.md §8 steps 1–2).

Writes ``DIR/animal_K.json`` (keys ``animal, static, dynamic, rmse_rel, starts, fim,
provenance`` and the details of both stages), ``DIR/animal_K_static.csv`` and
``DIR/animal_K_dynamic.csv`` (rows like the article's Tables 2 and 3),
``DIR/animal_K_starts.csv`` (every start: stage, round, status, iterations, cost), and
keeps ``DIR/animal_K.checkpoint.json`` so that rerunning the same command resumes.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..grid import DEFAULT_DXI

#: the joint fit's second pass is on the grid of half the default spacing (the value of
#: problems.dynamic.JOINT_REFINED_DXI, which this light module does not import)
JOINT_REFINED_DXI = DEFAULT_DXI / 2
#: the solvers of that pass (``identification.SOLVERS``, likewise not imported here)
REFINE_SOLVERS = ("ipopt", "trf")
#: the procedure that ``identify`` and ``study`` run unless told otherwise, the one that
#: passes the acceptance on every virtual animal (docs/identification.md §5): one stage-1
#: start, stage 2's sensitivity passes over up to two samples per step, and after round
#: 2's stage 1 the joint fit of all parameters in one pass on the JOINT_REFINED_DXI grid,
#: by scipy's trust-region least squares. (With one round there is no joint fit.)
PROCEDURE = dict(static_starts=1, samples_per_step=2, joint=True, joint_single_pass=True,
                 refine_solver="trf")

STATIC_UNITS = {"F_max": "N", "l_ce_opt": "m", "l_see_slack": "m", "eps_pee": "1"}
DYNAMIC_UNITS = {"f1": "1/s", "g2": "1/s", "g3": "1/s", "tau_act": "s", "tau_deact": "s",
                 "kappa": "1"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, metavar="FILE",
                   help="HDF5 recording (docs/data_format.md), e.g. data/virtual_lab.h5")
    p.add_argument("--animal", required=True, metavar="K", help="animal id in the file")
    p.add_argument("--starts", type=int, default=4, metavar="N",
                   help="starts of the dynamic fit, seeded Sobol points (default: %(default)s)")
    p.add_argument("--static-starts", type=int, default=PROCEDURE["static_starts"], metavar="N",
                   help="starts of the static fit (default: %(default)s)")
    p.add_argument("--out", default="results/identification", metavar="DIR",
                   help="output directory (default: %(default)s)")
    p.add_argument("--workers", type=int, default=2, metavar="W",
                   help="worker processes for the starts; 1 runs them in this process "
                        "(default: %(default)s)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the starts on a dask.distributed scheduler at ADDRESS "
                        "(needs the [distributed] extra) instead of local processes")
    p.add_argument("--seed", type=int, default=0, help="seed of the starts (default: %(default)s)")
    p.add_argument("--max-rounds", type=int, default=4,
                   help="largest number of static/dynamic rounds (default: %(default)s)")
    p.add_argument("--static-rtol", type=float, default=1e-3,
                   help="stop the rounds when no static parameter differs by more than "
                        "this relative amount [-] from the values the last dynamic fit "
                        "assumed (default: %(default)s)")
    p.add_argument("--fixed-fmax", action="store_true",
                   help="hold F_max at the static estimate in every dynamic fit (the "
                        "article's procedure); by default the first dynamic fit also fits "
                        "F_max, which the 100-Hz plateau (q < 1) leaves coupled to the "
                        "activation parameters")
    p.add_argument("--joint", action=argparse.BooleanOptionalAction,
                   default=PROCEDURE["joint"],
                   help="stop the alternation after round 2's static fit and fit all "
                        "parameters together to every trial (problems/joint.py; needs 2+ "
                        "rounds; --no-joint: the alternation alone; default: %(default)s)")
    p.add_argument("--joint-dxi", type=float, default=JOINT_REFINED_DXI, metavar="DXI",
                   help="with --joint: grid spacing [h] of the joint fit's pass on the "
                        "refined grid (the only pass with --joint-single-pass; otherwise "
                        "the second, from the first pass's optimum on the default grid); 0 "
                        "skips it (default: %(default)s)")
    p.add_argument("--refine-solver", choices=REFINE_SOLVERS, default=PROCEDURE["refine_solver"],
                   help="with --joint: solver of the joint fit's second pass: IPOPT, or "
                        "scipy's trust-region least squares (Gauss-Newton steps; "
                        "default: %(default)s)")
    p.add_argument("--joint-single-pass", action=argparse.BooleanOptionalAction,
                   default=PROCEDURE["joint_single_pass"],
                   help="with --joint: no first pass on the default grid; the joint fit runs "
                        "once, on the --joint-dxi grid with the --refine-solver, from round "
                        "2's static fit (docs/identification.md; --no-joint-single-pass: a "
                        "first pass on the default grid with IPOPT, then the second; "
                        "default: %(default)s)")
    p.add_argument("--samples-per-step", type=int, default=PROCEDURE["samples_per_step"],
                   metavar="K",
                   help="stage 2: collocation steps over up to K samples where the force "
                        "stays within 2e-4 F_max of one step per sample (faster fits; "
                        "docs/numerics.md; default: %(default)s)")
    p.add_argument("--max-iter", type=int, default=None,
                   help="IPOPT iteration limit per start (default: 100)")
    p.add_argument("--fresh", action="store_true",
                   help="ignore (and overwrite) an existing checkpoint")
    p.add_argument("--quiet", action="store_true", help="no progress display")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "identify", help="identify one animal's static and dynamic parameters",
        description="Fit the static parameters (F_max [N], l_ce_opt [m], l_see_slack [m], "
                    "eps_pee) to the force-length trials and the dynamic ones (f1, g2, g3 [1/s], "
                    "tau_act, tau_deact [s], kappa) to the sinusoid and force-frequency trials "
                    "(RMSE_rel, MODEL.md Eqn 14) as IPOPT problems, multi-start, alternating "
                    "the two stages until the static values settle. Shows progress; writes a "
                    "checkpoint after every start (rerun to resume; Ctrl-C keeps finished starts).")
    add_arguments(p)
    p.set_defaults(func=run)


def _find_animal(animals: dict, key: str, path):
    from ..errors import UserError

    for k, a in animals.items():
        if str(k) == str(key):
            return a
    raise UserError(f"{path}: no animal {key!r} (animals: {', '.join(map(str, animals))})")


def check_joint_dxi(joint_dxi) -> None:
    """``--joint-dxi`` is None (no second pass) or a grid spacing ≥ 0 [h] (UserError)."""
    from ..errors import UserError

    if joint_dxi is not None and not (joint_dxi >= 0 and joint_dxi < float("inf")):
        raise UserError(f"--joint-dxi {joint_dxi}: need a grid spacing ≥ 0 [h] (0 skips the pass)")


def identify(data, animal, out, *, starts=4, static_starts=PROCEDURE["static_starts"],
             workers=2, scheduler=None, seed=0, max_rounds=4, static_rtol=1e-3,
             max_iter=None, fresh=False, free_F_max=True, joint=PROCEDURE["joint"],
             joint_dxi=JOINT_REFINED_DXI, progress=True, stream=None,
             samples_per_step=PROCEDURE["samples_per_step"],
             refine_solver=PROCEDURE["refine_solver"],
             joint_single_pass=PROCEDURE["joint_single_pass"]) -> dict:
    """Identify one animal of the recording ``data`` and write the result files in ``out``.
    The defaults are :data:`PROCEDURE`'s.

    Returns the result dict (the content of ``animal_K.json``).
    """
    from .. import io
    from ..errors import UserError
    from ..identification import Checkpoint, provenance, write_csv, write_json
    from problems import dynamic as dynamic_problem

    t0 = time.perf_counter()
    if starts < 1 or static_starts < 1:
        raise UserError(f"--starts {starts} / --static-starts {static_starts}: need at least 1")
    if workers < 1:
        raise UserError(f"--workers {workers}: need at least 1")
    if samples_per_step < 1:
        raise UserError(f"--samples-per-step {samples_per_step}: need at least 1")
    check_joint_dxi(joint_dxi)
    animals = io.load_animals(data)
    a = _find_animal(animals, animal, data)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"animal_{a.id}"
    ck_path = out / f"{stem}.checkpoint.json"
    if fresh and ck_path.exists():
        ck_path.unlink()
    ckpt = Checkpoint(ck_path)
    ipopt = {"max_iter": int(max_iter)} if max_iter else {}
    if scheduler is None:
        # on a cold cache, every step the fits will load, compiled side by side first
        # (the fits' processes would compile them one after another, or wait for them)
        def say(msg):
            if progress:
                print(f"[animal {a.id}] {msg}", file=stream or sys.stderr, flush=True)

        dynamic_problem.compile_steps(free_F_max=free_F_max, max_rounds=max_rounds,
                                      joint=joint, joint_dxi=joint_dxi, progress=say,
                                      samples_per_step=samples_per_step,
                                      joint_single_pass=joint_single_pass)
    res = dynamic_problem.identify_animal(
        a.trials, a.fibre_length_rest, animal=a.id, n_starts=starts,
        n_static_starts=static_starts, seed=seed, workers=workers, scheduler=scheduler,
        checkpoint=ckpt, max_rounds=max_rounds, static_rtol=static_rtol, ipopt=ipopt,
        free_F_max=free_F_max, joint=joint, joint_dxi=joint_dxi or None, progress=progress,
        stream=stream, samples_per_step=samples_per_step, refine_solver=refine_solver,
        joint_single_pass=joint_single_pass)
    d = res.to_dict()
    d["provenance"] = provenance(
        dict(data=str(data), animal=str(a.id), starts=starts, static_starts=static_starts,
             workers=workers, scheduler=scheduler, max_rounds=max_rounds,
             static_rtol=static_rtol, free_F_max=res.options["free_F_max"],
             joint=res.options["joint"], joint_dxi=res.options.get("joint_dxi"), ipopt=ipopt,
             samples_per_step=samples_per_step,
             **{k: res.options[k] for k in ("refine_solver", "joint_single_pass")
                if k in res.options},
             start_method="sobol (scrambled)",
             simulation_method="collocation"),
        seeds=dict(static=seed, dynamic=seed + 1), wall_time=time.perf_counter() - t0,
        checkpoint=str(ck_path), units={**STATIC_UNITS, **DYNAMIC_UNITS, "rmse_rel": "% of F_max"})
    write_json(out / f"{stem}.json", d)
    P = res.params
    write_csv(out / f"{stem}_static.csv",
              ["animal"] + [f"{n} [{u}]" for n, u in STATIC_UNITS.items()] + ["RMSE [% F_max]"],
              [[a.id] + [getattr(P, n) for n in STATIC_UNITS] + [res.static_rmse_fmax]])
    write_csv(out / f"{stem}_dynamic.csv",
              ["animal"] + [f"{n} [{u}]" for n, u in DYNAMIC_UNITS.items()] + ["RMSE_rel [%]"],
              [[a.id] + [getattr(P, n) for n in DYNAMIC_UNITS] + [res.rmse_rel]])
    rows = []
    for fr in res.fits:
        for s in fr.starts:
            rows.append([fr.label, s.index + 1, s.status, "failed" if s.failed else
                         ("flagged" if s.flagged else "ok"), s.iterations, s.cost, s.rmse,
                         s.n_eval, s.wall_time])
    write_csv(out / f"{stem}_starts.csv",
              ["fit", "start", "ipopt_status", "state", "iterations", "cost", "rmse", "evaluations",
               "wall_time [s]"], rows)
    if progress:
        print(summary(d), file=stream or sys.stderr, flush=True)
    return d


def summary(d: dict) -> str:
    lines = [f"animal {d['animal']}: RMSE_rel {d['rmse_rel']:.3f} % (dynamic), static RMSE "
             f"{d['static_rmse']:.3f} % F_max, {d['provenance']['wall_time']:.0f} s"]
    lines.append("  static:  " + ", ".join(f"{k} = {v:.5g}" for k, v in d["static"].items()))
    lines.append("  dynamic: " + ", ".join(f"{k} = {v:.4g}" for k, v in d["dynamic"].items()))
    nf = sum(s["failed"] for s in d["starts"])
    lines.append(f"  dynamic starts: {len(d['starts'])}, failed {nf}: " + "; ".join(
        f"{s['index'] + 1}: {s['status']} ({s['iterations']} it, RMSE {s['rmse_rel'] if s['rmse_rel'] is not None else float('nan'):.3f} %)"
        for s in d["starts"]))
    fim = d.get("fim")
    if fim:
        for w in fim["weak_directions"]:
            lines.append(f"  weak direction: {w['combination']} (s.e. {w['se']:.3g})")
    return "\n".join(lines)


def run(args) -> int:
    identify(args.data, args.animal, args.out, starts=args.starts,
             static_starts=args.static_starts, workers=args.workers, scheduler=args.scheduler,
             seed=args.seed, max_rounds=args.max_rounds, static_rtol=args.static_rtol,
             max_iter=args.max_iter, fresh=args.fresh, free_F_max=not args.fixed_fmax,
             joint=args.joint, joint_dxi=args.joint_dxi, progress=not args.quiet,
             samples_per_step=args.samples_per_step, refine_solver=args.refine_solver,
             joint_single_pass=args.joint_single_pass)
    return 0


def main(argv=None) -> int:
    """Entry point of ``scripts/identify_animal.py`` (same options, exit codes of the CLI)."""
    from ..errors import SolverFailure, UserError

    p = argparse.ArgumentParser(prog="identify_animal.py", description=__doc__.splitlines()[0])
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run(args)
    except UserError as e:
        print(f"identify_animal.py: error: {e}", file=sys.stderr)
        return 1
    except SolverFailure as e:
        print(f"identify_animal.py: solver failure: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("identify_animal.py: interrupted; finished starts are in the checkpoint",
              file=sys.stderr)
        return 130
