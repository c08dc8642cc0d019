"""The energetics problem of one animal (docs/model.md §7; §8 step 3): c1, c2, c3 from its
metabolic trials.

Each metabolic trial's first contraction cycle is simulated with the animal's parameters
(identified, or the truth on virtual data); the cycle features J̄1, J̄2, γ̄ and the measured
powers then give a small linear least-squares problem with c ≥ 0
(:func:`huxley_casadi.energetics.fit_energetics`). ::

    problem = prepare(params, trials, animal=3)      # measured power, r_F from trial.meta
    result = problem.solve()                          # JSON-serialisable dict

The measured mean metabolic power [W kg⁻¹] and the force-decline ratio ``r_F`` of a trial
are read from ``trial.meta[POWER_KEY]`` and ``trial.meta[R_F_KEY]`` unless given as
mappings from trial name to value; the movement frequency from ``trial.meta['frequency']``
[Hz] unless a period is given.
"""
from __future__ import annotations

import math
import platform
import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import casadi as ca
import numpy as np
import scipy

from huxley_casadi._version import __version__
from huxley_casadi.cost import rmse_rel
from huxley_casadi.energetics import (COSTS, CycleFeatures, EnergeticsFit, cycle_features,
                                      cycle_period, cycle_signal, fit_energetics,
                                      simulate_first_cycle)
from huxley_casadi.errors import UserError
from huxley_casadi.parameters import Parameters
from huxley_casadi.records import jsonable
from huxley_casadi.simulation import SimulationResult
from huxley_casadi.trial import Trial

#: trial.meta key of the measured mean metabolic power [W kg⁻¹] (resting subtracted)
POWER_KEY = "p_met"
#: trial.meta key of the force-decline ratio r_F [-]
R_F_KEY = "r_F"

UNITS = {"c1": "J/kg", "c2": "J/kg", "c3": "W/kg", "power": "W/kg", "rmse_pct": "%",
         "rmse_w_per_kg": "W/kg", "work": "J", "work_per_kg": "J/kg",
         "mech_power_per_kg": "W/kg", "period": "s", "j1": "1/s", "j2": "1/s", "gamma": "1",
         "force_rmse_rel_pct": "% of F_max", "work_measured": "J",
         "work_measured_per_kg": "J/kg", "activation_fraction": "1", "efficiency": "1",
         "mass": "kg"}


def _where(animal, name=None) -> str:
    a = f"animal {animal}" if animal is not None else "energetics"
    return f"{a}, trial {name!r}" if name is not None else a


def _lookup(trial: Trial, given: Mapping | None, key: str, animal, required: bool) -> float:
    """A per-trial number: from ``given[trial.name]`` if a mapping is given, else meta[key]."""
    if given is not None:
        v = given.get(trial.name)
        src = f"the given {key}"
    else:
        v = trial.meta.get(key)
        src = f"meta[{key!r}]"
    if v is None:
        if required:
            what = ("measured metabolic power" if key == POWER_KEY else f"value of {key}")
            raise UserError(f"{_where(animal, trial.name)}: metabolic trial without its {what} "
                            f"({src} missing)")
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        raise UserError(f"{_where(animal, trial.name)}: {src} = {v!r} is not a number") from None


