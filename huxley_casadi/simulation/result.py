"""The outputs of a simulation (:class:`SimulationResult`), their units (:data:`FIELDS`),
their assembly and checks, and :class:`SimulationError`. The result's table, CSV file and
figure are drawn by :mod:`.presentation`."""
from __future__ import annotations

import dataclasses
import textwrap
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..errors import SolverFailure
from ..model import HuxleyModel
from ..parameters import Parameters
from ..trial import Trial
from .base import CUMULATIVE
from . import presentation

#: force-balance residual above this (× F_max) at any sample means the solve failed
RESIDUAL_TOL = 1e-8
#: attached fraction above this at a window edge means the window is too narrow for the
#: force criterion of the grid (≤ 1e-3 F_max, docs/numerics.md). The force error
#: of a truncated window is ≈ 3 × that fraction × F_max (part B there, animal 5's
#: sin_0.50mm_3Hz_ecc: fraction 4e-3, 3e-4, 2e-5 → error 1.1e-2, 9.8e-4, 5.5e-5 F_max), so
#: 1e-4 warns from ≈ 3e-4 F_max on. A bound of 1e-5 would warn on animal 5's own truth at
#: the default window (fraction 1.7e-5, error 5.5e-5 F_max against x_hi = 7.5).
EDGE_TOL = 1e-4
#: attached fraction above this at the window's right edge (the last point, or any point
#: that left the window in a step: simulation output ``n_edge``) fails the run: the force
#: of those bridges, ≈ 3 × the fraction × F_max, is then 3e-3 F_max, the recordings' noise.
#: (Their detachments are counted, in J2, as they leave: ``n_lost``.)
EDGE_ERROR = 1e-3


#: every per-sample array of :class:`SimulationResult`: its unit (SI, in ASCII, as CSV
#: headers and data frames show it; "1" for a dimensionless quantity) and its meaning
#: (docs/model.md equations). The one unit table of the results: a field added to the
#: result gets its row here, and tests/test_result_api.py fails for a field without one.
FIELDS: dict[str, tuple[str, str]] = {
    "t": ("s", "the trial's sample times"),
    "force": ("N", "F_SEE, the series elastic element's force: what the transducer "
                   "measures (Eqn 2)"),
    "f_ce": ("N", "contractile element force, the first moment of the attached "
                  "fraction (Eqn 10)"),
    "f_pee": ("N", "parallel elastic element force (section 2)"),
    "l_ce": ("m", "contractile element length, the algebraic state of the DAE (section 6)"),
    "gamma": ("1", "free Ca2+ concentration, normalised (Eqn 6)"),
    "q": ("1", "active state, the fraction of cross-bridges taking part (Eqn 5)"),
    "j1": ("1/s", "cross-bridge detachment flux below x_split = 0.8 h (J1, Eqn 11)"),
    "j2": ("1/s", "cross-bridge detachment flux above x_split (J2, Eqn 11)"),
    "p_cb": ("W/kg", "cross-bridge metabolic power c1 J1 + c2 J2 (Eqn 11)"),
    "p_act": ("W/kg", "activation (Ca2+ pumping) metabolic power c3 gamma (Eqn 12)"),
    "p_tot": ("W/kg", "total metabolic power P_cb + P_act (Eqn 13)"),
    "residual": ("N", "force-balance residual of the DAE's algebraic equation (section 6); "
                      "a run fails above RESIDUAL_TOL F_max"),
    "n_edge": ("1", "attached fraction at the bond-length grid's edges, the window's "
                    "adequacy (warns above EDGE_TOL)"),
    "int_j1": ("1", "integral of J1 from the trial's start, the integrator's own quadrature "
                    "of the detachment flux (Eqn 11)"),
    "int_j2": ("1", "integral of J2 from the trial's start (Eqn 11)"),
    "int_gamma": ("s", "integral of gamma from the trial's start (Eqn 12)"),
    "n_lost": ("1", "attached fraction times bond length [h] lost at the bond-length "
                    "window's right edge since the trial's start (collocation)"),
    "e_cb": ("J/kg", "cross-bridge energy c1 int J1 + c2 int J2 since the trial's start "
                     "(Eqn 11)"),
    "e_act": ("J/kg", "activation energy c3 int gamma since the trial's start (Eqn 12)"),
}


class SimulationError(SolverFailure):
    """An integrator or Newton solve failed; the message names the trial and the status."""


