"""``huxley-casadi export``: the model's functions and Jacobians as C code, serialized CasADi
functions and shared libraries (huxley_casadi.export, docs/export.md)."""
from __future__ import annotations

import sys
from pathlib import Path

from ..errors import UserError
from .. import export as ex
from ..export import FV_DX
from ..grid import DEFAULT_DXI, DEFAULT_X_HI, DEFAULT_X_LO, BondGrid
from ..export.functions import check_prefix
from .common import (add_out, add_quiet, make_directory, output_directory,
                     virtual_parameters)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export",
        help="write the DAE, its Jacobians, the outputs and the steady force-velocity "
             "relation as C code, .casadi files and shared libraries",
        description="Write CasADi Functions of the model (docs/model.md §5-7) with inputs "
                    "(x, z, stim, l_mtc, v_mtc, t, xb, anchor[, p]): a parametric set "
                    "(p, the parameter vector in Parameters.NAMES order, SI, an input) and "
                    "a fixed set with the chosen parameters baked in. Each as C source + "
                    "header, one .casadi file per function, and a shared library when the "
                    "C compiler is present. See docs/export.md.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--params", type=Path, metavar="FILE.json",
                     help="JSON of parameter code names -> SI values: flat, an "
                          "identification result ('static'/'dynamic'), an energetics result "
                          "or an export's parameters.json (the parser of every --params); "
                          "missing names keep the defaults of docs/model.md §9")
    src.add_argument("--virtual", type=int, metavar="K",
                     help="the truth parameters of virtual animal K (1..9, docs/experiment.md)")
    add_out(p, what="output directory (created; refused when it holds files, see --force)",
            required=True)
    p.add_argument("--force", action="store_true",
                   help="write into an existing non-empty output directory (files of the "
                        "same names are overwritten, others are left)")
    p.add_argument("--dxi", type=float, default=DEFAULT_DXI,
                   help="bond-length grid spacing [h]; N = (x_hi - x_lo)/dxi + 1 points "
                        "(default %(default)s)")
    p.add_argument("--x-lo", type=float, default=DEFAULT_X_LO,
                   help="bond length of grid point 0 at the anchor's reference CE length [h] "
                        "(default %(default)s)")
    p.add_argument("--x-hi", type=float, default=DEFAULT_X_HI,
                   help="bond length of the last grid point at that length [h] "
                        "(default %(default)s)")
    p.add_argument("--fv-dx", type=float, default=FV_DX,
                   help="grid spacing of the steady force-velocity function [h] "
                        "(default %(default)s)")
    p.add_argument("--name", metavar="LABEL",
                   help="label of the fixed set (C prefix huxley_LABEL); default animalK or "
                        "the parameter file's stem")
    p.add_argument("--cc", default="gcc",
                   help="C compiler for the shared libraries (default %(default)s)")
    p.add_argument("--no-compile", action="store_true",
                   help="write C sources and .casadi files only")
    add_quiet(p, "print nothing on success")
    p.set_defaults(func=run)


def run(args) -> int:
    try:
        grid = BondGrid(dxi=args.dxi, x_lo=args.x_lo, x_hi=args.x_hi)
    except ValueError as e:
        raise UserError(f"--dxi/--x-lo/--x-hi: {e}") from None
    if not args.fv_dx > 0:
        raise UserError(f"--fv-dx {args.fv_dx!r}: must be > 0")
    out = output_directory(args.out, empty=not args.force)
    say = (lambda *a, **k: None) if args.quiet else print
    if args.virtual is not None:
        params = virtual_parameters(args.virtual)
        label, source, defaulted = f"animal{args.virtual}", f"virtual animal {args.virtual}", []
    else:
        params, defaulted = ex.load_parameter_file(args.params)
        label, source = ex.c_label(args.params.stem), str(args.params)
    if args.name:
        label = args.name
    check_prefix(label)                  # before the output directory is made
    compile_ = not args.no_compile
    if compile_ and ex.find_compiler(args.cc) is None:
        print(f"huxley-casadi export: {args.cc} not found; writing C sources and .casadi "
              f"files without shared libraries", file=sys.stderr)
        compile_ = False
    make_directory(out)
    m = ex.export(out, params, label=label, grid=grid, source=source,
                  defaulted=defaulted, compile=compile_, cc=args.cc, fv_dx=args.fv_dx)
    say(f"grid: {grid.n_points} points, dxi = {grid.dxi:g} h on [{grid.x_lo:g}, "
        f"{grid.x_hi:g}]; state x = [n_0..n_{grid.n_points - 1}, gamma], z = l_ce/l_ce_opt")
    for key, s in m["sets"].items():
        lib = (f", {s['library']} compiled in {s['compile_time_s']:.1f} s"
               if s["library"] else "")
        say(f"{key}: {out / s['directory'] / s['c_file']} + {s['header']}, "
            f"{len(s['casadi_files'])} .casadi files{lib}")
    if defaulted:
        say(f"parameters not in {args.params}, kept at their defaults: {', '.join(defaulted)}")
    say(f"parameters: {out / 'parameters.json'}, {out / 'parameters.txt'}; "
        f"manifest: {out / 'manifest.json'}")
    return 0
