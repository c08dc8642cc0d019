"""Validate the experiment design on the virtual laboratory (docs/design.md).

For each animal (default 2, 7, 8, 9): the before-fit is the default procedure's
identification of the shipped data (``results/study_nine_archive/animal_K.json``); the
design recommends k = 3 trials (``--criterion``, default target:g2) of the default
candidate grid. The virtual laboratory then records, with the same measurement model and
a new root seed (``--seed``):

* the 3 designed trials;
* ``--draws`` sets of 3 trials drawn at random (seeded) from the same candidates;
* 3 repeats of shipped-protocol trials (the 3 of the shipped dynamic protocol that the
  same criterion ranks best), and, predicted only, the whole shipped protocol recorded
  3 more times (its information × 4).

Each set is refitted cheaply (:func:`huxley_casadi.design.refit.refit`: the existing data
through their quadratic model at the before-fit, the new trials simulated exactly), and
the realised s.e. and the error of g2 against the truth are compared with the
prediction. ``--full-refit`` also refits the designed set by trust-region least squares
over every dynamic trial and the new ones (the dynamic parameters, the static ones held
at the before-fit; one warm start), to check the cheap refit. ``--lengths command`` fits
the new trials on the protocol's command lengths instead of the recorded 12-bit ones
(:func:`huxley_casadi.protocol.with_command_lengths`, as ``identify --command-lengths``).

Writes ``results/design_validation/summary.json`` and ``summary.md`` and, per animal,
the design's files under ``animal_K/``. Prints its timings (noisy on a shared machine).

    python scripts/validate_design.py [--animals 2,7,8,9] [--draws 8] [--workers 2]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: ``--grid small``: a third of the default candidates (the sinusoids at 2–5 Hz and 0.25–0.5
#: mm with 5 or 8 pulses, the isometric trains at 0 and +0.5 mm of 0.1 and 0.3 s, every
#: ramp), for a machine shared with other work
SMALL_GRID = dict(amplitudes_mm=(0.25, 0.5), frequencies=(2.0, 3.0, 4.0, 5.0), pulses=(5, 8),
                  iso_rates=(50.0, 100.0, 150.0), iso_durations=(0.1, 0.3),
                  iso_offsets_mm=(0.0, 0.5))


def _renamed(trials, prefix):
    return [replace(tr, name=f"{prefix}{tr.name}") for tr in trials]


def shipped_candidates(P):
    from huxley_casadi import protocol
    from huxley_casadi.design.candidates import Candidate, on_samples
    trs = protocol.force_frequency_trials(P) + protocol.sinusoid_trials(P)
    return [Candidate(tr.name, "shipped", dict(tr.meta), on_samples(tr)) for tr in trs]


def full_refit(data, animal, before, new_trials):
    """Dynamic parameters over every dynamic trial plus the new ones (TRF, one warm start,
    steps over up to two samples as in the identification's stage 2)."""
    from huxley_casadi.cost import Eqn14Residual
    from huxley_casadi.estimation import DYNAMIC_BOUNDS, LeastSquaresProblem, ParameterSpace, fit
    from huxley_casadi.io import load_animals
    from huxley_casadi.parameters import DYNAMIC
    from huxley_casadi.problems import dynamic as dynamic_problem
    a = load_animals(data)[animal]
    trials = dynamic_problem.dynamic_trials(a.trials) + list(new_trials)
    res = Eqn14Residual([tr.t for tr in trials], [tr.force for tr in trials], before.F_max)
    space = ParameterSpace.from_bounds(DYNAMIC_BOUNDS)
    pb = LeastSquaresProblem(label=f"animal {animal} design refit", trials=trials,
                             residual=res, base=before, space=space,
                             sens_names=dynamic_problem.SENS_NAMES, solver="trf",
                             samples_per_step=2)
    z = space.to_z({n: getattr(before, n) for n in DYNAMIC})[None, :]
    f = fit(pb, z, workers=1)
    ident = f.identifiability
    return dict(g2=f.params.g2, se_log_g2=float(ident.se[list(ident.names).index("g2")]),
                status=f.starts[0].status, wall_time=f.wall_time)


def run_animal(k, args):
    from huxley_casadi import protocol, virtual_lab
    from huxley_casadi.design.candidates import CandidateSettings, candidate_trials
    from huxley_casadi.design.criteria import Criterion
    from huxley_casadi.design.information import NAMES, existing_information, information
    from huxley_casadi.design.refit import refit
    from huxley_casadi.design.selection import select, total_information
    from huxley_casadi.design.information import standard_errors
    from huxley_casadi.io import load_animals
    from huxley_casadi.workflows.design import DesignSettings, design_experiments
    from huxley_casadi.workflows.energetics import truth_parameters
    from huxley_casadi.workflows.results import IdentificationResult

    t0 = time.perf_counter()
    out = Path(args.out) / f"animal_{k}"
    fit = IdentificationResult.load(Path(args.before) / f"animal_{k}.json")
    P = fit.parameters
    truth = truth_parameters(args.data, k)
    ig2 = NAMES.index("g2")
    M0, sigma = existing_information(fit.fim, NAMES)
    cached = out / f"design_{k}.json"
    fims = None
    cs = CandidateSettings(families=tuple(args.families.split(",")),
                           **(SMALL_GRID if args.grid == "small" else {}))
    if cached.exists() and not args.fresh:
        old = json.loads(cached.read_text())["candidates"]
        if [c["name"] for c in old] == [c.name for c in candidate_trials(P, cs)]:
            fims = [np.array(c["fim"]) for c in old]
    d = design_experiments(fit, args.data, criterion=args.criterion, k=3, out=out,
                           settings=DesignSettings(workers=1), fims=fims, progress=False,
                           candidate_settings=cs)
    if fims is not None:
        d.timing.update({k: v for k, v in json.loads(cached.read_text())["timing"].items()
                         if k.startswith("sensitivities")})
    t_design = time.perf_counter() - t0
    crit = d.criterion
    # D-optimal on the same information (predicted only)
    dD = select(M0, d.fims, 3, Criterion.parse("D", NAMES, M0).loss, "exchange")
    # shipped-protocol repeats: the best 3 of the shipped dynamic trials
    ship = shipped_candidates(P)
    ship_info = information([c.trial for c in ship], P, sigma, NAMES)
    s_sel = select(M0, [i.fim for i in ship_info], 3, crit.loss, "exchange")
    # random draws from the same candidates (seeded)
    rng = np.random.default_rng([args.seed, k])
    ok = [i for i, st in enumerate(d.statuses) if not st.startswith("failed")]
    draws = [list(rng.choice(ok, 3, replace=False)) for _ in range(args.draws)]
    sets = {"designed": _renamed([c.trial for c in d.recommended], "d_"),
            "shipped": _renamed([ship[i].trial for i in s_sel.chosen], "s_")}
    for j, dr in enumerate(draws):
        sets[f"random{j}"] = _renamed([d.candidates[i].trial for i in dr], f"r{j}_")
    pred = {"designed": d.se_after,
            "shipped": standard_errors(s_sel.fim)}
    for j, dr in enumerate(draws):
        pred[f"random{j}"] = standard_errors(total_information(M0, d.fims, dr))
    # record every set with the virtual lab (same measurement model, new root seed)
    csv = out / "validation_protocol.csv"
    protocol.write_protocol_csv(csv, [tr for v in sets.values() for tr in v], P.l_mtc_opt,
                                P.pulse_width)
    h5 = out / "validation_lab.h5"
    c12 = float(__import__("h5py").File(args.data, "r")["provenance"].attrs["c12_factor"])
    virtual_lab.generate(h5, seed=args.seed, animals=[k], trials=["fl_0.00mm"],
                         c12_factor=c12, force=True, progress=False, protocol_file=csv)
    recorded = load_animals(h5)[k].trials
    if args.lengths == "command":
        # the motor's command (the protocol CSV, placed by the least-squares offset) with
        # the recorded force, instead of the recorded 12-bit position (docs/design.md §4;
        # what identify --command-lengths does)
        recorded, _ = protocol.with_command_lengths(recorded, csv, animal=k)
    rec = {tr.name: tr for tr in recorded}
    rows = {}
    for name, trs in sets.items():
        r = refit(P, M0, sigma, [rec[tr.name] for tr in trs], NAMES)
        rows[name] = dict(trials=[tr.name for tr in trs], predicted_se_g2=float(pred[name][ig2]),
                          realised_se_g2=float(r.se[ig2]), g2=r.params.g2,
                          g2_error=r.params.g2 / truth.g2 - 1.0, converged=r.converged,
                          iterations=r.iterations, sigma_new=r.sigma_new, message=r.message)
    if args.full_refit:
        rows["designed"]["full_refit"] = full_refit(args.data, k, P,
                                                    [rec[tr.name] for tr in sets["designed"]])
    rand = [rows[f"random{j}"]["realised_se_g2"] for j in range(args.draws)]
    return dict(animal=k, truth_g2=truth.g2, before_g2=P.g2,
                before_error=P.g2 / truth.g2 - 1.0,
                before_se_g2=float(fit.fim["se_log"][list(fit.fim["names"]).index("g2")]),
                before_se_g2_fim=float(d.se_before[ig2]),
                designed=[c.name for c in d.recommended],
                d_optimal=[d.candidates[i].name for i in dD.chosen],
                d_optimal_se_g2=float(standard_errors(dD.fim)[ig2]),
                shipped=[ship[i].name for i in s_sel.chosen],
                whole_protocol_x4_se_g2=float(d.se_before[ig2] / 2.0),
                random_median_se_g2=float(np.median(rand)), sets=rows,
                n_candidates=len(d.candidates), design_timing=d.timing,
                wall_time=time.perf_counter() - t0, design_wall_time=t_design)


def summary_md(results, args) -> str:
    L = ["# Experiment design on the virtual laboratory", "",
         f"`python scripts/validate_design.py --criterion {args.criterion} --draws "
         f"{args.draws} --seed {args.seed} --grid {args.grid} --lengths {args.lengths}`; "
         f"before-fits from `{args.before}`. s.e. are of "
         "log g2; 'error' is g2 / truth − 1.", "",
         "| animal | before: g2 error, s.e. (fit / FIM) | designed trials | designed: "
         "predicted s.e. | realised s.e. | g2 error | random: median realised s.e. | "
         "shipped ×3 trials: realised s.e., error | whole protocol ×4: predicted s.e. |",
         "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        s = r["sets"]
        L.append(f"| {r['animal']} | {r['before_error']:+.1%}, {r['before_se_g2']:.3f} / "
                 f"{r['before_se_g2_fim']:.3f} | {'; '.join(r['designed'])} | "
                 f"{s['designed']['predicted_se_g2']:.3f} | {s['designed']['realised_se_g2']:.3f}"
                 f" | {s['designed']['g2_error']:+.1%} | {r['random_median_se_g2']:.3f} | "
                 f"{s['shipped']['realised_se_g2']:.3f}, {s['shipped']['g2_error']:+.1%} | "
                 f"{r['whole_protocol_x4_se_g2']:.3f} |")
    L += ["", "Per set (predicted / realised s.e. of log g2, g2 error, refit iterations):", ""]
    for r in results:
        L.append(f"* animal {r['animal']} (run {r['wall_time']:.0f} s, design "
                 f"{r['design_wall_time']:.0f} s, {r['n_candidates']} candidates whose "
                 f"sensitivities took {r['design_timing'].get('sensitivities_cpu', 0):.0f} s "
                 f"of CPU; D-optimal "
                 f"set {', '.join(r['d_optimal'])}: predicted {r['d_optimal_se_g2']:.3f}):")
        for name, s in r["sets"].items():
            extra = ""
            if "full_refit" in s:
                fr = s["full_refit"]
                extra = (f"; full refit: g2 error {fr['g2'] / r['truth_g2'] - 1:+.1%}, s.e. "
                         f"{fr['se_log_g2']:.3f}, {fr['status']}, {fr['wall_time']:.0f} s")
            L.append(f"  * {name}: {s['predicted_se_g2']:.3f} / {s['realised_se_g2']:.3f}, "
                     f"{s['g2_error']:+.1%}, {s['iterations']} it"
                     f"{'' if s['converged'] else ' (not converged: ' + s['message'] + ')'}"
                     f"{extra}")
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=str(ROOT / "data" / "virtual_lab.h5"))
    p.add_argument("--before", default=str(ROOT / "results" / "study_nine_archive"))
    p.add_argument("--animals", default="2,7,8,9")
    p.add_argument("--criterion", default="target:g2")
    p.add_argument("--draws", type=int, default=8)
    p.add_argument("--grid", choices=("default", "small"), default="default",
                   help="the candidate grid (default: CandidateSettings'; small: SMALL_GRID)")
    p.add_argument("--families", default="sinusoid,isometric,ramp",
                   help="candidate families (comma-separated)")
    p.add_argument("--seed", type=int, default=777)
    p.add_argument("--workers", type=int, default=2, help="animals at once")
    p.add_argument("--lengths", choices=("recorded", "command"), default="recorded",
                   help="the new trials' lengths in the refits: the recorded 12-bit position "
                        "(smoothed) or the protocol's command")
    p.add_argument("--full-refit", action="store_true")
    p.add_argument("--fresh", action="store_true", help="recompute the candidates' FIMs")
    p.add_argument("--out", default=str(ROOT / "results" / "design_validation"))
    args = p.parse_args(argv)
    from huxley_casadi.processes import run_in_processes
    animals = [int(a) for a in args.animals.split(",")]
    Path(args.out).mkdir(parents=True, exist_ok=True)
    results = []
    t0 = time.perf_counter()

    def done(r):
        results.append(r)
        print(f"animal {r['animal']}: done in {r['wall_time']:.0f} s "
              f"(designed realised s.e. {r['sets']['designed']['realised_se_g2']:.3f})",
              file=sys.stderr, flush=True)

    run_in_processes(run_animal, [(k, args) for k in animals], args.workers, done)
    results.sort(key=lambda r: animals.index(r["animal"]))
    out = Path(args.out)
    (out / "summary.json").write_text(json.dumps(results, indent=2, default=float) + "\n")
    (out / "summary.md").write_text(summary_md(results, args))
    print(summary_md(results, args))
    print(f"total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
