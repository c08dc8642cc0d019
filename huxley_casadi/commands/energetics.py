"""``huxley-casadi energetics``: fit c1, c2, c3 of one animal (MODEL.md §7, §8 step 3).

Simulates the first cycle of each metabolic trial with the animal's parameters (identified:
``--params animal_K.json``; or, on virtual data, ``--truth``), fits the costs by constrained
least squares and writes to ``DIR``:

* ``energetics_K.json`` — ``c1, c2, c3``, ``c1_se, c2_se, c3_se``, ``rmse_pct``,
  ``rmse_w_per_kg``, per-trial ``predicted`` and ``measured`` power, ``trials`` (details),
  ``unconstrained``, ``force_rmse_rel_pct``, ``reference`` (the truth costs when the file
  has them), ``provenance``;
* ``energetics_K_table5.csv``, ``energetics_K_conditions.csv``, ``energetics_K_trials.csv``
  and ``energetics_K.md`` (:mod:`huxley_casadi.energetics_report`);
* with ``--figures``: ``energetics_K_fig3.png``, ``energetics_K_fig4.png``,
  ``energetics_K_workloops.png`` (:mod:`huxley_casadi.energetics_figures`).

``--collect DIR`` instead gathers every ``energetics_*.json`` of DIR into the across-animal
Table 5 (``energetics_table5.csv``, ``energetics_conditions.csv``,
``energetics_summary.md``) and Fig. 4 (``energetics_fig4.png``).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

DEFAULT_OUT = "results/energetics"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", metavar="FILE",
                   help="HDF5 recording (docs/data_format.md), e.g. data/virtual_lab.h5; "
                        "metabolic trials carry p_met [W/kg], r_F [-], frequency [Hz]")
    p.add_argument("--animal", metavar="K", help="animal id in the file")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--params", metavar="JSON",
                     help="the animal's parameters: an identification result animal_K.json "
                          "(sections 'static'/'dynamic', code names -> SI values) or a flat "
                          "JSON of code names; unlisted parameters take MODEL.md §9 values")
    src.add_argument("--truth", action="store_true",
                     help="use the truth parameters recorded in the file's /provenance "
                          "(virtual laboratory only)")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                   help="output directory (default: %(default)s)")
    p.add_argument("--method", choices=("sequential", "joint"), default="sequential",
                   help="sequential: c3 from the blebbistatin trials, then c1, c2 from the "
                        "others (the article's); joint: all three at once (default: "
                        "%(default)s). Both with c >= 0; the unconstrained (Moore-Penrose) "
                        "solution is reported beside")
    p.add_argument("--noise-sd", type=float, default=None, metavar="W_PER_KG",
                   help="known s.d. of the measured metabolic powers [W/kg] for the standard "
                        "errors (default: estimated from the fit residuals)")
    p.add_argument("--figures", action="store_true",
                   help="also draw Fig. 3 (force and metabolic power of 4 trials: simulates "
                        "them), Fig. 4 and the work loops (default: tables only)")
    p.add_argument("--sim-method", choices=("collocation", "idas"), default="collocation",
                   help="integrator of the first-cycle simulations (default: %(default)s)")
    p.add_argument("--collect", metavar="DIR",
                   help="instead of fitting: gather DIR/energetics_*.json into the "
                        "across-animal Table 5 and Fig. 4 (written to DIR)")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "energetics", help="fit c1, c2, c3 of one animal to its metabolic trials",
        description="Simulate the first cycle of each metabolic trial with the animal's "
                    "parameters, average J1, J2 [1/s] and gamma over it, and fit "
                    "P_pred = r_F (c1 J1 + c2 J2) + c3 gamma [W/kg] to the measured powers "
                    "(MODEL.md §7) with c >= 0: c1, c2 in J/kg per unit normalised flux, c3 "
                    "in W/kg. Writes DIR/energetics_K.json and tables (CSV, Markdown); "
                    "--figures adds Fig. 3, Fig. 4 and work loops (PNG). Exit codes: 0 ok, "
                    "1 bad input, 2 solver failure.")
    add_arguments(p)
    p.set_defaults(func=run)


def _find_animal(animals: dict, key, path):
    from ..errors import UserError

    for k, a in animals.items():
        if str(k) == str(key):
            return a
    raise UserError(f"{path}: no animal {key!r} (animals: {', '.join(map(str, animals))})")


def truth_parameters(data, animal_id):
    """The truth Parameters of an animal from a virtual-lab file's /provenance/truth."""
    from ..errors import UserError
    from ..io import read_provenance
    from ..parameters import Parameters

    truth = read_provenance(data).get("truth") or {}
    t = truth.get(str(animal_id))
    if not isinstance(t, dict):
        raise UserError(f"{data}: animal {animal_id}: no truth parameters in /provenance/truth "
                        f"(not a virtual-lab file?); use --params")
    try:
        return Parameters(**{k: v for k, v in t.items() if k in Parameters.NAMES})
    except ValueError as e:
        raise UserError(f"{data}: animal {animal_id}: truth parameters: {e}") from None


