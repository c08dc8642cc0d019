"""Error types that the command line maps to exit codes (1: user error, 2: solver failure)."""
from __future__ import annotations


class UserError(ValueError):
    """Bad input: a file, an option or a value. Reported in one line, exit code 1."""


class SolverFailure(RuntimeError):
    """An integrator, Newton or IPOPT solve failed. Reported with its status, exit code 2."""
