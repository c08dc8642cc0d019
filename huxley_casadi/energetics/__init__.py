"""Energetics (docs/model.md §7): the first contraction cycle's features and the fit of
the costs c1, c2, c3.

A metabolic trial lasts two minutes; only its first contraction cycle is simulated
(:mod:`.cycles`: the time averages J̄1, J̄2, γ̄ of :class:`CycleFeatures`), and the
predicted mean metabolic power of the trial is linear in the costs (:mod:`.costs`):

    P̄_pred = r_F · (c1 J̄1 + c2 J̄2) + c3 γ̄        (J̄1 = J̄2 = 0 after blebbistatin)

:func:`fit_energetics` solves for ``c = (c1, c2, c3) ≥ 0`` by constrained least squares.
"""
from .costs import (COSTS, METHODS, EnergeticsFit, design_matrix, fit_energetics,
                    predict_power)
from .cycles import (FREQUENCY_KEY, START_KEY, CycleFeatures, cycle_features, cycle_period,
                     cycle_signal, cycle_window, first_cycle, first_cycle_features,
                     simulate_first_cycle)

__all__ = ["COSTS", "METHODS", "EnergeticsFit", "design_matrix", "fit_energetics",
           "predict_power", "FREQUENCY_KEY", "START_KEY", "CycleFeatures", "cycle_features",
           "cycle_period", "cycle_signal", "cycle_window", "first_cycle",
           "first_cycle_features", "simulate_first_cycle"]
