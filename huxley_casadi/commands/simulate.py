"""``huxley-casadi simulate``: simulate one trial of a data file (or of the protocol)."""
from __future__ import annotations

import json


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate", help="simulate one trial and write its outputs as CSV",
        description="Simulate a trial of an HDF5 data file with given parameters (MODEL.md "
                    "§6). Outputs on the trial's sample times, SI units: t [s], force [N] "
                    "(F_SEE, the measured force), f_ce, f_pee [N], l_ce [m], gamma, q, "
                    "j1, j2 [1/s], p_cb, p_act, p_tot [W/kg], residual [N].")
    p.add_argument("--data", default="data/virtual_lab.h5", metavar="FILE",
                   help="HDF5 file (default: %(default)s)")
    p.add_argument("--animal", required=True, help="animal id in the file")
    p.add_argument("--trial", required=True, help="trial name")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--params", metavar="JSON", help="parameter file (code names → SI values, "
                     "flat or under 'static'/'dynamic'/'energetics')")
    src.add_argument("--virtual", type=int, metavar="K",
                     help="use virtual animal K's truth parameters (default: the animal id)")
    p.add_argument("--method", choices=("collocation", "idas"), default="collocation",
                   help="integrator (default: %(default)s)")
    p.add_argument("--out", metavar="CSV", help="output CSV (default: print a summary only)")
    p.set_defaults(func=run)


def load_params(path: str):
    """Parameters from a JSON file: flat, or sections static/dynamic/energetics/parameters."""
    from ..errors import UserError
    from ..parameters import Parameters

    try:
        with open(path) as f:
            d = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise UserError(f"{path}: cannot read parameters: {e}") from None
    flat = {}
    for key in ("static", "dynamic", "energetics", "parameters"):
        if isinstance(d.get(key), dict):
            flat.update({k: v for k, v in d[key].items() if k in Parameters.NAMES})
    if not flat:
        flat = {k: v for k, v in d.items() if k in Parameters.NAMES}
    if not flat:
        raise UserError(f"{path}: no parameter code names found")
    try:
        return Parameters(**flat)
    except ValueError as e:
        raise UserError(f"{path}: {e}") from None


def run(args) -> int:
    import numpy as np

    from ..errors import UserError
    from ..io import load_animals
    from ..parameters import Parameters
    from ..simulation import simulate

    animals = load_animals(args.data)
    key = next((k for k in animals if str(k) == str(args.animal)), None)
    if key is None:
        raise UserError(f"{args.data}: no animal {args.animal!r} (have {', '.join(map(str, animals))})")
    animal = animals[key]
    try:
        trial = animal.trial(args.trial)
    except (KeyError, ValueError) as e:
        raise UserError(f"{args.data}: animal {args.animal}: {e}") from None
    if args.params:
        params = load_params(args.params)
    else:
        k = args.virtual if args.virtual is not None else int(key)
        params = Parameters.virtual_animal(k)
    r = simulate(params, trial, args.method)
    cols = ("t", "force", "f_ce", "f_pee", "l_ce", "gamma", "q", "j1", "j2", "p_cb", "p_act",
            "p_tot", "residual")
    if args.out:
        data = np.column_stack([getattr(r, c) for c in cols])
        np.savetxt(args.out, data, delimiter=",", header=",".join(cols), comments="")
    msg = (f"{trial.name}: {r.t.size} samples, {r.wall_time:.3f} s wall ({args.method}); "
           f"peak force {r.force.max() * 1e3:.3f} mN; max residual {r.max_residual:.2e} N")
    if trial.force is not None:
        from ..cost import rmse_rel
        msg += f"; RMSE_rel vs measured {rmse_rel([trial.t], [r.force], [trial.force], params.F_max):.2f} %"
    print(msg + (f"; written {args.out}" if args.out else ""))
    return 0
