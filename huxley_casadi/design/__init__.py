"""Optimal experiment design: which trials to record next to tighten the parameters the
data leave loose (docs/design.md).

Modules: :mod:`.candidates` (the trial families a rig can run, and their limits),
:mod:`.information` (each trial's Fisher information about the log-parameters from exact
sensitivities), :mod:`.criteria` (D, A, a target parameter, the weakest direction),
:mod:`.selection` (greedy and exchange choice of k trials), :mod:`.refit` (a cheap refit
with new trials added), :mod:`.figure`. The workflow over them is
:func:`huxley_casadi.workflows.design.design_experiments`.
"""
