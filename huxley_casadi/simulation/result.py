"""The outputs of a simulation (:class:`SimulationResult`), their assembly and checks, and
:class:`SimulationError`."""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from ..errors import SolverFailure
from ..model import HuxleyModel
from ..parameters import Parameters
from ..trial import Trial

#: force-balance residual above this (× F_max) at any sample means the solve failed
RESIDUAL_TOL = 1e-8
#: attached fraction above this at a window edge means the window is too narrow for the
#: force criterion of the grid (≤ 1e-3 F_max, docs/numerics.md). The force error
#: of a truncated window is ≈ 3 × that fraction × F_max (part B there, animal 5's
#: sin_0.50mm_3Hz_ecc: fraction 4e-3, 3e-4, 2e-5 → error 1.1e-2, 9.8e-4, 5.5e-5 F_max), so
#: 1e-4 warns from ≈ 3e-4 F_max on. A bound of 1e-5 would warn on animal 5's own truth at
#: the default window (fraction 1.7e-5, error 5.5e-5 F_max against x_hi = 7.5).
EDGE_TOL = 1e-4


class SimulationError(SolverFailure):
    """An integrator or Newton solve failed; the message names the trial and the status."""


@dataclass
class SimulationResult:
    """Outputs on the trial's sample times (SI; powers in W kg⁻¹, fluxes in s⁻¹)."""

    trial: str
    method: str
    t: np.ndarray
    force: np.ndarray        # F_SEE, what the transducer measures [N]
    f_ce: np.ndarray
    f_pee: np.ndarray
    l_ce: np.ndarray
    gamma: np.ndarray
    q: np.ndarray
    j1: np.ndarray
    j2: np.ndarray
    p_cb: np.ndarray
    p_act: np.ndarray
    p_tot: np.ndarray
    residual: np.ndarray     # force-balance residual [N]
    n_edge: np.ndarray       # attached fraction at the grid's edges (window adequacy)
    n_states: int
    wall_time: float
    stats: dict = field(default_factory=dict)

    @property
    def max_residual(self) -> float:
        return float(np.max(np.abs(self.residual)))


def assemble(trial: Trial, method: str, Y: np.ndarray, n_states: int, wall: float,
             stats: dict) -> SimulationResult:
    """The result from the model outputs ``Y`` on the sample times (rows:
    ``HuxleyModel.OUTPUTS``)."""
    out = dict(zip(HuxleyModel.OUTPUTS, Y))
    return SimulationResult(trial=trial.name, method=method, t=trial.t.copy(),
                            n_states=n_states, wall_time=wall, stats=stats, **out)


def verify(r: SimulationResult, params: Parameters) -> None:
    """Raise :class:`SimulationError` where the force is not finite or the force balance
    is not solved; warn when the window's edges carry more than :data:`EDGE_TOL`.

    The residual is compared relative to F_max (``|residual| / F_max`` against
    :data:`RESIDUAL_TOL`), so the check means the same at every force scale, and a residual
    that is not a number fails it (``~(rel <= tol)``, not ``rel > tol``)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        rel = np.abs(r.residual) / params.F_max
    bad = ~np.isfinite(r.force) | ~(rel <= RESIDUAL_TOL)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise SimulationError(
            f"trial {r.trial!r}: {r.method} solve failed at t = {r.t[i]:.6g} s "
            f"(force {r.force[i]:.3g} N, force-balance residual {r.residual[i]:.3g} N = "
            f"{rel[i]:.3g} F_max; the bound is {RESIDUAL_TOL:g} F_max)")
    if float(np.max(r.n_edge)) > EDGE_TOL:
        # (stacklevel: the caller of Simulator.run)
        warnings.warn(f"trial {r.trial!r}: attached fraction {np.max(r.n_edge):.2g} at "
                      f"the edge of the bond-length grid; widen x_lo/x_hi", RuntimeWarning,
                      stacklevel=3)


def first_line(e: Exception) -> str:
    """The last non-empty line of a CasADi error message (the one that says what failed)."""
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    return lines[-1] if lines else repr(e)
