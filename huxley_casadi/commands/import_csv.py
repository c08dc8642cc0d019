"""``huxley-casadi import MANIFEST… --out FILE``: CSV recordings → checked HDF5."""
from __future__ import annotations

import sys
from pathlib import Path

from ..csv_import import import_csv
from ..errors import EXIT_USER_ERROR, UserError
from ..io import DataError
from .common import add_quiet


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "import", help="import CSV recordings (one JSON manifest per animal) into HDF5",
        description="Import a lab's CSV recordings into the HDF5 format. One CSV per trial "
                    "with columns t, l_mtc, force, stim (pulse times from the stim channel's "
                    "rising edges); one JSON manifest per animal naming the files, kinds, "
                    "condition attributes and units (time s|ms, length m|mm|µm, force N|mN, "
                    "mass kg|g|mg; SI when not declared). Every problem is reported; nothing "
                    "is written when there is an error. See docs/data_format.md.")
    p.add_argument("manifests", nargs="+", metavar="MANIFEST",
                   help="JSON manifest(s), one per animal")
    p.add_argument("--out", "-o", required=True, metavar="FILE", help="HDF5 file to write")
    p.add_argument("--force", action="store_true", help="overwrite an existing FILE")
    p.add_argument("--allow-outside", action="store_true",
                   help="allow a manifest to name CSV files outside its own folder (refused "
                        "by default)")
    add_quiet(p, "print only errors")
    p.set_defaults(func=run)


def run(args) -> int:
    out = Path(args.out)
    if out.is_dir():
        raise UserError(f"--out {args.out}: is a directory; give the HDF5 file to write")
    if not out.parent.is_dir():
        raise UserError(f"--out {args.out}: directory {out.parent} does not exist")
    try:
        report = import_csv(args.manifests, args.out, force=args.force,
                            allow_outside=args.allow_outside)
    except DataError as e:
        if e.report is None:
            raise
        print(e.report, file=sys.stderr)
        print(f"huxley-casadi import: nothing written to {args.out}", file=sys.stderr)
        return EXIT_USER_ERROR
    if not args.quiet:
        print(report)
        print(f"wrote {args.out}")
    return 0
