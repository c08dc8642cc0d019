#!/usr/bin/env python
"""Run the whole study on a recording and write its report: a thin wrapper of
``huxley-casadi study`` (logic in ``huxley_casadi.study`` and ``huxley_casadi.report``)::

    python scripts/run_study.py --quick --data data/virtual_lab.h5 --out results/
    python scripts/run_study.py --data data/virtual_lab.h5 --out results/ --workers 2
    python scripts/run_study.py --data data/virtual_lab.h5 --out results/ \\
        --scheduler tcp://scheduler:8786

writes ``DIR/report.md`` and ``DIR/report.html`` (figures in ``DIR/figures``, tables in
``DIR/tables``); rerunning the same command resumes.
"""
import sys

from huxley_casadi.commands.study import main

if __name__ == "__main__":
    sys.exit(main())