@dataclass(frozen=True)
class CycleTrace:
    """The first movement cycle of one metabolic trial, simulated and measured.

    Attributes
    ----------
    trial : the trial's name.
    t : sample times over the cycle [s] (ends exactly at t0 and t0 + T).
    l_mtc : MTC length [m]; force_model : simulated F_SEE [N]; force_measured : the
        recording's force [N] (None without one); p_cb, p_act : simulated cross-bridge and
        activation power with the costs in ``params`` when simulated [W kg⁻¹] (docs/model.md
        Eqns 11, 12; the fit's costs rescale them, see :meth:`with_costs`).
    j1, j2 : simulated detachment fluxes [s⁻¹]; gamma : γ [-].
    """

    trial: str
    t: np.ndarray
    l_mtc: np.ndarray
    force_model: np.ndarray
    force_measured: np.ndarray | None
    j1: np.ndarray
    j2: np.ndarray
    gamma: np.ndarray
    blebbistatin: bool = False

    def powers(self, c) -> tuple[np.ndarray, np.ndarray]:
        """(P_cb, P_act) over the cycle [W kg⁻¹] with costs ``c`` = {c1, c2, c3} (Eqns 11,
        12; J1 = J2 = 0 after blebbistatin). Instantaneous, first cycle: no r_F."""
        if self.blebbistatin:
            p_cb = np.zeros_like(self.t)
        else:
            p_cb = c["c1"] * self.j1 + c["c2"] * self.j2
        return p_cb, c["c3"] * self.gamma

    def work(self, force) -> float:
        """Net work done by the muscle over the cycle, −∮ F dl_MTC [J] (trapezoidal)."""
        F = np.asarray(force, dtype=float)
        return -float(np.sum(0.5 * (F[1:] + F[:-1]) * np.diff(self.l_mtc)))


def cycle_trace(result: SimulationResult, trial: Trial, period: float | None = None) -> CycleTrace:
    """The :class:`CycleTrace` of a simulated (cut) trial, over its first movement cycle."""
    w = lambda y: cycle_signal(trial, y, period)  # noqa: E731
    t, force = w(result.force)
    meas = None if trial.force is None else w(trial.force)[1]
    return CycleTrace(trial=trial.name, t=t, l_mtc=w(trial.l_mtc)[1], force_model=force,
                      force_measured=meas, j1=w(result.j1)[1], j2=w(result.j2)[1],
                      gamma=w(result.gamma)[1], blebbistatin=bool(trial.blebbistatin))


@dataclass
class EnergeticsProblem:
    """The metabolic trials of one animal and what is needed to fit c1–c3 to them.

    Build it with :func:`prepare`. :meth:`features` simulates the first cycles (once);
    :meth:`solve` fits and returns the result dict; :meth:`traces` gives the simulated
    and measured cycles (force traces, work loops, power over time).
    """

    animal: Any
    params: Parameters
    trials: list[Trial]
    measured: np.ndarray
    r_F: np.ndarray
    periods: list[float]
    method: str = "sequential"
    noise_sd: float | None = None
    sim_method: str = "collocation"
    sim_options: dict = field(default_factory=dict)
    mass: float | None = None
    _features: list[CycleFeatures] | None = field(default=None, repr=False)
    _traces: list[CycleTrace] | None = field(default=None, repr=False)
    sim_wall_time: float = 0.0

    def _simulate(self) -> None:
        t0 = time.perf_counter()
        feats, traces = [], []
        for tr, T in zip(self.trials, self.periods):
            result, cut = simulate_first_cycle(self.params, tr, T, self.sim_method,
                                               **self.sim_options)
            feats.append(cycle_features(result, cut, T, mass=self.bundle_mass))
            traces.append(cycle_trace(result, cut, T))
        self._features, self._traces = feats, traces
        self.sim_wall_time = time.perf_counter() - t0

    @property
    def bundle_mass(self) -> float:
        """Bundle mass for the per-kg work [kg]: the given one, else ``params.mass``."""
        return self.params.mass if self.mass is None else self.mass

    def features(self) -> list[CycleFeatures]:
        """Cycle features of every trial (docs/model.md §7), simulated on first use."""
        if self._features is None:
            self._simulate()
        return self._features

    def traces(self) -> list[CycleTrace]:
        """The simulated and measured first cycles, one per trial (simulated on first use)."""
        if self._traces is None:
            self._simulate()
        return self._traces

    def fit(self, method: str | None = None) -> EnergeticsFit:
        return fit_energetics(self.features(), self.measured, self.r_F, method=method or self.method,
                              animal=self.animal, noise_sd=self.noise_sd)

    def solve(self, method: str | None = None) -> dict:
        """Fit c1–c3 and return the JSON-serialisable result (see :func:`result_dict`)."""
        fit = self.fit(method)
        out = result_dict(fit, self.features(), F_max=self.params.F_max, traces=self.traces())
        out["mass"] = self.bundle_mass
        out["provenance"].update(simulation_method=self.sim_method,
                                 simulation_options=jsonable(self.sim_options),
                                 simulation_wall_time_s=self.sim_wall_time,
                                 parameters=jsonable(self.params.to_dict()))
        return out


