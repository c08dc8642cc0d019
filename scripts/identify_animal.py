#!/usr/bin/env python
"""Identify one animal: static (stage 1) and dynamic (stage 2) parameters, docs/model.md §8.

    python scripts/identify_animal.py --data data/virtual_lab.h5 --animal K \
        [--starts N] [--out DIR] [--workers W] [--scheduler ADDRESS]

Writes DIR/animal_K.json and CSV tables (see ``huxley-casadi identify --help``); rerun the
same command to resume from the checkpoint.
"""
import sys

from huxley_casadi.commands import identify
from huxley_casadi.commands.common import script_main

if __name__ == "__main__":
    sys.exit(script_main(identify, "identify_animal.py"))