def reference_costs(data, animal_id) -> dict | None:
    """The truth c1, c2, c3 of an animal when the file records them, else None."""
    from ..io import read_provenance

    t = (read_provenance(data).get("truth") or {}).get(str(animal_id))
    if not isinstance(t, dict) or not all(k in t for k in ("c1", "c2", "c3")):
        return None
    return {k: float(t[k]) for k in ("c1", "c2", "c3")}


def params_from_json(path, animal_id):
    """Parameters from an identification result (or a flat JSON), checked against the animal."""
    from ..errors import UserError
    from .simulate import load_params

    try:
        with open(path) as f:
            d = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise UserError(f"{path}: cannot read parameters: {e}") from None
    if isinstance(d, dict) and d.get("animal") is not None and str(d["animal"]) != str(animal_id):
        raise UserError(f"{path}: parameters of animal {d['animal']}, not of animal {animal_id}")
    return load_params(path)


def fit_animal(data, animal, *, params=None, truth=False, out=DEFAULT_OUT,
               method="sequential", noise_sd=None, figures=False, sim_method="collocation",
               argv=None) -> dict:
    """Fit one animal and write its files in ``out``; returns the result dict (the JSON).

    ``params`` is the path of a parameter JSON; with ``truth`` the file's truth parameters
    are used instead. Bad input raises :class:`~huxley_casadi.errors.UserError`.
    """
    from .. import __version__
    from .. import energetics_report as report
    from ..errors import UserError
    from ..io import file_sha256, load_animals
    from problems import energetics as problem

    t_start = time.perf_counter()
    if (params is None) == (not truth):
        raise UserError("give the parameters: --params animal_K.json or --truth")
    if noise_sd is not None and not noise_sd > 0:
        raise UserError(f"--noise-sd {noise_sd!r}: must be > 0 W/kg")
    animals = load_animals(data)
    a = _find_animal(animals, animal, data)
    P = truth_parameters(data, a.id) if truth else params_from_json(params, a.id)
    try:
        prob = problem.prepare(P, a.trials, animal=a.id, method=method, noise_sd=noise_sd,
                               sim_method=sim_method, mass=a.mass)
        res = prob.solve()
    except UserError as e:
        raise UserError(f"{data}: {e}") from None
    res["reference"] = reference_costs(data, a.id)
    res["parameters_source"] = "truth" if truth else str(params)
    res["provenance"].update(
        command="huxley-casadi energetics", argv=list(argv) if argv is not None else None,
        data=str(data), data_sha256=file_sha256(data), animal=str(a.id),
        parameters_source=res["parameters_source"],
        parameters_sha256=None if truth else file_sha256(params),
        noise_sd=noise_sd, package=__version__)
    outdir = Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    stem = f"energetics_{a.id}"
    if figures:
        from .. import energetics_figures as figs

        fitted = P.replace(**{k: res[k] for k in ("c1", "c2", "c3")})
        res["figure3"] = figs.figure3(fitted, figs.figure3_trials(a.trials),
                                      outdir / f"{stem}_fig3.png", mass=a.mass,
                                      method=sim_method,
                                      title=f"Animal {a.id}: force and metabolic power")
        figs.figure4([res], outdir / f"{stem}_fig4.png", title=f"Animal {a.id}")
        figs.work_loops(res, prob.traces(), P.l_mtc_opt, outdir / f"{stem}_workloops.png")
    res["provenance"]["wall_time_s"] = time.perf_counter() - t_start
    text = json.dumps(problem._jsonable(res), indent=1, allow_nan=False)
    (outdir / f"{stem}.json").write_text(text + "\n")
    report.write_animal_report(res, outdir, stem)
    return json.loads(text)


