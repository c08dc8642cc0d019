#!/usr/bin/env python
"""Acceptance of the identification on the virtual laboratory (docs/identification.md §5).

    python scripts/acceptance_identification.py [--data data/virtual_lab.h5]
        [--animals 1-9] [--out results/identification] [--workers 2] [--starts 4]
        [--static-starts N] [--doc results/identification_virtual_lab.md] [--crossval]
        [--report-only] [--[no-]joint] [--joint-dxi DXI] [--[no-]joint-single-pass]
        [--samples-per-step K] [--refine-solver ipopt|trf]

The identification options default to ``identify``'s (``IdentifySettings()``).

Identifies every animal (resuming from the checkpoints in ``--out``; with
``--report-only`` it takes the finished ``animal_K.json`` there instead — e.g. after
animals were run side by side in several processes), then compares with
the truth recorded in the file's provenance and prints (and writes to ``--doc``):

* per animal, recovered against truth for every static and dynamic parameter;
* the dynamic fit's RMSE_rel against the RMSE_rel of the truth parameters on the same data
  (criterion: within 0.05 percentage points — the noise floor);
* static parameters within 2 % of truth; dynamic parameters within 10 % of truth, or, where
  not, whether the identifiability analysis explains it: the deviation lies within three
  standard errors of the fit (log scale) and the parameter takes part in a poorly
  determined eigen-direction, which is named.

The judgements are also written to ``--out``/acceptance.json, merged with those of earlier
runs (animals run in other processes keep theirs); a report of finished results takes the
truth's RMSE_rel from there when the data file, the grid and the model revision are the
same (:func:`floor_key`).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path


import huxley_casadi as hc
from huxley_casadi import io
from huxley_casadi.commands import crossval as crossval_cmd
from huxley_casadi.commands.common import script_main
from huxley_casadi.cost import Eqn14Residual
from huxley_casadi.estimation import fresh_simulator
from huxley_casadi.grid import DEFAULT_DXI
from huxley_casadi.model import MODEL_REVISION
from huxley_casadi.problems.dynamic import dynamic_trials
from huxley_casadi.problems.settings import REFINE_SOLVERS, IdentifySettings
from huxley_casadi.records import file_sha256
# the acceptance's tolerances are the report's: static and dynamic parameters [relative],
# RMSE_rel above the truth's [percentage points]
from huxley_casadi.reporting.tables import (TOL_DYNAMIC as DYNAMIC_TOL,
                                            TOL_RMSE_PP as FLOOR_TOL,
                                            TOL_STATIC as STATIC_TOL)


def _animals(s: str) -> list[str]:
    out = []
    for part in s.split(","):
        a, _, b = part.partition("-")
        out += [str(k) for k in range(int(a), int(b) + 1)] if b else [a]
    return out


def truth_rmse(animal, P, dxi: float | None = None) -> float:
    """RMSE_rel of the truth parameters on the animal's dynamic trials (Eqn 14, truth F_max),
    simulated on the grid of spacing ``dxi`` [h] (default: the library's), the grid of the
    reported fit."""

    trs = dynamic_trials(animal.trials, f"animal {animal.id}")
    res = Eqn14Residual([t.t for t in trs], [t.force for t in trs], P.F_max)
    return res.rmse([fresh_simulator(t, "collocation", P.pulse_width, dxi or DEFAULT_DXI)
                     .run(P).force for t in trs])


def floor_key(data, dxi: float | None) -> str:
    """What the truth's RMSE_rel depends on: the data file's bytes, the grid and the model
    revision. ``acceptance.json`` keeps each animal's floor under this key, so a report of
    finished results does not simulate the truth again (minutes per animal on a fine grid)."""

    return f"{file_sha256(data)[:16]} dxi={dxi or DEFAULT_DXI:g} revision={MODEL_REVISION}"


def judge(d: dict, P, floor: float) -> dict:
    """The acceptance checks of one animal's result ``d`` against truth ``P``."""
    import huxley_casadi as hc

    out = dict(static={}, dynamic={}, floor=floor, rmse=d["rmse_rel"])
    for n in hc.STATIC:
        e = d["static"][n] / getattr(P, n) - 1
        out["static"][n] = dict(value=d["static"][n], truth=getattr(P, n), rel_err=e,
                                ok=abs(e) <= STATIC_TOL)
    fim = d.get("fim") or {}
    names = fim.get("names", [])
    se = dict(zip(names, fim.get("se_log", []) or []))
    weak = fim.get("weak_directions", [])
    for n in hc.DYNAMIC:
        e = d["dynamic"][n] / getattr(P, n) - 1
        dlog = math.log(d["dynamic"][n] / getattr(P, n))
        s = se.get(n)
        in_weak = [w["combination"] for w in weak if abs(w["vector"].get(n, 0.0)) >= 0.3]
        explained = (abs(e) > DYNAMIC_TOL and s is not None and abs(dlog) <= 3 * s
                     and bool(in_weak))
        out["dynamic"][n] = dict(value=d["dynamic"][n], truth=getattr(P, n), rel_err=e,
                                 se_log=s, ok=abs(e) <= DYNAMIC_TOL, explained=explained,
                                 weak=in_weak)
    out["floor_ok"] = d["rmse_rel"] - floor <= FLOOR_TOL
    out["static_ok"] = all(v["ok"] for v in out["static"].values())
    out["dynamic_ok"] = all(v["ok"] or v["explained"] for v in out["dynamic"].values())
    out["ok"] = out["floor_ok"] and out["static_ok"] and out["dynamic_ok"]
    return out


def _used(results: dict, option: str, missing: str = "?") -> str:
    """The value of an identification option over the results (from their provenance;
    ``missing`` where a result does not record it)."""
    vals = sorted({str(d.get("provenance", {}).get("options", {}).get(option, missing))
                   for d in results.values()})
    return "/".join(vals)


def _used_prov(results: dict, key: str) -> str:
    """A provenance entry over the results (``?`` where a result lacks it)."""
    return "/".join(sorted({str(d.get("provenance", {}).get(key, "?")) for d in results.values()}))


def _start_minutes(out, k) -> str:
    """The summed wall time of every start of animal k's fits [min], from its starts table
    (the compute time, also when the last run resumed finished starts from a checkpoint)."""
    import csv

    path = Path(out, f"animal_{k}_starts.csv")
    if not path.exists():
        return "–"
    with path.open() as fh:
        return f"{sum(float(r['wall_time [s]']) for r in csv.DictReader(fh)) / 60:.1f}"


def report(results: dict, judged: dict, timing: dict, args) -> str:
    import huxley_casadi as hc

    L = ["# Identification on the virtual laboratory (acceptance)", "",
         f"Generated by `scripts/acceptance_identification.py` from `{args.data}` "
         f"({_used(results, 'starts')} dynamic and {_used(results, 'static_starts')} static "
         f"start(s) per animal, {_used(results, 'workers')} "
         f"worker process(es) per animal, F_max free in the first stage 2: "
         f"{_used(results, 'free_F_max')}; joint fit at the end: {_used(results, 'joint')}, "
         f"its second pass on the grid of spacing (h): {_used(results, 'joint_dxi')}, "
         f"solved by: {_used(results, 'refine_solver', 'ipopt')}, without a first pass on "
         f"the default grid: {_used(results, 'joint_single_pass', 'False')}; "
         f"huxley_casadi {hc.__version__}, model revision "
         f"{_used_prov(results, 'model_revision')}). Truth: the parameters recorded in the file's "
         "provenance. Criteria: dynamic RMSE_rel within 0.05 percentage points of the truth's "
         "on the same data; static parameters within 2 %; dynamic parameters within 10 %, or "
         "the deviation within 3 standard errors (log scale) of the fit with the parameter "
         "part of a poorly determined eigen-direction (s.e. > 10 %).", ""]
    n_file = getattr(args, "n_file_animals", None)
    L += [f"Animals judged: {', '.join(results)}" + (f" of the {n_file} in the file" if n_file else "")
          + ".", ""]
    L += ["## Summary", "",
          "| animal | RMSE_rel fit (%) | RMSE_rel truth (%) | Δ (pp) | static ≤ 2 % | dynamic ≤ 10 % or explained | rounds | failed starts | wall of the last run (min) | all starts (min) | pass |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for k, j in judged.items():
        d = results[k]
        nf = sum(s["failed"] for s in d["starts"])
        nr = max(r["round"] for r in d["rounds"])
        L.append(f"| {k} | {d['rmse_rel']:.3f} | {j['floor']:.3f} | {d['rmse_rel'] - j['floor']:+.3f} "
                 f"| {'yes' if j['static_ok'] else 'no'} | {'yes' if j['dynamic_ok'] else 'no'} "
                 f"| {nr} | {nf} of {len(d['starts'])} | {timing[k] / 60:.1f} | "
                 f"{_start_minutes(args.out, k)} | {'**pass**' if j['ok'] else '**FAIL**'} |")
    L.append("")
    L += ["## Static parameters (recovered / truth − 1)", "",
          "| animal | " + " | ".join(hc.STATIC) + " | static RMSE (% F_max) |",
          "|---" * (len(hc.STATIC) + 2) + "|"]
    for k, j in judged.items():
        L.append(f"| {k} | " + " | ".join(
            f"{v['value']:.4g} ({v['rel_err']:+.2%})" for v in j["static"].values())
            + f" | {results[k]['static_rmse']:.3f} |")
    L.append("")
    L += ["## Dynamic parameters (recovered (recovered / truth − 1) [s.e. of log])", "",
          "| animal | " + " | ".join(hc.DYNAMIC) + " |", "|---" * (len(hc.DYNAMIC) + 1) + "|"]
    for k, j in judged.items():
        cells = []
        for v in j["dynamic"].values():
            mark = "" if v["ok"] else (" ✓ident." if v["explained"] else " ✗")
            se = f" [{v['se_log']:.2g}]" if v["se_log"] is not None else ""
            cells.append(f"{v['value']:.3g} ({v['rel_err']:+.1%}){se}{mark}")
        L.append(f"| {k} | " + " | ".join(cells) + " |")
    L.append("")
    L += ["## Poorly determined directions (eigen-decomposition of the Fisher information, "
          "log parameters; s.e. > 10 %)", ""]
    for k, d in results.items():
        weak = (d.get("fim") or {}).get("weak_directions", [])
        txt = "; ".join(f"{w['combination']} (s.e. {w['se']:.2g})" for w in weak) or "none"
        L.append(f"- animal {k}: {txt}")
    L.append("")
    L += ["## Rounds (stage 1 / stage 2 alternation)", "",
          "| animal | round | stage | F_max (mN) | RMSE | max change of the static values | wall of the last run (min) |",
          "|---|---|---|---|---|---|---|"]
    for k, d in results.items():
        for r in d["rounds"]:
            if r["stage"] == "static":
                fm, rm = r["values"]["F_max"], f"{r['rmse']:.4f} % (of F_ref)"
                ch = r["max_rel_change"]
                ch = "–" if ch is None or not math.isfinite(ch) else f"{ch:.2%}"
            else:
                fm = r.get("F_max", math.nan)
                rm = f"{r['rmse_rel']:.3f} % RMSE_rel" + (" (F_max free)" if r.get("F_max_free") else "")
                ch = ""
            L.append(f"| {k} | {r['round']} | {r['stage']} | {fm * 1e3:.3f} | {rm} | {ch} | "
                     f"{r['wall_time'] / 60:.1f} |")
    L.append("")
    L += ["## Starts (stage 2, first round)", "",
          "| animal | start | IPOPT status | iterations | RMSE_rel (%) | wall (s) |", "|---|---|---|---|---|---|"]
    for k, d in results.items():
        for s in d["starts"]:
            rm = f"{s['rmse_rel']:.3f}" if s["rmse_rel"] is not None else "–"
            L.append(f"| {k} | {s['index'] + 1} | {s['status']}{' (failed)' if s['failed'] else ''} "
                     f"| {s['iterations']} | {rm} | {s['wall_time']:.0f} |")
    L.append("")
    total = sum(timing.values())
    L.append(f"Sum of the per-animal wall times: {total / 60:.1f} min "
             f"({total / 3600:.2f} h) for {len(results)} animal(s) (animals run side by "
             f"side take less elapsed time).")
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    d = IdentifySettings()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="data/virtual_lab.h5")
    ap.add_argument("--animals", type=_animals, default=[str(k) for k in range(1, 10)])
    ap.add_argument("--out", default="results/identification")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--starts", type=int, default=d.starts)
    ap.add_argument("--static-starts", type=int, default=d.static_starts, metavar="N",
                    help="identify --static-starts (stage 1's starts in the first round; "
                         "default: %(default)s)")
    ap.add_argument("--seed", type=int, default=d.seed)
    ap.add_argument("--doc", default="results/identification_virtual_lab.md")
    ap.add_argument("--crossval", action="store_true", help="also write the cross-validation matrix")
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--joint", action=argparse.BooleanOptionalAction,
                    default=d.joint,
                    help="end each animal's procedure with the joint fit of all parameters "
                         "(identify --joint; default: %(default)s)")
    ap.add_argument("--joint-dxi", type=float, default=None, metavar="DXI",
                    help="grid spacing [h] of the joint fit's second pass (identify "
                         "--joint-dxi; default: identify's; 0 skips it)")
    ap.add_argument("--samples-per-step", type=int, default=d.samples_per_step,
                    metavar="K",
                    help="identify --samples-per-step (stage 2's collocation steps over up "
                         "to K samples; default: %(default)s)")
    ap.add_argument("--refine-solver", choices=REFINE_SOLVERS, default=d.refine_solver,
                    help="identify --refine-solver (with --joint; default: %(default)s)")
    ap.add_argument("--joint-single-pass", action=argparse.BooleanOptionalAction,
                    default=d.joint_single_pass,
                    help="identify --joint-single-pass (with --joint; default: %(default)s)")
    ap.add_argument("--report-only", action="store_true",
                    help="judge the results already in --out (animal_K.json) without "
                         "identifying anything; an animal without a result is an error")
    args = ap.parse_args(argv)

    prov = io.read_provenance(args.data)
    if "truth" not in prov:
        print(f"{args.data}: no truth parameters in the provenance (not a virtual-lab file)",
              file=sys.stderr)
        return 1
    animals = io.load_animals(args.data)
    args.n_file_animals = len(animals)
    results, judged, timing = {}, {}, {}
    # earlier runs' judgements (other animals, run in other processes) are kept, not lost
    acc_path = Path(args.out, "acceptance.json")
    stored = json.loads(acc_path.read_text()) if acc_path.exists() else {}
    for k in args.animals:
        t0 = time.perf_counter()
        if args.report_only:
            path = Path(args.out, f"animal_{k}.json")
            if not path.exists():
                print(f"{path}: no result for animal {k} (run without --report-only)",
                      file=sys.stderr)
                return 1
            d = json.loads(path.read_text())
        else:
            extra = {} if args.joint_dxi is None else {"joint_dxi": args.joint_dxi}
            s = IdentifySettings(starts=args.starts, samples_per_step=args.samples_per_step,
                                 refine_solver=args.refine_solver,
                                 joint_single_pass=args.joint_single_pass,
                                 static_starts=args.static_starts, workers=args.workers,
                                 seed=args.seed, joint=args.joint, **extra)
            d = hc.identify(args.data, k, s, out=args.out, progress=not args.quiet).data
        timing[k] = 0.0 if args.report_only else time.perf_counter() - t0
        # the wall time of a resumed run is the one recorded when it was computed
        timing[k] = max(timing[k], float(d["provenance"].get("wall_time", 0.0)))
        tt = prov["truth"][k]
        P = hc.Parameters.from_dict({n: v for n, v in tt.items() if n in hc.Parameters.NAMES})
        a = next(v for kk, v in animals.items() if str(kk) == k)
        results[k] = d
        # the truth's RMSE on the grid the reported values were fitted on
        dxi = (d["provenance"].get("options", {}).get("joint_dxi")
               if d["provenance"].get("options", {}).get("joint") else None)
        key = floor_key(args.data, dxi)
        old = stored.get(k, {})
        floor = old["floor"] if old.get("floor_key") == key else truth_rmse(a, P, dxi)
        judged[k] = {**judge(d, P, floor), "floor_key": key}
        j = judged[k]
        print(f"animal {k}: RMSE_rel {d['rmse_rel']:.3f} % (truth {j['floor']:.3f} %), static "
              f"{'ok' if j['static_ok'] else 'NOT ok'}, dynamic {'ok' if j['dynamic_ok'] else 'NOT ok'}, "
              f"{timing[k] / 60:.1f} min", flush=True)
        # the report so far, after every animal (a long run can be stopped and resumed)
        text = report(results, judged, timing, args)
        Path(args.doc).parent.mkdir(parents=True, exist_ok=True)
        Path(args.doc).write_text(text)
        stored.update({kk: {**jj, "wall_time": timing[kk]} for kk, jj in judged.items()})
        acc_path.write_text(json.dumps(stored, indent=1, default=float))
    print(text)
    if args.crossval and len(results) > 1:
        script_main(crossval_cmd, "crossvalidate.py",
                    ["--data", args.data, "--results", args.out, "--workers", str(args.workers)])
    return 0 if all(j["ok"] for j in judged.values()) else 3


if __name__ == "__main__":
    sys.exit(main())
