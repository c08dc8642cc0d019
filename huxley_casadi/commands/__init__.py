"""Subcommands of the ``huxley-casadi`` console script, one module each (see cli.py)."""
