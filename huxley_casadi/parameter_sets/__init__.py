"""Parameter sets, one module per source (PyBaMM style: author and year)."""
