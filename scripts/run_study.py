#!/usr/bin/env python
"""Run the whole study on a recording and write its report: a thin wrapper of
``huxley-casadi study`` (logic in ``huxley_casadi.workflows.study`` and ``huxley_casadi.reporting``)::

    python scripts/run_study.py --quick --data data/virtual_lab.h5 --out results/
    python scripts/run_study.py --data data/virtual_lab.h5 --out results/ --workers 2
    python scripts/run_study.py --data data/virtual_lab.h5 --out results/ \\
        --scheduler tcp://scheduler:8786

writes ``DIR/report.md`` and ``DIR/report.html`` (figures in ``DIR/figures``, tables in
``DIR/tables``); rerunning the same command resumes.
"""
import sys

from huxley_casadi.commands import study
from huxley_casadi.commands.common import script_main

if __name__ == "__main__":
    sys.exit(script_main(study, "run_study.py"))
