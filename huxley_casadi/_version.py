"""The versions a result records of the code that made it (one place for each).

``__version__`` is the package's (``huxley_casadi.__version__`` and the packaging metadata
read it here). ``MODEL_REVISION`` is the revision of the discretised model, recorded in
every result's provenance and in the checkpoint keys, so that a fit checkpointed under
another revision is not reused: revision 2 sums M₀ of Eqn 10 at the material points'
current bond lengths (:func:`huxley_casadi.model.isometric_moment`); revision 1 summed it
once on the phase-0 lattice (CHANGELOG.md).
"""
__version__ = "0.1.0"
MODEL_REVISION = 2