def collect(directory) -> list[dict]:
    """Gather ``energetics_*.json`` of ``directory`` into the across-animal tables and Fig. 4."""
    from .. import energetics_figures as figs
    from .. import energetics_report as report
    from ..errors import UserError

    d = Path(directory)
    paths = sorted(p for p in d.glob("energetics_*.json"))
    if not paths:
        raise UserError(f"{d}: no energetics_*.json files to collect")
    results = []
    for p in paths:
        try:
            r = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise UserError(f"{p}: cannot read: {e}") from None
        if not isinstance(r, dict) or "trials" not in r or "c1" not in r:
            raise UserError(f"{p}: not an energetics result (keys c1, trials missing)")
        results.append(r)
    results.sort(key=lambda r: report._animal_key(r.get("animal")))
    report.write_summary(results, d)
    figs.figure4(results, d / "energetics_fig4.png")
    return results


def summary(d: dict) -> str:
    def pm(k):
        return f"{k} = {d[k]:.4g} ± {d[f'{k}_se']:.2g}" if d.get(f"{k}_se") is not None \
            else f"{k} = {d[k]:.4g}"

    lines = [f"animal {d['animal']} ({d['method']}): " + ", ".join(pm(k) for k in ("c1", "c2", "c3"))
             + " (c1, c2 [J/kg], c3 [W/kg])"]
    bound = [k for k, v in d["at_bound"].items() if v]
    if bound:
        lines.append(f"  at bound 0: {', '.join(bound)}; unconstrained: " + ", ".join(
            f"{k} = {d['unconstrained'][k]:.4g}" for k in ("c1", "c2", "c3")))
    f = d.get("force_rmse_rel_pct")
    lines.append(f"  P_met RMSE {d['rmse_pct']:.2f} % ({d['rmse_w_per_kg']:.3f} W/kg) pre-"
                 f"blebbistatin; post-blebbistatin {d['rmse_bleb_pct']:.2f} % "
                 f"({d['rmse_bleb_w_per_kg']:.3f} W/kg); force RMSE_rel "
                 + (f"{f:.2f} % F_max" if f is not None else "–"))
    ref = d.get("reference")
    if ref:
        lines.append("  truth: " + ", ".join(f"{k} = {ref[k]:.4g}" for k in ("c1", "c2", "c3")))
    return "\n".join(lines)


def run(args) -> int:
    from ..errors import UserError

    if args.collect:
        results = collect(args.collect)
        if not args.quiet:
            print(f"collected {len(results)} animal(s) into {args.collect}")
        return 0
    if not args.data or args.animal is None:
        raise UserError("--data FILE and --animal K are required (or --collect DIR)")
    d = fit_animal(args.data, args.animal, params=args.params, truth=args.truth, out=args.out,
                   method=args.method, noise_sd=args.noise_sd, figures=args.figures,
                   sim_method=args.sim_method, argv=getattr(args, "argv", None))
    if not args.quiet:
        print(summary(d))
        print(f"  written {Path(args.out) / ('energetics_%s.json' % d['animal'])}")
    return 0


def main(argv=None, prog: str = "fit_energetics.py") -> int:
    """Entry point of ``scripts/fit_energetics.py`` (same options and exit codes as the CLI)."""
    from ..errors import SolverFailure, UserError

    p = argparse.ArgumentParser(
        prog=prog, description="Fit c1, c2, c3 [c1, c2 in J/kg per unit normalised flux, c3 "
        "in W/kg] of one animal to its metabolic trials (MODEL.md §7) and write "
        "DIR/energetics_K.json and tables; the same as `huxley-casadi energetics`. Exit "
        "codes: 0 ok, 1 bad input, 2 solver failure.")
    add_arguments(p)
    args = p.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return run(args)
    except UserError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 1
    except SolverFailure as e:
        print(f"{prog}: solver failure: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
