"""Error types, and the exit codes the command line maps them to.

Exit codes of ``huxley-casadi`` and of the scripts (the one place they are defined):

====  =================================================================================
0     success
1     bad input: a file, an option's value, a recording (:class:`UserError`), one line
2     usage error: unknown option, missing argument (argparse's own code)
3     solver failure: an integrator, Newton or IPOPT solve failed (:class:`SolverFailure`)
130   interrupted (Ctrl-C); finished work is kept
====  =================================================================================
"""
from __future__ import annotations

EXIT_OK = 0
EXIT_USER_ERROR = 1
EXIT_USAGE = 2
EXIT_SOLVER_FAILURE = 3
EXIT_INTERRUPTED = 130
#: the exit codes in one line, for every command's --help
EXIT_CODES_HELP = ("Exit codes: 0 ok, 1 bad input, 2 usage error, 3 solver failure, "
                   "130 interrupted.")


class UserError(ValueError):
    """Bad input: a file, an option or a value. Reported in one line, exit code 1."""


class SolverFailure(RuntimeError):
    """An integrator, Newton or IPOPT solve failed. Reported with its status, exit code 3."""