@dataclass
class SimulationResult:
    """The outputs of one simulation on the trial's sample times, in SI units (powers per
    kilogram of muscle, fluxes in s⁻¹).

    ``trial`` (str) is the trial's name; ``method`` (str) the integrator, "collocation" or
    "idas"; ``n_states`` (int) the DAE's differential and algebraic states;
    ``wall_time`` [s] the integration's wall-clock time (building excluded); ``stats``
    (dict) the integrator's counters (collocation: Newton variant, steps, fallbacks; IDAS:
    its step and evaluation counts). Every other field is an array with one value per
    sample of ``t``, its unit and meaning in :data:`FIELDS` (listed below).

    ``to_dataframe()`` gives the arrays as a pandas data frame, ``to_csv(path)`` writes
    them with the units in the header, ``plot()`` draws length, force, activation and
    metabolic power against time; ``repr`` is one line without arrays.
    """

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
    # cumulative from the trial's start (simulation.base.CUMULATIVE): the integrator's own
    # integrals of J1, J2 [−] and γ [s], the attached mass lost at the window's right edge
    # [h], and the energies e_cb = c1 ∫J1 + c2 ∫J2, e_act = c3 ∫γ [J kg⁻¹] (Eqns 11–12)
    int_j1: np.ndarray | None = None
    int_j2: np.ndarray | None = None
    int_gamma: np.ndarray | None = None
    n_lost: np.ndarray | None = None
    e_cb: np.ndarray | None = None
    e_act: np.ndarray | None = None

    @property
    def max_residual(self) -> float:
        """The largest force-balance residual [N] over the samples."""
        return float(np.max(np.abs(self.residual)))

    def __repr__(self) -> str:
        return presentation.summary(self.trial, self.method, self.t, self.force)

    def columns(self) -> dict[str, np.ndarray]:
        """Every per-sample array under its field name, in the fields' order (``t``
        first): what the data frame and the CSV file hold."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray) and v.shape == self.t.shape:
                out[f.name] = v
        return out

    def units(self) -> dict[str, str]:
        """The unit of every column of :meth:`columns` (from :data:`FIELDS`)."""
        return {k: FIELDS[k][0] for k in self.columns()}

    def to_dataframe(self, *, units: bool = False):
        """A pandas DataFrame with one row per sample and one column per array field
        (``t`` first), in SI units. The units are in ``df.attrs["units"]`` (and the trial
        and method in ``df.attrs``); with ``units=True`` also in the column names, as in
        the CSV file (``force [N]``). Needs pandas (the ``dataframe`` extra:
        ``pip install "huxley_casadi[dataframe]"``)."""
        return presentation.dataframe(self.columns(), self.units(), with_units=units,
                                      attrs=dict(trial=self.trial, method=self.method))

    def to_csv(self, path):
        """Write every array field as a CSV file, atomically: a header with the units
        (``t [s],force [N],…``), then one row per sample at 10 significant digits.
        Returns the path."""
        return presentation.write_table(path, self.columns(), self.units())

    def plot(self, trial: Trial | None = None):
        """A matplotlib figure against time [s]: CE length [mm]; force [mN] (F_SEE, F_CE,
        F_PEE, and the measured force of ``trial`` if it has one); free Ca²⁺ γ and active
        state q (with ``trial``'s stimulus pulses); metabolic power P_tot, P_cb, P_act
        [W kg⁻¹] (docs/model.md Eqns 11–13). Returns the Figure."""
        return presentation.plot(self, trial)


# (help() lists the arrays from the table, so that the two never disagree)
SimulationResult.__doc__ += "\n    Per-sample arrays\n    -----------------\n" + "".join(
    f"    {name} : [{unit}]\n" + textwrap.fill(meaning, 88, initial_indent=" " * 8,
                                               subsequent_indent=" " * 8) + "\n"
    for name, (unit, meaning) in FIELDS.items())


def assemble(trial: Trial, method: str, Y: np.ndarray, n_states: int, wall: float,
             stats: dict) -> SimulationResult:
    """The result from the model outputs ``Y`` on the sample times (rows:
    ``HuxleyModel.OUTPUTS``)."""
    out = dict(zip(HuxleyModel.OUTPUTS + CUMULATIVE, Y))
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


def check_edge(r: SimulationResult) -> None:
    """Raise :class:`SimulationError` where the window's right edge carried more than
    :data:`EDGE_ERROR` (``n_edge``): the run of a simulation asked for accuracy (the
    time-step control of ``simulate``); a fit's far start, whose bridges may run off the
    window, keeps the warning of :func:`verify`."""
    if float(np.max(r.n_edge)) > EDGE_ERROR:
        i = int(np.argmax(r.n_edge))
        raise SimulationError(
            f"trial {r.trial!r}: {r.method}: attached fraction {r.n_edge[i]:.2g} at the right "
            f"edge of the bond-length window at t = {r.t[i]:.6g} s (bound {EDGE_ERROR:g}): "
            f"bridges leave it with their force; widen the window, e.g. "
            f"simulate(..., x_hi=7.5) or Simulator(trial, x_hi=7.5) (default 5.5 h)")


def first_line(e: Exception) -> str:
    """The last non-empty line of a CasADi error message (the one that says what failed)."""
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    return lines[-1] if lines else repr(e)
