"""``huxley-casadi energetics``: fit c1, c2, c3 of one animal (docs/model.md §7, §8 step 3).

A shell over :func:`huxley_casadi.workflows.fit_energetics` (whose docstring lists the
files written to ``--out``): the parameters of the mechanics come from ``--params``
(an identification result ``animal_K.json``), ``--virtual K`` or ``--truth``; the options
are the fields of :class:`~huxley_casadi.workflows.energetics.EnergeticsSettings`, with its
defaults. ``--collect DIR`` instead gathers every ``energetics_*.json`` of DIR into the
across-animal Table 5 and Fig. 4 (:func:`~huxley_casadi.workflows.collect_energetics`).
On a terminal a bar counts the fit's steps (:mod:`huxley_casadi.progress`); not with
``--quiet``.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from .. import progress
from ..errors import UserError
from ..workflows.energetics import (EnergeticsSettings, collect_energetics, fit_energetics,
                                    summary)
from .common import (add_data, add_method, add_out, add_parameter_source, add_quiet,
                     animal_id, output_directory, parameters_file, virtual_parameters)

DEFAULT_OUT = "results/energetics"


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = EnergeticsSettings()
    add_data(p, required=False, extra="metabolic trials carry p_met [W/kg], r_F [-], "
                                      "frequency [Hz]")
    p.add_argument("--animal", type=animal_id, metavar="K", help="animal id in the file")
    add_parameter_source(p, truth=True, required=False)
    add_out(p, DEFAULT_OUT)
    p.add_argument("--fit", choices=("sequential", "joint"), default=d.method,
                   help="sequential: c3 from the blebbistatin trials, then c1, c2 from the "
                        "others (the article's); joint: all three at once (default: "
                        "%(default)s). Both with c >= 0; the unconstrained (Moore-Penrose) "
                        "solution is reported beside")
    p.add_argument("--noise-sd", type=float, default=d.noise_sd, metavar="W_PER_KG",
                   help="known s.d. of the measured metabolic powers [W/kg] for the standard "
                        "errors (default: estimated from the fit residuals)")
    p.add_argument("--figures", action="store_true", default=d.figures,
                   help="also draw Fig. 3 (force and metabolic power of 4 trials: simulates "
                        "them), Fig. 4 and the work loops (default: tables only)")
    add_method(p, "integrator of the first-cycle simulations")
    p.add_argument("--collect", metavar="DIR",
                   help="instead of fitting: gather DIR/energetics_*.json into the "
                        "across-animal Table 5 and Fig. 4")
    add_quiet(p, "print nothing on success")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "energetics", help="fit the energetic costs c1, c2, c3 of one animal",
        description="Simulate the first cycle of each metabolic trial with the animal's "
                    "parameters, fit c1, c2 [J/kg per unit normalised flux], c3 [W/kg] >= 0 "
                    "by constrained least squares to the measured metabolic power "
                    "(docs/model.md §7), and write DIR/energetics_K.json, tables and "
                    "(--figures) Fig. 3, Fig. 4 and work loops.")
    add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    if args.collect:
        results = collect_energetics(args.collect)
        if not args.quiet:
            print(f"collected {len(results)} animal(s) into {args.collect}")
        return 0
    if not args.data or args.animal is None:
        raise UserError("--data FILE and --animal K are required (or --collect DIR)")
    output_directory(args.out)
    params = args.params
    if params is not None:
        parameters_file(params)          # the one --params parser, before any work
    if args.virtual is not None:
        params = virtual_parameters(args.virtual).to_dict(known_only=True)
    settings = EnergeticsSettings(method=args.fit, noise_sd=args.noise_sd,
                                  figures=args.figures, sim_method=args.method)
    with progress.console(progress.wanted(args.quiet)):
        res = fit_energetics(args.data, args.animal, params, settings, truth=args.truth,
                             out=args.out, argv=getattr(args, "argv", None))
    if not args.quiet:
        print(summary(res.data))
        print(f"  written {Path(args.out) / ('energetics_%s.json' % res.animal)}")
    return 0
