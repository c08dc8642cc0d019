#!/usr/bin/env python
"""The designed trials' gain in information about g2, evaluated at one parameter point for
before and after (docs/design.md §5). Prints, never asserts.

The validation (``scripts/validate_design.py``) compares the before-fit's reported s.e. of
log g2 with the refit's: the two are evaluated at different g2 (the before-fit's is 18 %
and 33 % low for animals 8 and 9), and the s.e. of log g2 grows with g2. Here the existing
trials' information and the designed trials' are both computed at the same parameters —
the before-fit's, and the truth's — so that the factor before/after is the trials' own.
The information is about the six dynamic log-parameters (the static ones held: the fit
takes them from the force–length trials' window means, not from their time course) and
from the trials the dynamic fit uses (Eqn 14), per sample.

    python scripts/design_at_truth.py [--validation results/design_validation_full]
        [--animals 2,7,8,9] [--workers 2]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    from huxley_casadi.design.candidates import candidate_trials
    from huxley_casadi.design.information import NAMES, existing_information, information
    from huxley_casadi.parameters import DYNAMIC
    from huxley_casadi.design.information import standard_errors
    from huxley_casadi.io import load_animals
    from huxley_casadi.problems import dynamic
    from huxley_casadi.workflows.energetics import truth_parameters
    from huxley_casadi.workflows.results import IdentificationResult

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=str(ROOT / "data" / "virtual_lab.h5"))
    p.add_argument("--before", default=str(ROOT / "results" / "study_nine_archive"))
    p.add_argument("--validation", default=str(ROOT / "results" / "design_validation_full"))
    p.add_argument("--animals", default="2,7,8,9")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    animals = load_animals(args.data)
    ig2 = DYNAMIC.index("g2")
    print("| animal | point | g2 [1/s] | s.e. of log g2 before | after the 3 designed trials "
          "| factor |")
    print("|---|---|---|---|---|---|")
    for k in (int(a) for a in args.animals.split(",")):
        fit = IdentificationResult.load(Path(args.before) / f"animal_{k}.json")
        _, sigma = existing_information(fit.fim, NAMES)
        design = json.loads((Path(args.validation) / f"animal_{k}" / f"design_{k}.json")
                            .read_text())
        names = list(design["recommended"])
        by_name = {c.name: c.trial for c in candidate_trials(fit.parameters, names=names)}
        designed = [by_name[n] for n in names]
        a = animals[k]
        existing = dynamic.dynamic_trials(a.trials)
        for label, P in (("before-fit", fit.parameters), ("truth", truth_parameters(args.data, k))):
            M0 = sum(i.fim for i in information(existing, P, sigma, DYNAMIC,
                                                workers=args.workers))
            M1 = M0 + sum(i.fim for i in information(designed, P, sigma, DYNAMIC))
            s0, s1 = standard_errors(M0)[ig2], standard_errors(M1)[ig2]
            print(f"| {k} | {label} | {P.g2:.0f} | {s0:.3f} | {s1:.3f} | {s0 / s1:.2f}× |",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