def prepare(params: Parameters, trials: Sequence[Trial], *, animal=None,
            measured: Mapping[str, float] | None = None, r_F: Mapping[str, float] | None = None,
            periods: Mapping[str, float] | None = None, method: str = "sequential",
            noise_sd: float | None = None, sim_method: str = "collocation",
            sim_options: dict | None = None, mass: float | None = None) -> EnergeticsProblem:
    """The energetics problem of one animal from its trials (only kind "metabolic" is used).

    Parameters
    ----------
    params : the animal's parameters (their c1–c3 are not used).
    trials : the animal's trials; those of kind "metabolic" are fitted.
    animal : the animal's id, for messages and the result.
    measured, r_F : trial name → measured mean metabolic power [W kg⁻¹] / force-decline
        ratio; default ``trial.meta[POWER_KEY]`` / ``trial.meta[R_F_KEY]``. ``r_F`` is not
        needed for blebbistatin trials.
    periods : trial name → movement period [s]; default 1 / ``trial.meta['frequency']``.
    method : "sequential" (the article's) or "joint" (see ``fit_energetics``).
    noise_sd : known SD of the measured powers [W kg⁻¹] for the standard errors (default:
        from the residuals).
    sim_method, sim_options : passed to :func:`huxley_casadi.simulate`.
    mass : the bundle mass [kg] for the per-kg work and the efficiency (default
        ``params.mass``, from F_max and l_CE,opt; pass a recording's measured mass).

    Bad input (no metabolic trials, a trial without measured power, duplicate names, no
    blebbistatin trials) raises :class:`~huxley_casadi.errors.UserError` naming the animal
    and the trial.
    """
    if not isinstance(params, Parameters):
        raise TypeError(f"params must be Parameters, got {type(params).__name__}")
    if mass is not None and not (math.isfinite(mass) and mass > 0):
        raise UserError(f"{_where(animal)}: bundle mass {mass!r} kg must be finite and > 0")
    met = [tr for tr in trials if tr.kind == "metabolic"]
    if not met:
        raise UserError(f"{_where(animal)}: no metabolic trials")
    names = [tr.name for tr in met]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UserError(f"{_where(animal, dup[0])}: trial name used more than once")
    if not any(tr.blebbistatin for tr in met):
        raise UserError(f"{_where(animal)}: no blebbistatin trials: c3 cannot be separated "
                        f"from c1, c2")
    meas = np.array([_lookup(tr, measured, POWER_KEY, animal, True) for tr in met])
    rf = np.array([_lookup(tr, r_F, R_F_KEY, animal, not tr.blebbistatin) for tr in met])
    per = []
    for tr in met:
        T = None if periods is None else periods.get(tr.name)
        per.append(cycle_period(tr, T))
    return EnergeticsProblem(animal=animal, params=params, trials=met, measured=meas, r_F=rf,
                             periods=per, method=method, noise_sd=noise_sd,
                             sim_method=sim_method, sim_options=dict(sim_options or {}),
                             mass=mass)


def force_rmse_rel(traces: Sequence[CycleTrace], F_max: float) -> float | None:
    """RMSE_rel (docs/model.md Eqn 14, :func:`huxley_casadi.cost.rmse_rel`) over the given
    simulated cycles [% of F_max]; None when none of them has a measured force."""
    have = [c for c in traces if c.force_measured is not None]
    if not have:
        return None
    return rmse_rel([c.t for c in have], [c.force_model for c in have],
                    [c.force_measured for c in have], F_max)


