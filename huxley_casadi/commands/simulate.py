"""``huxley-casadi simulate``: simulate one trial of a recording and write its outputs."""
from __future__ import annotations

from pathlib import Path

from ..cost import rmse_rel
from ..errors import UserError
from ..io import load_animals
from ..simulation import simulate
from ..simulation.result import FIELDS
from ..workflows.energetics import truth_parameters
from ..workflows.identify import find_animal
from .common import (add_data, add_method, add_out, add_parameter_source, add_quiet,
                     animal_id, parameters_file, virtual_parameters)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate", help="simulate one trial and write its outputs as CSV",
        description="Simulate a trial of an HDF5 recording with given parameters "
                    "(docs/model.md §6). The CSV has one row per sample of the trial and "
                    "one column per output, SI units in the header ("
                    + ", ".join(f"{k} [{u}]" for k, (u, _) in FIELDS.items())
                    + "), values at 10 significant digits. Without --params, --virtual or "
                    "--truth: virtual animal K for animal id K.")
    add_data(p, default="data/virtual_lab.h5")
    p.add_argument("--animal", required=True, type=animal_id, help="animal id in the file")
    p.add_argument("--trial", required=True, help="trial name")
    add_parameter_source(p, truth=True, required=False)
    add_method(p)
    add_out(p, metavar="CSV", what="output CSV (default: print a summary only)")
    add_quiet(p, "print nothing on success")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.out and Path(args.out).is_dir():
        raise UserError(f"--out {args.out}: is a directory; give the CSV file to write")
    # the parameters that do not need the recording, before it is read
    params = None
    if args.params:
        params = parameters_file(args.params)
    elif args.virtual is not None:
        params = virtual_parameters(args.virtual)
    animal = find_animal(load_animals(args.data), args.animal, args.data)
    try:
        trial = animal.trial(args.trial)
    except (KeyError, ValueError) as e:
        raise UserError(f"{args.data}: animal {args.animal}: {e}") from None
    if params is None and args.truth:
        params = truth_parameters(args.data, animal.id)
    elif params is None:
        try:
            params = virtual_parameters(int(animal.id))
        except ValueError:
            raise UserError(f"animal {animal.id}: not a virtual animal's id; give --params, "
                            "--virtual K or --truth") from None
    r = simulate(params, trial, args.method)
    if args.out:
        try:
            r.to_csv(args.out)
        except OSError as e:
            raise UserError(f"--out {args.out}: cannot write ({e.strerror or e})") from None
    msg = (f"{trial.name}: {r.t.size} samples, {r.wall_time:.3f} s wall ({args.method}); "
           f"peak force {r.force.max() * 1e3:.3f} mN; max residual {r.max_residual:.2e} N")
    if trial.force is not None:
        rmse = rmse_rel([trial.t], [r.force], [trial.force], params.F_max)
        msg += f"; RMSE_rel vs measured {rmse:.2f} %"
    if not args.quiet:
        print(msg + (f"; written {args.out}" if args.out else ""))
    return 0
