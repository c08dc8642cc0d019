#!/usr/bin/env python
"""Cross-validate the animals' dynamic fits: the 9 × 9 RMSE_rel matrix (Table 4).

    python scripts/crossvalidate.py --data data/virtual_lab.h5 \
        [--results results/identification] [--out DIR] [--workers W]
"""
import sys

from huxley_casadi.commands import crossval
from huxley_casadi.commands.common import script_main

if __name__ == "__main__":
    sys.exit(script_main(crossval, "crossvalidate.py"))
