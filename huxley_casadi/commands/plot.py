"""``huxley-casadi plot FILE --animal A --trial NAME``: quick-look PNG of one recording."""
from __future__ import annotations

from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "plot", help="quick look at one trial (force, length, stimulus; work loop) as PNG",
        description="Draw force [mN], length [mm] and stimulus against time [s], and the work "
                    "loop (force against length), of one trial of an HDF5 recording to PNG.")
    p.add_argument("file", metavar="FILE", help="HDF5 recording")
    p.add_argument("--animal", required=True, help="animal id (e.g. 3)")
    p.add_argument("--trial", required=True, metavar="NAME", help="trial name")
    p.add_argument("--out", "-o", metavar="PNG",
                   help="output PNG (default: FILE's stem, animal and trial, in the current "
                        "directory)")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..errors import UserError
    from ..io import load_animals
    from ..plotting import quick_look

    animals = load_animals(args.file, smooth_length=False)
    key = int(args.animal) if str(args.animal).isdigit() else args.animal
    if key not in animals:
        raise UserError(f"{args.file}: no animal {args.animal} (animals: "
                        f"{', '.join(map(str, animals))})")
    trial = animals[key].trial(args.trial)
    out = args.out or f"{Path(args.file).stem}_animal{key}_{trial.name}.png"
    quick_look(trial, out, title=f"{Path(args.file).name}: animal {key}, trial {trial.name} "
                                 f"({trial.kind})")
    print(f"wrote {out}")
    return 0
