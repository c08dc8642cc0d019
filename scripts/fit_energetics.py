#!/usr/bin/env python
"""Fit c1, c2, c3 of one animal (docs/model.md §7): a thin wrapper of ``huxley-casadi energetics``.

    python scripts/fit_energetics.py --data data/virtual_lab.h5 --animal 3 \\
        --params results/identification/animal_3.json --out results/energetics
    python scripts/fit_energetics.py --data data/virtual_lab.h5 --animal 3 --truth

writes ``DIR/energetics_K.json`` (c1, c2, c3, their standard errors, rmse_pct,
rmse_w_per_kg, per-trial predicted and measured power, provenance) and tables; see
``huxley_casadi/commands/energetics.py``.
"""
import sys

from huxley_casadi.commands import energetics
from huxley_casadi.commands.common import script_main

if __name__ == "__main__":
    sys.exit(script_main(energetics, "fit_energetics.py"))
