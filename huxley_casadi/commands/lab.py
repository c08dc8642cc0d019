"""``huxley-casadi lab``: generate the virtual laboratory (docs/experiment.md) as HDF5."""
from __future__ import annotations

from .. import virtual_lab as vl
from ..errors import UserError
from .common import add_quiet

#: the protocol trial a recording of a protocol CSV's trials includes by default (the
#: recording format needs a force-length trial)
PROTOCOL_BASE_TRIAL = "fl_0.00mm"


def _animals(s: str) -> list[int]:
    try:
        out = []
        for part in s.split(","):
            a, _, b = part.partition("-")
            out += list(range(int(a), int(b) + 1)) if b else [int(a)]
        return out
    except ValueError:
        raise UserError(f"--animals {s!r}: expected e.g. '1-9' or '1,3,5'") from None


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "lab", help="generate the virtual laboratory dataset (docs/experiment.md)",
        description="Simulate docs/experiment.md's protocol for the virtual animals with the "
                    "measurement model (force noise 0.3 % F_max, 12-bit force and length, "
                    "metabolic noise 1.5 W/kg, r_F ~ U(0.6, 0.8)) from a fixed seed, and write "
                    "it as HDF5 with seed, versions and truth parameters. Shows progress and "
                    "the run time.")
    p.add_argument("--out", "-o", default="data/virtual_lab.h5", metavar="FILE",
                   help="HDF5 file to write (default: %(default)s)")
    p.add_argument("--seed", type=int, default=vl.DEFAULT_SEED,
                   help="root seed (default: %(default)s)")
    p.add_argument("--animals", type=_animals, default=list(range(1, 10)),
                   help="virtual animals, e.g. '1-9' or '2,5' (default: 1-9)")
    p.add_argument("--trials", nargs="+", metavar="PATTERN",
                   help="only trials whose names match these shell patterns (default: all; "
                        "with --protocol: fl_0.00mm, the one force-length trial a recording "
                        "needs)")
    p.add_argument("--protocol", metavar="CSV",
                   help="also simulate the trials of this protocol CSV (columns trial, kind, "
                        "t [s], dl_mtc [m] = l_MTC - l_MTC,opt, stim; as `huxley-casadi "
                        "design` writes it), placed at each animal's l_MTC,opt")
    p.add_argument("--c12-factor", type=float, default=None,
                   help="common c1/c2 factor [-] (default: determined so that the nine animals' "
                        "mean concentric 0.25 mm, 2 Hz power is 20 W/kg)")
    p.add_argument("--calibrate", action="store_true",
                   help="only determine and print the c1/c2 factor; write nothing")
    p.add_argument("--force", action="store_true", help="overwrite an existing FILE")
    add_quiet(p, "no progress display")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.calibrate:
        factor, means = vl.calibrate(progress=not args.quiet)
        print(f"c1/c2 factor: {factor!r}")
        print(f"mean noise-free {vl.REFERENCE_TRIAL} power at r_F = 0.7: {means:.3f} W/kg")
        return 0
    trials = args.trials
    if args.protocol is not None and trials is None:
        trials = [PROTOCOL_BASE_TRIAL]
    summary = vl.generate(args.out, seed=args.seed, animals=args.animals, trials=trials,
                          c12_factor=args.c12_factor, force=args.force, progress=not args.quiet,
                          protocol_file=args.protocol)
    print(summary)
    return 0
