"""``huxley-casadi plot --data FILE --animal A --trial NAME``: quick-look PNG of one recording."""
from __future__ import annotations

from pathlib import Path

from ..errors import UserError
from ..io import load_animals
from ..reporting.quick_look import quick_look
from ..workflows.identify import find_animal
from .common import add_data, add_out, add_quiet


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "plot", help="quick look at one trial (force, length, stimulus; work loop) as PNG",
        description="Draw force [mN], length [mm] and stimulus against time [s], and the work "
                    "loop (force against length), of one trial of an HDF5 recording to PNG.")
    add_data(p)
    p.add_argument("--animal", required=True, help="animal id (e.g. 3)")
    p.add_argument("--trial", required=True, metavar="NAME", help="trial name")
    add_out(p, metavar="PNG", what="output PNG (default: FILE's stem, animal and trial, in "
                                    "the current directory)")
    add_quiet(p, "print nothing on success")
    p.set_defaults(func=run)


def run(args) -> int:
    animal = find_animal(load_animals(args.data, smooth_length=False), args.animal, args.data)
    key = animal.id
    try:
        trial = animal.trial(args.trial)
    except (KeyError, ValueError) as e:
        raise UserError(f"{args.data}: animal {key}: {e}") from None
    out = args.out or f"{Path(args.data).stem}_animal{key}_{trial.name}.png"
    quick_look(trial, out, title=f"{Path(args.data).name}: animal {key}, trial {trial.name} "
                                 f"({trial.kind})")
    if not args.quiet:
        print(f"wrote {out}")
    return 0
