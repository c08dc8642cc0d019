#!/usr/bin/env python
"""Generate the shipped virtual-lab dataset ``data/virtual_lab.h5`` (docs/experiment.md).

A thin wrapper of ``huxley-casadi lab`` (logic in ``huxley_casadi.virtual_lab``)::

    python scripts/make_virtual_lab.py --out data/virtual_lab.h5 --seed 20250228 --force
    python scripts/make_virtual_lab.py --animals 3 --out /tmp/animal3.h5
    python scripts/make_virtual_lab.py --calibrate     # only the c1/c2 factor
"""
import sys

from huxley_casadi.cli import main

if __name__ == "__main__":
    sys.exit(main(["lab", *sys.argv[1:]]))
