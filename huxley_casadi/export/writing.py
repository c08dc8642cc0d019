"""Writing an export: C sources and headers, .casadi files, shared libraries, the
parameter files and the manifest (docs/export.md has the layout).

:func:`export` writes the parametric and the fixed function set of :mod:`.functions` for
one parameter set to a directory.
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from .._version import __version__
from ..errors import UserError
from ..grid import BondGrid
from ..parameters import SECTIONS, Parameters, read_parameters
from ..model import rest_state
from .functions import (CFLAGS, CODEGEN_OPTIONS, FV_DX, FV_X_HI, FV_X_LO, INPUTS, check_prefix,
                        dae_function_set, fix_parameters)


class CompileError(UserError):
    """The C compiler rejected the generated code (exit code 1, compiler's first error)."""


@dataclass
class WrittenSet:
    """What :func:`write_set` wrote for one set of functions."""

    stem: str                        # C file stem = function-name prefix
    directory: Path
    c_file: Path
    header: Path
    casadi_files: dict[str, Path]    # function name → .casadi file
    library: Path | None = None      # None when not compiled
    codegen_time: float = 0.0        # [s]
    compile_time: float | None = None
    functions: dict[str, dict] = field(default_factory=dict)   # signatures (manifest)


def signature(f: ca.Function) -> dict:
    """Inputs and outputs of ``f`` with their shapes and nonzero counts (for the manifest)."""
    return {
        "inputs": [{"name": f.name_in(i), "shape": list(f.size_in(i)), "nnz": f.nnz_in(i)}
                   for i in range(f.n_in())],
        "outputs": [{"name": f.name_out(i), "shape": list(f.size_out(i)), "nnz": f.nnz_out(i)}
                    for i in range(f.n_out())],
    }


def find_compiler(cc: str = "gcc") -> str | None:
    """Path of the C compiler ``cc``, or None when it is not installed."""
    return shutil.which(cc)


def compile_library(c_file: Path, library: Path, *, cc: str = "gcc",
                    cflags=CFLAGS) -> float:
    """Compile generated C into a shared library (``-fPIC -shared``); returns the wall time.

    Raises :class:`CompileError` with the compiler's first error line.
    """
    cmd = [cc, *cflags, "-fPIC", "-shared", str(c_file), "-o", str(library), "-lm"]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if res.returncode != 0:
        first = next((ln for ln in res.stderr.splitlines() if re.search(r"\berror\b:", ln)),
                     res.stderr.strip().splitlines()[-1] if res.stderr.strip() else "")
        raise CompileError(f"{c_file}: {cc} {' '.join(cflags)} failed: {first}")
    return dt


def write_set(functions: dict[str, ca.Function], directory, stem: str, *,
              compile: bool = True, cc: str = "gcc", cflags=CFLAGS) -> WrittenSet:
    """Write one set: ``stem.c`` + ``stem.h`` (all functions in one file), one ``.casadi``
    file per function (``casadi.Function.load``) and, when ``compile`` and the compiler is
    present, ``lib<stem>.so`` (``casadi.external(name, path)``).
    """
    check_prefix(stem)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    cg = ca.CodeGenerator(f"{stem}.c", CODEGEN_OPTIONS)
    for f in functions.values():
        cg.add(f)
    cg.generate(str(directory) + "/")
    out = WrittenSet(stem=stem, directory=directory, c_file=directory / f"{stem}.c",
                     header=directory / f"{stem}.h", casadi_files={},
                     codegen_time=time.perf_counter() - t0)
    for f in functions.values():
        path = directory / f"{f.name()}.casadi"
        f.save(str(path))
        out.casadi_files[f.name()] = path
        out.functions[f.name()] = signature(f)
    if compile and find_compiler(cc):
        out.library = directory / f"lib{stem}.so"
        out.compile_time = compile_library(out.c_file, out.library, cc=cc, cflags=cflags)
    return out


# -- parameters from the command line ----------------------------------------------------
#: sections of a parameter file as written by the identification (static, dynamic), the
#: energetics fit and this export (parameters): those the parser reads
PARAM_SECTIONS = SECTIONS


def load_parameter_file(path) -> tuple[Parameters, list[str]]:
    """Parameters from a JSON file of code names → SI values; returns (params, defaulted).

    The file is read by :func:`huxley_casadi.parameters.read_parameters`, the parser of
    every ``--params``: flat (``{"f1": 340, ...}``, every key a parameter name), an
    identification result (``static``/``dynamic``/``parameters`` sections), an energetics
    result or an export's ``parameters.json``. Names absent from the file keep the
    defaults of :class:`Parameters` (docs/model.md §9; ``l_pee_slack`` = ``l_ce_opt``); they
    are returned in ``defaulted``, so that the export can say which. Errors are
    :class:`UserError` naming the file and the field.
    """
    params, defaulted = read_parameters(Path(path))
    return params, list(defaulted)


# -- the whole export --------------------------------------------------------------------
def export(out_dir, params: Parameters, *, label: str, grid: BondGrid | None = None,
           source: str = "", defaulted=(), compile: bool = True, cc: str = "gcc",
           cflags=CFLAGS, fv_dx: float = FV_DX) -> dict:
    """Write the parametric set, the fixed set for ``params`` and the parameter files.

    Layout of ``out_dir``::

        parametric/huxley.{c,h}, libhuxley.so, huxley_*.casadi      (p an input)
        <label>/huxley_<label>.{c,h}, libhuxley_<label>.so, *.casadi (p baked in)
        parameters.json   names, values, units, vector in Parameters.NAMES order, anchor
        parameters.txt    the vector p, one value per line (for C programs)
        example_input.txt the inputs (x, z, stim, l_mtc, v_mtc, t, xb, anchor, p) at the
                          consistent rest state at l_MTC = l_MTC,opt, whitespace-separated
                          (the input format of examples/c)
        manifest.json     grid, state layout, signatures, times, versions

    Returns the manifest (also written).
    """

    grid = grid or BondGrid()
    check_prefix(label)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    generic = dae_function_set(grid, "huxley", fv_dx=fv_dx)
    build_time = time.perf_counter() - t0
    fixed = fix_parameters(generic, params, f"huxley_{label}")
    sets = [write_set(generic, out_dir / "parametric", "huxley", compile=compile, cc=cc,
                      cflags=cflags),
            write_set(fixed, out_dir / label, f"huxley_{label}", compile=compile, cc=cc,
                      cflags=cflags)]
    anchor = grid.anchor(params.l_ce_opt, params.x_per_m)
    pvec = params.to_vector()
    l_mtc0 = params.l_mtc_opt
    z0, g0 = rest_state(params, l_mtc0)
    x0 = np.concatenate([np.zeros(grid.n_points), [g0]])
    rest_args = [x0, z0, 0.0, l_mtc0, 0.0, 0.0, 1.0, anchor, pvec]
    pfile = {
        "source": source,
        "parameters": params.to_dict(),
        "units": {n: Parameters.unit(n) for n in Parameters.NAMES},
        "names": list(Parameters.NAMES),
        "vector": pvec.tolist(),
        "defaulted": list(defaulted),
        "anchor_at_l_ce_opt": anchor,
        "rest_state": {"l_mtc": l_mtc0, "z": z0, "gamma": g0, "n": 0.0, "anchor": anchor},
    }
    (out_dir / "parameters.json").write_text(json.dumps(pfile, indent=2) + "\n")
    (out_dir / "parameters.txt").write_text("".join(f"{v:.17g}\n" for v in pvec))
    write_input_file(out_dir / "example_input.txt", rest_args)
    cc_path = find_compiler(cc)
    manifest = {
        "huxley_casadi": __version__,
        "casadi": ca.__version__,
        "compiler": _compiler_version(cc_path) if cc_path else None,
        "cflags": list(cflags) + ["-fPIC", "-shared"],
        "codegen_options": CODEGEN_OPTIONS,
        "source": source,
        "grid": {"dxi": grid.dxi, "x_lo": grid.x_lo, "x_hi": grid.x_hi,
                 "n_points": grid.n_points},
        "force_velocity_grid": {"dx": fv_dx, "x_lo": FV_X_LO, "x_hi": FV_X_HI},
        "inputs": list(INPUTS),
        "state_layout": {"x": [f"n_{j}" for j in range(grid.n_points)] + ["gamma"],
                         "z": "l_ce / l_ce_opt"},
        "build_time_s": build_time,
        "sets": {
            ("parametric" if s.stem == "huxley" else label): {
                "directory": s.directory.name, "c_file": s.c_file.name,
                "header": s.header.name,
                "library": s.library.name if s.library else None,
                "casadi_files": {n: p.name for n, p in s.casadi_files.items()},
                "codegen_time_s": s.codegen_time, "compile_time_s": s.compile_time,
                "functions": s.functions,
            } for s in sets},
    }
    (out_dir / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def write_input_file(path, args) -> None:
    """The DAE inputs in the order of :data:`INPUTS`, one line each, for examples/c."""
    lines = []
    for name, a in zip(INPUTS, args):
        vals = np.atleast_1d(np.asarray(a, dtype=float)).ravel()
        lines.append(" ".join(f"{v:.17g}" for v in vals) + f"    # {name}")
    Path(path).write_text("\n".join(lines) + "\n")


def _compiler_version(cc_path: str) -> str:
    try:
        res = subprocess.run([cc_path, "--version"], capture_output=True, text=True, timeout=30)
        return res.stdout.splitlines()[0] if res.stdout else cc_path
    except (OSError, subprocess.SubprocessError):
        return cc_path


def c_label(text: str) -> str:
    """A C-identifier label from free text (a file stem): non-identifier characters → _."""
    s = re.sub(r"[^A-Za-z0-9_]", "_", text)
    return s if re.match(r"[A-Za-z_]", s) else f"p_{s}"
