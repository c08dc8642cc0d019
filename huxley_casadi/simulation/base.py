"""What the two integrators of a :class:`~huxley_casadi.simulation.Simulator` share: the
trial, its integration grid, and the rest state the bundle starts from."""
from __future__ import annotations

import casadi as ca
import numpy as np

from ..model import HuxleyModel, rest_state
from ..parameters import Parameters
from ..trial import Trial


#: cumulative outputs of a run, after ``HuxleyModel.OUTPUTS`` (from the trial's start, on
#: the integration grid): the integrals of J1 and J2 [−] (normalised detachments, Eqn 11)
#: and of γ [s] (Eqn 12), the attached mass lost at the window's right edge [h] (the
#: collocation's; 0 for IDAS), and the energies e_cb = c1 ∫J1 + c2 ∫J2 and e_act = c3 ∫γ
#: [J kg⁻¹] (Eqns 11–12; 0 where the costs are unknown)
CUMULATIVE = ("int_j1", "int_j2", "int_gamma", "n_lost", "e_cb", "e_act")


def cumulative_rows(increments: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The :data:`CUMULATIVE` rows on the integration grid (a first column of zeros at its
    start) from the per-interval integrals ``increments`` (rows int_j1, int_j2, int_gamma,
    n_lost; one column per interval) and the parameter vector ``p``."""
    inc = np.asarray(increments, dtype=float)
    cum = np.concatenate([np.zeros((inc.shape[0], 1)), np.cumsum(inc, axis=1)], axis=1)
    return np.vstack([cum, energy_rows(cum, p)])


def energy_rows(cum: np.ndarray, p: np.ndarray) -> np.ndarray:
    """e_cb = c1 ∫J1 + c2 ∫J2 and e_act = c3 ∫γ (Eqns 11–12) from the cumulative rows
    int_j1, int_j2, int_gamma (the first three of ``cum``) and the parameter vector."""
    names = Parameters.NAMES
    c1, c2, c3 = (p[names.index(c)] for c in ("c1", "c2", "c3"))
    return np.vstack([c1 * cum[0] + c2 * cum[1], c3 * cum[2]])


class Backend:
    """One integration method of a trial (subclasses: the IDAS and collocation backends).

    ``grid`` is the integration grid (the sample times plus every stimulus edge, and for
    collocation the substeps), ``sample_index`` the samples' places in it and ``U`` its
    per-interval inputs (``Trial.interval_inputs``); ``model`` the model of the bond-length
    grid integrated (None until it is built).
    """

    method = ""

    def __init__(self, trial: Trial, pulse_width: float, dxi: float, x_lo: float,
                 x_hi: float):
        self.trial, self.pulse_width = trial, pulse_width
        self.dxi, self.x_lo, self.x_hi = dxi, x_lo, x_hi
        self.base_grid, self.base_index = trial.time_grid(pulse_width)
        self.grid, self.sample_index = self.base_grid, self.base_index
        self.U = trial.interval_inputs(self.grid, pulse_width)
        self.model: HuxleyModel | None = None

    @property
    def n_states(self) -> int:
        return self.model.N + 2

    def prepare(self, params: Parameters) -> float:
        """Build what a run with ``params`` needs and is not built yet; the seconds taken."""
        return 0.0

    def initial_state(self, params: Parameters):
        """(l̃_CE, γ) of the bundle at rest at the trial's start (docs/model.md §6)."""
        z0, g0 = rest_state(params, float(self.trial.length_spline(self.grid[0])))
        return z0, g0

    def rest_z(self, p: ca.MX, params: Parameters):
        """l̃_CE at rest as a differentiable function of ``p`` (Newton from the brentq root)."""
        z0, _ = self.initial_state(params)
        zsym = ca.MX.sym("zr")
        psym = ca.MX.sym("pr", p.numel())
        G = ca.Function("rest_G", [zsym, psym],
                        [self.model.rest_residual(zsym, float(self.U[3, 0]), psym)])
        rf = ca.rootfinder("rest_newton", "newton", G, {"abstol": 1e-14, "max_iter": 50})
        return rf(z0, p)

    def run(self, params: Parameters) -> tuple[np.ndarray, dict]:
        """The model outputs on the integration grid (``HuxleyModel.OUTPUTS`` × grid) and
        the integrator's statistics."""
        raise NotImplementedError

    def sensitivities(self, params: Parameters, names: tuple):
        """Force on the samples and d force/dθ for the parameters ``names``."""
        raise NotImplementedError

    def symbolic_outputs(self, p: ca.MX, params: Parameters) -> ca.MX:
        """The outputs on the sample times as an MX expression of ``p``."""
        raise NotImplementedError
