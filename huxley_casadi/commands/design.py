"""``huxley-casadi design``: recommend the trials to record next (docs/design.md)."""
from __future__ import annotations

from ..design.candidates import FAMILIES, CandidateSettings
from ..design.selection import METHODS
from ..errors import UserError
from ..workflows.design import DesignSettings, design_experiments
from ..workflows.results import IdentificationResult
from .common import add_data, add_out, add_quiet, animal_id, make_directory, output_directory

DEFAULTS = DesignSettings()


def add_arguments(p) -> None:
    add_data(p, extra="the animal's recording")
    p.add_argument("--animal", "-a", type=animal_id, required=True, metavar="K",
                   help="the animal (as in the recording and the identification result)")
    p.add_argument("--params", required=True, metavar="JSON",
                   help="the animal's identification result animal_K.json (its parameters, "
                        "force-noise sigma and Fisher information)")
    p.add_argument("-k", type=int, default=DEFAULTS.k,
                   help="trials to recommend (default: %(default)s)")
    p.add_argument("--criterion", default=DEFAULTS.criterion,
                   help="D (log det), A (trace of the covariance), target:NAME (variance of "
                        "one log-parameter, e.g. target:g2) or weakest (the existing data's "
                        "weakest eigen-direction) (default: %(default)s)")
    p.add_argument("--selection", choices=METHODS, default=DEFAULTS.method,
                   help="the selection algorithm: greedy, or greedy then exchange of single "
                        "trials (default: %(default)s)")
    p.add_argument("--families", nargs="+", choices=FAMILIES, default=list(FAMILIES),
                   help="candidate families (default: all)")
    p.add_argument("--candidates", nargs="+", metavar="NAME",
                   help="only these candidates (names as in design_K_candidates.csv)")
    p.add_argument("--repeats", action="store_true",
                   help="a candidate may be recommended more than once")
    p.add_argument("--workers", type=int, default=DEFAULTS.workers,
                   help="processes for the candidates' sensitivities (default: %(default)s)")
    p.add_argument("--no-figure", action="store_true", help="write no figure")
    add_out(p, "design", what="output directory")
    add_quiet(p)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "design", help="recommend the trials that tighten an identification most",
        description="Optimal experiment design (docs/design.md): simulate every candidate "
                    "trial (sinusoids, isometric trains, isovelocity ramps, within the rig's "
                    "limits) once with exact sensitivities at the identified parameters, and "
                    "choose k of them by a criterion on the Fisher information of the "
                    "log-parameters. Writes DIR/design_K.csv and .md (ranked trials with the "
                    "predicted s.e. after each), design_K_candidates.csv, design_K.json, "
                    "design_K.png and protocol_K.csv (for `huxley-casadi lab --protocol`).")
    add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    out = output_directory(args.out)
    fit = IdentificationResult.load(args.params)
    if str(fit.animal) != str(args.animal):
        raise UserError(f"--params {args.params}: the result is of animal {fit.animal}, not "
                        f"--animal {args.animal}")
    settings = DesignSettings(criterion=args.criterion, k=args.k, method=args.selection,
                              repeats=args.repeats, workers=args.workers)
    cs = CandidateSettings(families=tuple(args.families))
    make_directory(out)
    res = design_experiments(fit, args.data, candidates=args.candidates,
                             criterion=args.criterion, k=args.k, settings=settings,
                             candidate_settings=cs, out=out, figure=not args.no_figure,
                             progress=not args.quiet)
    if not args.quiet:
        print(res.to_markdown())
    i = res.names.index("g2")
    print(f"animal {res.animal}: {len(res.chosen)} trial(s) of {len(res.candidates)} "
          f"({res.criterion.spec}): " + ", ".join(c.name for c in res.recommended)
          + f"; predicted s.e. of log g2 {res.se_before[i]:.3g} -> {res.se_after[i]:.3g}; "
          f"files in {out}/")
    return 0