def result_dict(fit: EnergeticsFit, features: Sequence[CycleFeatures] | None = None,
                F_max: float | None = None, traces: Sequence[CycleTrace] | None = None) -> dict:
    """The fit as a JSON-serialisable dict.

    Keys: ``animal, method, c1, c2, c3, c1_se, c2_se, c3_se, at_bound, unconstrained``
    (c and se of the Moore–Penrose solution), ``rmse_pct, rmse_w_per_kg`` (pre-blebbistatin,
    Table 5), ``rmse_bleb_pct, rmse_bleb_w_per_kg``, ``force_rmse_rel_pct`` (Eqn 14 over
    the pre-blebbistatin first cycles, from ``traces``; None without them or without
    measured force), ``predicted`` and ``measured`` (trial name → W kg⁻¹), ``trials`` (one
    dict per trial with its condition, features, powers, activation fraction, efficiency
    and, with ``traces``, its force RMSE_rel and the work from the measured force),
    ``sigma, dof, noise_sd, units, provenance``. NaN is written as None.
    """
    out: dict = {"animal": fit.animal, "method": fit.method}
    for k in COSTS:
        out[k] = fit.c[k]
    for k in COSTS:
        out[f"{k}_se"] = fit.se[k]
    out["at_bound"] = dict(fit.at_bound)
    out["unconstrained"] = {**{k: fit.c_unconstrained[k] for k in COSTS},
                            **{f"{k}_se": fit.se_unconstrained[k] for k in COSTS}}
    out.update(rmse_pct=fit.rmse_pct, rmse_w_per_kg=fit.rmse_w_per_kg,
               rmse_bleb_pct=fit.rmse_bleb_pct, rmse_bleb_w_per_kg=fit.rmse_bleb_w_per_kg)
    rows = fit.per_trial()
    out["force_rmse_rel_pct"] = None
    if traces is not None:
        if [c.trial for c in traces] != list(fit.trials):
            raise ValueError("result_dict: traces are not of the fitted trials, in order")
        pre = [c for c in traces if not c.blebbistatin]
        out["force_rmse_rel_pct"] = force_rmse_rel(pre, F_max) if F_max else None
        for row, c in zip(rows, traces):
            row["force_rmse_rel_pct"] = force_rmse_rel([c], F_max) if F_max else None
            w = None if c.force_measured is None else c.work(c.force_measured)
            row["work_measured"] = w
    if features is not None:
        for row, f in zip(rows, features):
            row.update(condition=f.meta, period=f.period, j1=f.j1, j2=f.j2, gamma=f.gamma,
                       work=f.work, work_per_kg=f.work_per_kg,
                       mech_power_per_kg=f.mech_power_per_kg)
            if row.get("work_measured") is not None and f.mass:
                row["work_measured_per_kg"] = row["work_measured"] / f.mass
    out["predicted"] = {r["name"]: r["predicted"] for r in rows}
    out["measured"] = {r["name"]: r["measured"] for r in rows}
    out["trials"] = rows
    out.update(sigma=fit.sigma, dof=fit.dof, noise_sd=fit.noise_sd, units=UNITS)
    out["provenance"] = {"huxley_casadi": __version__, "casadi": ca.__version__,
                         "numpy": np.__version__, "scipy": scipy.__version__,
                         "python": platform.python_version(), "fit": "scipy.optimize.lsq_linear "
                         "(bvls) for c >= 0; numpy.linalg.pinv for the unconstrained solution"}
    return jsonable(out)


def solve_features(features: Sequence[CycleFeatures], measured, r_F, *, animal=None,
                   method: str = "sequential", noise_sd: float | None = None,
                   F_max: float | None = None) -> dict:
    """Fit already computed cycle features (no simulation) and return the result dict."""
    fit = fit_energetics(features, measured, r_F, method=method, animal=animal, noise_sd=noise_sd)
    return result_dict(fit, features, F_max)


def run(params: Parameters, trials: Sequence[Trial], **kwargs) -> dict:
    """:func:`prepare` and solve in one call."""
    return prepare(params, trials, **kwargs).solve()
