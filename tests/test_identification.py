"""Identification: scaling, starts, the NLP (gradient, recovery, constraints), failed
starts, checkpoints, parallel starts, identifiability, and the scripts."""
from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import huxley_casadi as hc
from huxley_casadi import estimation as est
from huxley_casadi import records
from huxley_casadi.cost import Eqn14Residual, JointResidual, WindowResidual
from huxley_casadi.errors import SolverFailure
from huxley_casadi.estimation import callbacks, fitting, multistart, options
from huxley_casadi.estimation import problem as est_problem
from huxley_casadi.grid import DEFAULT_DXI
from huxley_casadi.simulation import SimulationError
from huxley_casadi.problems import dynamic as dynamic_problem
from huxley_casadi.problems import procedure
from huxley_casadi.problems.settings import IdentifySettings
from huxley_casadi.problems import joint as joint_problem
from huxley_casadi.problems import static as static_problem

from conftest import COARSE_DXI, isometric_trial, sinusoid_trial

ROOT = Path(__file__).resolve().parents[1]
NOISE = 0.003          # force noise SD as a fraction of F_max (docs/experiment.md)


def _measured(P, trials, noise=0.0, seed=0, kind=None, dxi=DEFAULT_DXI):
    """The trials with forces simulated with P (on the grid of spacing ``dxi``), plus
    seeded white noise of noise·F_max; isometric trials get their offset from l_MTC,opt in
    ``meta`` (as recordings have)."""
    rng = np.random.default_rng(seed)
    out = []
    for tr in trials:
        F = est.simulator(tr, "collocation", P.pulse_width, dxi).run(P).force
        F = F + rng.normal(0.0, noise * P.F_max, F.size) if noise else F
        meta = dict(tr.meta)
        if np.ptp(tr.l_mtc) == 0:
            meta.setdefault("offset", float(tr.l_mtc[0] - P.l_mtc_opt))
        out.append(hc.Trial(t=tr.t, l_mtc=tr.l_mtc, pulse_times=tr.pulse_times, force=F,
                            name=tr.name, kind=kind or tr.kind, meta=meta))
    return out


@pytest.fixture(scope="module")
def truth():
    return hc.Parameters.virtual_animal(1)


@pytest.fixture(scope="module")
def dyn_trials(truth):
    """A concentric and an eccentric 4-Hz cycle and a 50-Hz isometric train (1.1 s in all)."""
    P = truth
    trs = [sinusoid_trial(P, amplitude=0.25e-3, frequency=4.0, n_pulses=4, phase="con", cycles=1),
           sinusoid_trial(P, amplitude=0.25e-3, frequency=4.0, n_pulses=4, phase="ecc", cycles=1),
           isometric_trial(P, offset=0.0, rate=50.0, train=0.1, rest=0.05, after=0.2,
                           name="ff_050Hz")]
    kinds = ["sinusoid", "sinusoid", "force_frequency"]
    return [_measured(P, [tr], kind=k)[0] for tr, k in zip(trs, kinds)]


@pytest.fixture(scope="module")
def dyn_problem(truth, dyn_trials):
    return dynamic_problem.prepare(dyn_trials, truth, animal="test")


@pytest.fixture(scope="module")
def near_truth_fit(truth, dyn_problem):
    """One start 15–25 % off the truth, on noise-free data."""
    z_true = dyn_problem.space.to_z({n: getattr(truth, n) for n in hc.DYNAMIC})
    z0 = z_true + np.log([1.2, 0.8, 1.25, 0.85, 1.15, 1.2])
    return est.fit(dyn_problem, z0[None, :]), z_true


# -- scaling and starts ----------------------------------------------------------------------
def test_parameter_space_round_trip_and_log_scaling():
    sp = est.ParameterSpace.from_bounds(est.DYNAMIC_BOUNDS)
    v = dict(f1=340.0, g2=1.6e4, g3=530.0, tau_act=0.036, tau_deact=0.079, kappa=0.26)
    z = sp.to_z(v)
    assert np.allclose(z, np.log(list(v.values())))
    back = sp.from_z(z)
    assert all(back[n] == pytest.approx(v[n], rel=1e-14) for n in v)
    assert np.allclose(sp.dtheta_dz(z), list(v.values()))
    assert sp.at_bound(v) == []
    assert sp.at_bound({**v, "kappa": 2.0}) == ["kappa"]
    with pytest.raises(ValueError, match="log scaling"):
        est.ParameterSpace(("f1",), (0.0,), (1.0,), ("log",))
    with pytest.raises(ValueError, match="unknown parameter"):
        est.ParameterSpace(("f9",), (1.0,), (2.0,), ("log",))


@pytest.mark.parametrize("method", ["sobol", "lhs"])
def test_starts_are_seeded_and_inside_the_box(method):
    sp = est.ParameterSpace.from_bounds(est.DYNAMIC_BOUNDS)
    a = est.sample_starts(sp, 5, seed=7, method=method, box=est.DYNAMIC_START_BOX)
    b = est.sample_starts(sp, 5, seed=7, method=method, box=est.DYNAMIC_START_BOX)
    c = est.sample_starts(sp, 5, seed=8, method=method, box=est.DYNAMIC_START_BOX)
    assert a.shape == (5, 6) and np.array_equal(a, b) and not np.allclose(a, c)
    lo = sp.to_z({k: v[0] for k, v in est.DYNAMIC_START_BOX.items()})
    hi = sp.to_z({k: v[1] for k, v in est.DYNAMIC_START_BOX.items()})
    assert np.all(a >= lo) and np.all(a <= hi)
    # quasi-random: every coordinate's 5 points are spread over the box, not clumped
    u = (a - lo) / (hi - lo)
    assert np.all(u.max(axis=0) - u.min(axis=0) > 0.4)


# -- the NLP -----------------------------------------------------------------------------------
def _check_gradient(pb, z, h):
    """Jᵀr of the evaluator at z against central differences of ½‖r‖² (plain runs)."""
    ev = est.Evaluator(pb)
    e = ev(z)
    assert e.ok and not e.fd_trials
    g = e.J.T @ e.r
    fd = np.array([(ev.cost(z + h * d) - ev.cost(z - h * d)) / (2 * h) for d in np.eye(z.size)])
    assert np.allclose(g, fd, rtol=2e-5, atol=1e-7 * np.abs(g).max()), (g, fd)


def test_gradient_matches_central_differences(truth, dyn_trials):
    """Jᵀr from the forward sensitivities against central differences of ½‖r‖² from plain
    simulations, on noisy data away from the optimum."""
    noisy = _measured(truth, dyn_trials, noise=NOISE, seed=11)
    pb = dynamic_problem.prepare(noisy, truth, animal="test")
    z = pb.space.to_z({n: getattr(truth, n) for n in hc.DYNAMIC}) + np.log(
        [1.1, 0.9, 1.1, 1.05, 0.95, 1.1])
    _check_gradient(pb, z, h=1e-5)


def test_small_fit_recovers_the_truth(near_truth_fit, truth):
    res, z_true = near_truth_fit
    best = res.starts[0]
    # IPOPT's own test or ours (the Gauss–Newton step below 0.1 standard errors)
    assert best.status in ("Solve_Succeeded", options.CONVERGED_GN), best.status
    assert best.success and not best.flagged
    assert res.rmse < 1e-4                         # noise-free data: the model fits exactly
    for n in hc.DYNAMIC:
        assert res.values[n] == pytest.approx(getattr(truth, n), rel=1e-3), n
    assert best.iterations < 30


def test_force_balance_residual_at_the_solution(near_truth_fit, truth):
    res, _ = near_truth_fit
    assert 0.0 < res.max_residual <= 1e-8 * truth.F_max


def test_identifiability_at_the_optimum_names_parameters(near_truth_fit):
    res, _ = near_truth_fit
    idn = res.identifiability
    assert idn.names == list(hc.DYNAMIC)
    assert np.allclose(idn.corr, idn.corr.T) and np.allclose(np.diag(idn.corr), 1.0)
    assert np.all(idn.eigenvalues > 0) and np.all(np.diff(idn.eigenvalues) >= 0)
    d = idn.to_dict()
    assert d["condition"] == pytest.approx(idn.eigenvalues[-1] / idn.eigenvalues[0])
    json.dumps(d)


def test_static_fit_with_full_model_recovers_f_max_despite_unfused_plateau(truth):
    """A 100-Hz tetanus of 4-ms pulses reaches q ≈ 0.9, so the plateau is ≈ 0.9 F_max f_isom:
    the static fit simulates the trials with the full model and gets every static
    parameter back (noise-free data, SEE taut at rest at these lengths)."""
    P = truth
    trs = [isometric_trial(P, offset=d * 1e-3, rate=100.0, train=0.3, rest=0.1, after=0.02,
                           name=f"fl_{d:+.2f}mm") for d in (0.0, 0.25, 0.5, 0.75)]
    data = _measured(P, trs, kind="force_length")
    (_, act), = static_problem.measured_features([data[0]], P.pulse_width)
    assert 0.85 < act / P.F_max < 0.95                       # the trap
    pb = static_problem.prepare(data, 6.0e-3, P, animal="test")
    z0 = pb.space.to_z({"F_max": 1.1 * P.F_max, "l_ce_opt": 1.02 * P.l_ce_opt,
                        "l_see_slack": 0.95 * P.l_see_slack, "eps_pee": 0.7})
    res = est.fit(pb, z0[None, :])
    assert res.starts[0].success
    assert res.rmse < 1e-6                                   # % of F_ref; noise-free data
    for n in hc.STATIC:
        assert res.values[n] == pytest.approx(getattr(P, n), rel=1e-5), n
    assert res.params.l_pee_slack == pytest.approx(res.params.l_ce_opt, rel=1e-14)   # tied
    assert res.max_residual <= 1e-8 * P.F_max


def test_dynamic_fit_with_free_f_max_recovers_it_from_a_biased_static_estimate(truth, dyn_trials):
    """The first stage 2 of an animal fits F_max too (problems.dynamic, round 1): from a
    static estimate 8 % high (what the prior dynamics gave for animal 1) it returns the
    truth, F_max included, on noise-free data. On the grid of Δξ = COARSE_DXI (data and fit
    alike): its 7-parameter sensitivity step compiles in a minute and a half, that of the
    default grid in six (on a cold cache, as in CI; tests/conftest.py compiles it)."""
    base = truth.replace(F_max=1.08 * truth.F_max)
    data = _measured(truth, dyn_trials, dxi=COARSE_DXI)
    pb = dataclasses.replace(dynamic_problem.prepare(data, base, animal="test", free_F_max=True),
                             dxi=COARSE_DXI)
    assert pb.space.names == hc.DYNAMIC + ("F_max",)
    assert pb.space.lower[-1] == pytest.approx(0.5 * base.F_max)
    assert "+ F_max" in pb.label
    z0 = pb.space.to_z({**{n: getattr(truth, n) for n in hc.DYNAMIC}, "F_max": base.F_max})
    z0[:6] += np.log([1.2, 0.8, 1.25, 0.85, 1.15, 1.2])
    res = est.fit(pb, z0[None, :])
    assert res.starts[0].accepted
    assert res.rmse < 1e-4
    for n in hc.DYNAMIC + ("F_max",):
        assert res.values[n] == pytest.approx(getattr(truth, n), rel=1e-3), n
    # Sobol starts: the free F_max starts at the static estimate, the others vary
    z = dynamic_problem.starts(pb, 4, seed=1)
    assert np.allclose(z[:, -1], np.log(base.F_max)) and np.ptp(z[:, 0]) > 0.1
    # a warm start from a fit without F_max takes it from the base
    zw = dynamic_problem.starts(pb, 4, seed=1, previous={n: getattr(truth, n) for n in hc.DYNAMIC})
    assert zw.shape == (1, 7) and zw[0, -1] == pytest.approx(np.log(base.F_max))


def test_joint_residual_weighs_each_window_by_the_precision_of_its_mean():
    """Static rows of the joint residual carry the noise of an average dynamic row
    (row_scale, checked by Monte Carlo): a window of n samples counts as n samples."""
    rng = np.random.default_rng(5)
    t_dyn = [np.arange(2001) / 2000.0, np.arange(1001) / 2000.0]
    t_fl = [np.arange(801) / 2000.0, np.arange(601) / 2000.0]
    win = [[(0.0, 0.09), (0.3, 0.4)], [(0.0, 0.05), (0.2, 0.3)]]
    y_dyn = [np.zeros(t.size) for t in t_dyn]
    y_fl = [np.zeros(t.size) for t in t_fl]
    jr = JointResidual(Eqn14Residual(t_dyn, y_dyn, 0.1), WindowResidual(t_fl, y_fl, win, 0.1))
    assert jr.n_trials == 4 and jr.size == 2001 + 1001 + 4
    sigma = 1e-3
    draws = np.array([jr.residual([rng.normal(0, sigma, t.size) for t in t_dyn + t_fl])
                      for _ in range(3000)])
    emp = draws.std(axis=0)
    rs = jr.row_scale()
    assert np.allclose(emp[-4:], sigma * rs[-4:], rtol=0.08)          # static rows
    assert np.allclose(rs[-4:], jr.s_bar)
    assert jr.s_bar == pytest.approx(np.sqrt(np.mean(rs[:-4] ** 2)))
    # dynamic rows are Eqn 14's, unchanged
    m = [rng.normal(0, 1e-3, t.size) for t in t_dyn + t_fl]
    assert np.array_equal(jr.residual(m)[:3002], Eqn14Residual(t_dyn, y_dyn, 0.1).residual(m[:2]))
    parts = jr.part_rmse(m)
    assert parts["dynamic"] == pytest.approx(Eqn14Residual(t_dyn, y_dyn, 0.1).rmse(m[:2]))
    assert parts["static"] == pytest.approx(WindowResidual(t_fl, y_fl, win, 0.1).rmse(m[2:]))


@pytest.fixture(scope="module")
def fl_trials(truth):
    """Four tetani at l_MTC,opt + 0 … 0.75 mm (force–length trials, offsets in meta)."""
    P = truth
    trs = [isometric_trial(P, offset=d * 1e-3, rate=100.0, train=0.3, rest=0.1, after=0.02,
                           name=f"fl_{d:+.2f}mm") for d in (0.0, 0.25, 0.5, 0.75)]
    return _measured(P, trs, kind="force_length")


def test_joint_gradient_matches_central_differences(truth, dyn_trials, fl_trials):
    """The joint fit's Jᵀr (two sensitivity passes, the l_PEE,0 tie, the window weights)
    against central differences of ½‖r‖², on noisy data away from the optimum."""
    noisy = _measured(truth, dyn_trials + fl_trials, noise=NOISE, seed=12)
    pb = joint_problem.prepare(noisy, 6.0e-3, truth, animal="test")
    assert pb.space.names == joint_problem.NAMES and pb.sens_passes == joint_problem.SENS_GROUPS
    assert [tr.kind for tr in pb.trials] == ["sinusoid"] * 2 + ["force_frequency"] + ["force_length"] * 4
    z = pb.space.to_z({n: getattr(truth, n) for n in joint_problem.NAMES}) + np.log(
        [1.1, 0.9, 1.1, 1.05, 0.95, 1.1, 1.02, 0.99, 1.03, 1.1])
    # h = 1e-6, not 1e-5: the eccentric cycle's force is strongly curved in l_CE,opt on
    # the scale of a bond-length cell (the discretisation ripple, estimation/options.py); its
    # central-difference error falls as h² (0.33, 3.8e-3, 3.8e-5 of the column's largest
    # entry at h = 1e-4, 1e-5, 1e-6), so 1e-5 is still truncation.
    _check_gradient(pb, z, h=1e-6)


def test_joint_fit_recovers_every_parameter_from_the_alternations_bias(truth, dyn_trials, fl_trials):
    """From the kind of point the alternation left on animals 1–2 (l_SEE,0 +4.6 %,
    l_CE,opt −1.4 %, g2 ×2.45, F_max +1 %), the joint fit returns the truth on noise-free
    data: all ten parameters, with both parts of the residual at zero. (With M₀ of a fixed
    lattice it stalled on a rippled valley, g2 +191 %, l_SEE,0 +4.2 %: docs/identification.md
    §5.)"""
    T = truth
    off = {"F_max": 1.01, "l_ce_opt": 0.986, "l_see_slack": 1.046, "eps_pee": 1.08,
           "f1": 1.014, "g2": 2.45, "g3": 1.016, "tau_act": 0.98, "tau_deact": 1.02, "kappa": 1.03}
    base = T.replace(**{n: f * getattr(T, n) for n, f in off.items()})
    base = base.replace(l_pee_slack=base.l_ce_opt)
    pb = joint_problem.prepare(dyn_trials + fl_trials, 6.0e-3, base, animal="test")
    res = est.fit(pb, joint_problem.starts(pb))
    assert res.starts[0].accepted, res.starts[0].status
    for n in joint_problem.NAMES:
        assert res.values[n] == pytest.approx(getattr(T, n), rel=2e-3), n
    dyn_rmse, static_rmse = joint_problem.split_rmse(pb, res)
    assert dyn_rmse < 1e-3 and static_rmse < 1e-3
    assert res.params.l_pee_slack == pytest.approx(res.params.l_ce_opt, rel=1e-14)
    assert res.max_residual <= 1e-8 * T.F_max


class _FakeFit:
    """Stands in for estimation.fit in the round logic of identify_animal: records
    each problem and returns prescribed values."""

    def __init__(self, static_answers, dynamic_answers):
        self.static, self.dynamic, self.calls = list(static_answers), list(dynamic_answers), []
        self.problems = []

    def __call__(self, problem, z, **kw):
        names = problem.space.names
        self.calls.append((problem.label, names, problem.space.from_z(z[0])))
        self.problems.append(problem)
        vals = dict((self.static if "static" in problem.label else self.dynamic).pop(0))
        vals = {n: vals.get(n, getattr(problem.base, n)) for n in names}
        params = problem.base.replace(**vals)
        if "l_ce_opt" in vals:
            params = params.replace(l_pee_slack=params.l_ce_opt)
        st = est.StartResult(index=0, start={}, values=vals, cost=0.0, rmse=0.1,
                             status="Solve_Succeeded", success=True, accepted=True,
                             flagged=False, iterations=1, n_eval=1, n_failed_eval=0, n_fd=0,
                             wall_time=0.0, eval_time=0.0, sim_time=0.0)
        parts = dict(dynamic=0.1, static=0.01) if hasattr(problem.residual, "part_rmse") else {}
        return est.FitResult(label=problem.label, names=list(names), values=vals, params=params,
                             rmse=0.1, best_index=0, starts=[st], identifiability=None,
                             per_trial_rmse={}, max_residual=0.0, at_bound=[], wall_time=0.0,
                             part_rmse=parts)


def _fl_stub(P):
    """Force–length trials with a made-up force (the round logic never simulates them)."""
    out = []
    for d in (0.0, 0.5):
        tr = isometric_trial(P, offset=d * 1e-3, rate=100.0, train=0.2, rest=0.05, after=0.02)
        out.append(hc.Trial(t=tr.t, l_mtc=tr.l_mtc, pulse_times=tr.pulse_times,
                            force=np.full(tr.t.size, 0.5 * P.F_max), kind="force_length",
                            name=tr.name, meta={"offset": d * 1e-3}))
    return out


#: the defaults ``identify_animal`` had before its options became IdentifySettings; the
#: round-logic tests below were written against them, so they state them explicitly
_OLD_DEFAULTS = dict(static_starts=4, samples_per_step=1, joint=False, refine_solver="ipopt",
                     joint_single_pass=False, workers=1)


def _identify(trials, fibre_length_rest, *, animal, **kw):
    """procedure.identify_animal with the old defaults, ``kw`` overriding them."""
    return procedure.identify_animal(trials, fibre_length_rest,
                                     IdentifySettings(**{**_OLD_DEFAULTS, **kw}), animal=animal)


def test_rounds_free_f_max_first_then_hold_it_and_stop_on_agreement(monkeypatch, truth, dyn_trials):
    T = truth
    geo = {n: getattr(T, n) for n in ("l_ce_opt", "l_see_slack", "eps_pee")}
    dyn_true = {n: getattr(T, n) for n in hc.DYNAMIC}
    fake = _FakeFit(static_answers=[{**geo, "F_max": 1.08 * T.F_max},    # prior dynamics
                                       {**geo, "F_max": T.F_max}],          # agrees: stop
                    dynamic_answers=[{**dyn_true, "F_max": T.F_max}])
    monkeypatch.setattr(procedure, "fit", fake)
    r = _identify(_fl_stub(T) + dyn_trials, T.l_ce_opt, animal="t",
                  max_rounds=4, joint=False)
    labels = [c[0] for c in fake.calls]
    assert labels == ["animal t static, round 1", "animal t dynamic + F_max, round 1",
                      "animal t static, round 2"]
    assert fake.calls[1][1] == hc.DYNAMIC + ("F_max",)
    # round 2's static fit starts from the F_max of the dynamic fit
    assert fake.calls[2][2]["F_max"] == pytest.approx(T.F_max)
    assert r.rounds[-1]["max_rel_change"] == pytest.approx(0.0, abs=1e-12)
    assert r.rounds[1]["F_max_free"] and r.rounds[1]["F_max"] == pytest.approx(T.F_max)
    assert r.params.F_max == pytest.approx(T.F_max) and r.options["free_F_max"]

    # the static fit disagrees with the dynamic F_max: another stage 2, F_max held
    fake = _FakeFit(static_answers=[{**geo, "F_max": 1.08 * T.F_max},
                                       {**geo, "F_max": 1.01 * T.F_max},
                                       {**geo, "F_max": 1.01 * T.F_max}],
                    dynamic_answers=[{**dyn_true, "F_max": T.F_max}, dyn_true])
    monkeypatch.setattr(procedure, "fit", fake)
    r = _identify(_fl_stub(T) + dyn_trials, T.l_ce_opt, animal="t",
                  max_rounds=4, joint=False)
    assert [c[1] for c in fake.calls if "dynamic" in c[0]] == [hc.DYNAMIC + ("F_max",), hc.DYNAMIC]
    assert r.rounds[2]["max_rel_change"] == pytest.approx(0.01)
    assert len(fake.calls) == 5 and r.params.F_max == pytest.approx(1.01 * T.F_max)

    # one round only, or switched off: F_max is never free
    for kw in (dict(max_rounds=1), dict(max_rounds=2, free_F_max=False, joint=False)):
        fake = _FakeFit(static_answers=[{**geo, "F_max": T.F_max}] * 2,
                        dynamic_answers=[dyn_true] * 2)
        monkeypatch.setattr(procedure, "fit", fake)
        r = _identify(_fl_stub(T) + dyn_trials, T.l_ce_opt, animal="t", **kw)
        assert all(c[1] == hc.DYNAMIC for c in fake.calls if "dynamic" in c[0]), kw
        assert not r.options["free_F_max"]
        assert not any("joint" in c[0] for c in fake.calls) and r.joint is None


def test_rounds_end_with_the_joint_fit_from_the_alternation(monkeypatch, truth, dyn_trials):
    """With joint: R1 static, R1 dynamic + F_max, R2 static, then the joint fit of
    all ten parameters from R2's static and R1's dynamic values — even when R2's static
    fit disagrees with R1 (no second stage 2) — and its refinement on the grid of half the
    spacing from the first pass's optimum, whose values are reported."""
    T = truth
    geo = {n: getattr(T, n) for n in ("l_ce_opt", "l_see_slack", "eps_pee")}
    dyn_r1 = {n: 1.1 * getattr(T, n) for n in hc.DYNAMIC}
    r2 = {**geo, "l_see_slack": 1.05 * T.l_see_slack, "F_max": 1.01 * T.F_max}
    first = {**{n: 1.01 * getattr(T, n) for n in hc.DYNAMIC + hc.STATIC}}
    final = {**{n: getattr(T, n) for n in hc.DYNAMIC + hc.STATIC}}
    fake = _FakeFit(static_answers=[{**geo, "F_max": 1.08 * T.F_max}, r2],
                    dynamic_answers=[{**dyn_r1, "F_max": T.F_max}, first, final])
    monkeypatch.setattr(procedure, "fit", fake)
    r = _identify(_fl_stub(T) + dyn_trials, T.l_ce_opt, animal="t",
                  max_rounds=4, joint=True)
    fine = DEFAULT_DXI / 2
    assert [c[0] for c in fake.calls] == ["animal t static, round 1",
                                         "animal t dynamic + F_max, round 1",
                                         "animal t static, round 2", "animal t joint",
                                         f"animal t joint, grid {fine:g} h"]
    assert fake.calls[3][1] == fake.calls[4][1] == joint_problem.NAMES
    start = fake.calls[3][2]
    for n, v in {**dyn_r1, **r2}.items():
        assert start[n] == pytest.approx(v, rel=1e-12), n
    # the refinement: half the spacing, its own checkpoint key, from the first pass's optimum
    p1, p2 = fake.problems[3], fake.problems[4]
    assert p1.dxi == DEFAULT_DXI and p2.dxi == pytest.approx(fine) == 0.025
    assert p1.key != p2.key
    assert p2.base.F_max == p1.base.F_max          # the same normalisation of the residual
    # a polish from an optimum: a small fixed barrier, the start not pushed off the bounds
    assert p2.ipopt_options()["mu_strategy"] == "monotone" and p2.ipopt_options()["mu_init"] <= 1e-8
    assert p1.ipopt_options()["mu_strategy"] == "adaptive"
    for n, v in first.items():
        assert fake.calls[4][2][n] == pytest.approx(v, rel=1e-12), n
    assert r.joint is not None and r.options["joint"] and r.options["joint_dxi"] == fine
    for n, v in final.items():
        assert getattr(r.params, n) == pytest.approx(v, rel=1e-12), n
    assert r.params.l_pee_slack == pytest.approx(r.params.l_ce_opt, rel=1e-12)   # tied
    j1, j2 = r.rounds[-2:]
    assert j1["stage"] == "joint" and j1["round"] == 2 and j1["dxi"] == p1.dxi
    assert j1["max_rel_change"] == pytest.approx(1 - 1.01 / 1.05, rel=1e-9)   # l_SEE,0
    assert j2["stage"] == f"joint, grid {fine:g} h" and j2["dxi"] == pytest.approx(fine)
    assert j2["max_rel_change"] == pytest.approx(1 - 1 / 1.01, rel=1e-9)      # from pass 1
    # the reported RMSEs are the last pass's parts, in % of the fitted F_max
    scale = r2["F_max"] / T.F_max
    assert r.rmse_rel == pytest.approx(0.1 * scale) and r.static_rmse_fmax == pytest.approx(0.01 * scale)
    d = r.to_dict()
    assert d["joint"]["label"] == f"animal t joint, grid {fine:g} h"
    assert d["rmse_rel"] == pytest.approx(r.rmse_rel)

    # joint_dxi=None: the first pass only (its values are reported)
    fake = _FakeFit(static_answers=[{**geo, "F_max": 1.08 * T.F_max}, r2],
                    dynamic_answers=[{**dyn_r1, "F_max": T.F_max}, first])
    monkeypatch.setattr(procedure, "fit", fake)
    r = _identify(_fl_stub(T) + dyn_trials, T.l_ce_opt, animal="t",
                  max_rounds=4, joint=True, joint_dxi=None)
    assert fake.calls[-1][0] == "animal t joint" and "joint_dxi" not in r.options
    assert r.params.f1 == pytest.approx(first["f1"], rel=1e-12)


def test_the_joint_fits_second_pass_runs_with_the_refinement_solver(monkeypatch, truth, dyn_trials):
    """refine_solver: the joint fit's second pass runs with that solver (its first pass and
    the stages with IPOPT), recorded in the options only when the second pass is made."""
    T = truth
    geo = {n: getattr(T, n) for n in ("l_ce_opt", "l_see_slack", "eps_pee")}
    dyn_r1 = {n: 1.1 * getattr(T, n) for n in hc.DYNAMIC}
    r2 = {**geo, "F_max": 1.01 * T.F_max}
    first = {n: 1.01 * getattr(T, n) for n in hc.DYNAMIC + hc.STATIC}
    final = {n: getattr(T, n) for n in hc.DYNAMIC + hc.STATIC}

    def run(**kw):
        fake = _FakeFit(static_answers=[{**geo, "F_max": 1.08 * T.F_max}, r2],
                        dynamic_answers=[{**dyn_r1, "F_max": T.F_max}, first, final])
        monkeypatch.setattr(procedure, "fit", fake)
        r = _identify(_fl_stub(T) + dyn_trials, T.l_ce_opt, animal="t",
                      max_rounds=4, joint=True, **kw)
        return fake, r

    fake, r = run(refine_solver="trf")
    assert [p.solver for p in fake.problems] == ["ipopt"] * 4 + ["trf"]
    assert r.options["refine_solver"] == "trf"
    assert fake.problems[4].key != run()[0].problems[4].key
    fake, r = run(refine_solver="trf", joint_dxi=None)       # no second pass: nothing to solve
    assert [p.solver for p in fake.problems] == ["ipopt"] * 4 and "refine_solver" not in r.options
    assert "refine_solver" not in run()[1].options


def test_the_joint_fit_in_one_pass_on_the_refined_grid(monkeypatch, truth, dyn_trials):
    """joint_single_pass: no first pass on the default grid; one pass on the joint_dxi grid
    with the refinement solver, started from round 2's static and round 1's dynamic values,
    recorded in the options; without a refined grid the option changes nothing."""
    T = truth
    geo = {n: getattr(T, n) for n in ("l_ce_opt", "l_see_slack", "eps_pee")}
    dyn_r1 = {n: 1.1 * getattr(T, n) for n in hc.DYNAMIC}
    r2 = {**geo, "l_see_slack": 1.05 * T.l_see_slack, "F_max": 1.01 * T.F_max}
    final = {n: getattr(T, n) for n in hc.DYNAMIC + hc.STATIC}

    def run(**kw):
        fake = _FakeFit(static_answers=[{**geo, "F_max": 1.08 * T.F_max}, r2],
                        dynamic_answers=[{**dyn_r1, "F_max": T.F_max}, final])
        monkeypatch.setattr(procedure, "fit", fake)
        r = _identify(_fl_stub(T) + dyn_trials, T.l_ce_opt, animal="t",
                      max_rounds=4, joint=True, joint_single_pass=True, **kw)
        return fake, r

    fake, r = run(joint_dxi=0.0375, refine_solver="trf")
    assert [c[0] for c in fake.calls] == ["animal t static, round 1",
                                         "animal t dynamic + F_max, round 1",
                                         "animal t static, round 2",
                                         "animal t joint, grid 0.0375 h"]
    p = fake.problems[3]
    assert p.dxi == pytest.approx(0.0375) and p.solver == "trf"
    for n, v in {**dyn_r1, **r2}.items():
        assert fake.calls[3][2][n] == pytest.approx(v, rel=1e-12), n
    assert r.options["joint_single_pass"] and r.options["joint_dxi"] == 0.0375
    assert r.options["refine_solver"] == "trf"
    for n, v in final.items():
        assert getattr(r.params, n) == pytest.approx(v, rel=1e-12), n
    (j,) = [x for x in r.rounds if x["stage"].startswith("joint")]
    assert j["stage"] == "joint, grid 0.0375 h" and j["dxi"] == pytest.approx(0.0375)
    assert j["max_rel_change"] == pytest.approx(1 - 1 / 1.05, rel=1e-9)     # l_SEE,0
    # no refined grid: the default-grid pass, as without the option, and not recorded
    fake, r = run(joint_dxi=None)
    assert fake.calls[-1][0] == "animal t joint" and "joint_single_pass" not in r.options


def test_problem_grid_spacing_reaches_the_simulators(monkeypatch, truth, dyn_trials, fl_trials):
    """A problem's dxi selects simulators on that grid (not the process's default ones),
    and a bad spacing is refused naming the problem."""
    pb = joint_problem.prepare(dyn_trials[:1] + fl_trials[:1], 6.0e-3, truth, animal="test")
    fine = joint_problem.prepare(dyn_trials[:1] + fl_trials[:1], 6.0e-3, truth, animal="test",
                                 dxi=joint_problem.REFINED_DXI)
    assert fine.label == "animal test joint, grid 0.025 h" and fine.key != pb.key

    class Recorder:       # (a real Simulator on the fine grid would compile its step)
        def __init__(self, trial, method, **kw):
            self.trial, self.dxi = trial, kw["dxi"]

    monkeypatch.setattr(est_problem, "Simulator", Recorder)
    monkeypatch.setattr(est_problem, "_SIMULATORS", {})
    assert [s.dxi for s in est.Evaluator(pb).sims] == [0.05] * 2
    ev = est.Evaluator(fine)
    assert [s.dxi for s in ev.sims] == [0.025] * 2 and ev.sims[0].trial is dyn_trials[0]
    assert est.simulator(dyn_trials[0], "collocation", truth.pulse_width) is not ev.sims[0]
    with pytest.raises(ValueError, match="animal test joint.*dxi = -0.1"):
        joint_problem.prepare(dyn_trials[:1] + fl_trials[:1], 6.0e-3, truth, animal="test", dxi=-0.1)


# -- failures, checkpoints, processes -----------------------------------------------------------
def _failing_above(monkeypatch, f1_max):
    """Simulations fail whenever f1 > f1_max (a stand-in for an integrator failure)."""
    run, sens = hc.Simulator.run, hc.Simulator.sensitivities

    def guard(P, name):
        if P.f1 > f1_max:
            raise SimulationError(f"trial {name!r}: injected failure (f1 = {P.f1:.4g} 1/s)")

    def run2(self, P):
        guard(P, self.trial.name)
        return run(self, P)

    def sens2(self, P, names=hc.DYNAMIC):
        guard(P, self.trial.name)
        return sens(self, P, names)

    monkeypatch.setattr(hc.Simulator, "run", run2)
    monkeypatch.setattr(hc.Simulator, "sensitivities", sens2)


def test_the_stall_test_stops_on_a_flat_cost_only():
    seen = []
    it = callbacks._Iteration("stall_test", 2, lambda k, f: seen.append(k), stall=(3, 1e-4, 1e-9))
    steady = [1.0, 0.5, 0.25, 0.125, 0.0625]          # halving: never stalled
    assert [it.eval([None, f])[0] for f in steady] == [0] * 5 and not it.stalled
    flat = [0.0625 * (1 - 1e-5 * k) for k in (1, 2, 3)]   # three iterations gaining 3e-5
    assert [it.eval([None, f])[0] for f in flat] == [0, 0, 1] and it.stalled
    assert seen == list(range(8))
    # a tiny cost that still halves is progress in relative terms, but not above ATOL
    small = [1e-8 / 2 ** k for k in range(6)]
    it_r = callbacks._Iteration("stall_rel", 2, lambda k, f: None, stall=(3, 1e-4, 0.0))
    assert [it_r.eval([None, f])[0] for f in small] == [0] * 6
    it_a = callbacks._Iteration("stall_abs", 2, lambda k, f: None, stall=(3, 1e-4, 1e-8))
    assert [it_a.eval([None, f])[0] for f in small] == [0, 0, 0, 1, 1, 1]
    # no progress, but the last iterate is worse than the one before the window: go on
    it_up = callbacks._Iteration("stall_up", 2, lambda k, f: None, stall=(3, 1e-4, 0.0))
    assert [it_up.eval([None, f])[0] for f in (1.0, 1.0, 1.0, 1.5, 1.0)] == [0, 0, 0, 0, 1]
    # without the test, a flat cost never stops
    it2 = callbacks._Iteration("stall_off", 2, lambda k, f: None, stall=None)
    assert all(it2.eval([None, 1.0])[0] == 0 for _ in range(10))


def test_the_gauss_newton_step_in_standard_errors_of_a_linear_model():
    """solvers.gn_step_se on y = θ x + noise (one parameter): at θ = θ̂ + k·se(θ̂), with
    the textbook θ̂ = x·y / x·x and se = σ̂ / ‖x‖, σ̂² = ‖y − θ̂ x‖² / (m − 1), the step is
    k standard errors (k / √(1 + k²/(m − 1)): σ is estimated from the residual at θ, which
    the offset enlarges); a bound the step would cross holds the parameter (step 0)."""
    from huxley_casadi.estimation.solvers import gn_step_se
    rng = np.random.default_rng(5)
    m = 400
    x = rng.uniform(0.5, 2.0, m)
    y = 3.0 * x + rng.normal(0.0, 0.1, m)
    th = x @ y / (x @ x)
    se = math.sqrt(float(np.sum((y - th * x) ** 2)) / (m - 1)) / np.linalg.norm(x)
    space = est.ParameterSpace(("f1",), (0.1,), (10.0,), ("lin",), (1.0,))
    for k in (0.05, 0.1, 2.0):
        z = np.array([th + k * se])
        e = est.Evaluation(z=z, ok=True, r=x * z[0] - y, J=x[:, None])
        assert gn_step_se(e, z, space) == pytest.approx(k / math.sqrt(1 + k * k / (m - 1)),
                                                        rel=1e-9), k
        assert math.isnan(gn_step_se(e, z + 1e-9, space))        # not the iterate's
    # at the upper bound the step down is allowed, at the lower one the step down is held
    space_hi = est.ParameterSpace(("f1",), (0.1,), (th + 2 * se,), ("lin",), (1.0,))
    z = np.array([th + 2 * se])
    e = est.Evaluation(z=z, ok=True, r=x * z[0] - y, J=x[:, None])
    assert gn_step_se(e, z, space_hi) == pytest.approx(2.0 / math.sqrt(1 + 4 / (m - 1)), rel=1e-9)
    space_lo = est.ParameterSpace(("f1",), (th + 2 * se,), (10.0,), ("lin",), (1.0,))
    assert gn_step_se(e, z, space_lo) == 0.0


def test_a_start_at_its_optimum_stops_by_the_gauss_newton_step(monkeypatch, truth, dyn_trials):
    """On noisy data (0.3 % F_max) IPOPT's tol is not met and the stall test alone stops a
    start only after STALL_WINDOW iterations without progress; the Gauss–Newton test
    stops it earlier, as converged, within 0.25 standard errors (the metric of the
    estimate's covariance, σ²(JᵀJ)⁻¹, at the stall test's end point) of where the stall
    test ends: Gauss–Newton converges linearly here, so the distance left is the last step
    (≤ 0.1 standard errors) over 1 − its contraction (measured: 0.16 standard errors)."""
    noisy = _measured(truth, dyn_trials, noise=NOISE, seed=11)
    pb = dynamic_problem.prepare(noisy, truth, animal="test")
    z0 = pb.space.to_z({n: getattr(truth, n) for n in hc.DYNAMIC}) + np.log(
        [1.2, 0.8, 1.25, 0.85, 1.15, 1.2])
    a = est.solve_start(pb, z0)
    assert a.status == options.CONVERGED_GN and a.success and not a.flagged
    assert "standard errors" in a.message
    monkeypatch.setattr(options, "GN_STEP_SE", 0.0)                # the stall test alone
    monkeypatch.setattr("huxley_casadi.estimation.solvers.GN_STEP_SE", 0.0)
    b = est.solve_start(pb, z0)
    assert b.status == "Stalled_Cost" and b.iterations > a.iterations
    zb = pb.space.to_z(b.values)
    e = est.Evaluator(pb)(zb)
    d = e.J @ (pb.space.to_z(a.values) - zb)
    sigma = np.linalg.norm(e.r) / math.sqrt(e.r.size - zb.size)
    assert np.linalg.norm(d) / sigma < 0.25
    assert a.cost == pytest.approx(b.cost, rel=1e-4)


def test_a_stalled_start_is_accepted_flagged_and_says_why(monkeypatch, dyn_problem, near_truth_fit):
    monkeypatch.setattr(options, "STALL_RTOL", 2.0)       # any cost "stalls": stop after the window
    monkeypatch.setattr(options, "STALL_WINDOW", 2)
    z0 = near_truth_fit[1] + np.log([1.2, 0.8, 1.25, 0.85, 1.15, 1.2])
    r = est.solve_start(dyn_problem, z0)
    assert r.status == "Stalled_Cost" and r.accepted and r.flagged and not r.success
    assert r.iterations == 2 and "over the last 2 iterations" in r.message
    assert np.isfinite(r.cost)


def test_trf_polish_recovers_the_truth_and_reports_its_status(dyn_problem, near_truth_fit, truth):
    """The least-squares polish (solver "trf"): from 5 % off the truth on noise-free data
    it reaches the optimum IPOPT found (the truth), with a converged status, its own
    checkpoint key, and the cost history of its Jacobian evaluations."""
    ipopt, z_true = near_truth_fit
    pb = dataclasses.replace(dyn_problem, solver="trf")
    assert pb.key != dyn_problem.key
    z0 = z_true + np.log([1.05, 0.95, 1.05, 0.95, 1.05, 1.05])
    r = est.solve_start(pb, z0)
    assert r.status in est.SUCCESS and r.success and not r.flagged, (r.status, r.message)
    assert r.rmse < 1e-4
    for n in hc.DYNAMIC:
        assert r.values[n] == pytest.approx(getattr(truth, n), rel=1e-3), n
        assert r.values[n] == pytest.approx(ipopt.values[n], rel=1e-3), n
    assert r.iterations == len(r.history) == r.n_eval >= 2
    assert r.history[-1] < 1e-3 * r.history[0]
    with pytest.raises(ValueError, match="animal test dynamic.*solver 'newton'"):
        dataclasses.replace(dyn_problem, solver="newton")


def test_a_trf_start_that_cannot_be_simulated_fails_without_raising(monkeypatch, dyn_problem,
                                                                    near_truth_fit):
    _failing_above(monkeypatch, 1000.0)
    z0 = near_truth_fit[1].copy()
    z0[0] = np.log(3000.0)                     # every simulation fails here
    r = est.solve_start(dataclasses.replace(dyn_problem, solver="trf"), z0)
    assert r.failed and not r.accepted and r.status == "Error_In_Evaluation"
    assert "injected failure" in r.message and math.isnan(r.cost)


def test_a_failed_start_is_reported_and_does_not_spoil_the_result(monkeypatch, truth, dyn_problem,
                                                                  near_truth_fit):
    _failing_above(monkeypatch, 1000.0)
    z_true = near_truth_fit[1]
    z_ok = z_true + np.log([1.05, 0.95, 1.05, 0.95, 1.05, 1.05])
    z_bad = z_ok.copy()
    z_bad[0] = np.log(3000.0)                  # starts where every simulation fails
    res = est.fit(dyn_problem, np.array([z_bad, z_ok]))
    bad, good = res.starts
    assert bad.failed and not bad.accepted and bad.status != "Solve_Succeeded"
    assert "injected failure" in bad.message
    assert good.success and res.best_index == 1 and res.n_failed == 1
    assert res.values["f1"] == pytest.approx(truth.f1, rel=1e-3)
    with pytest.raises(SolverFailure, match="no start converged"):
        est.best_start([bad])


def test_resume_from_checkpoint_after_ctrl_c(tmp_path, monkeypatch, dyn_problem, near_truth_fit):
    z_true = near_truth_fit[1]
    dyn_problem = est.LeastSquaresProblem(**{**dyn_problem.__dict__, "ipopt": {"max_iter": 3}})
    starts = np.array([z_true + 0.05, z_true - 0.05, z_true + np.r_[0.05, -0.05, 0, 0, 0, 0]])
    path = tmp_path / "ckpt.json"
    real = est.solve_start
    calls = []

    def interrupted_at_2(problem, z0, index=0, n_starts=1, **kw):
        if index == 2:
            raise KeyboardInterrupt
        calls.append(index)
        return real(problem, z0, index, n_starts, **kw)

    monkeypatch.setattr(multistart, "solve_start", interrupted_at_2)
    with pytest.raises(KeyboardInterrupt):
        est.run_starts(dyn_problem, starts, checkpoint=est.Checkpoint(path))
    saved = json.loads(path.read_text())["problems"][dyn_problem.key]["starts"]
    assert sorted(saved) == ["0", "1"] and calls == [0, 1]
    # rerun: only start 3 is solved, the others come from the checkpoint unchanged
    calls.clear()
    monkeypatch.setattr(multistart, "solve_start", lambda *a, **k: (calls.append(a[2]), real(*a, **k))[1])
    res = est.run_starts(dyn_problem, starts, checkpoint=est.Checkpoint(path))
    assert calls == [2]
    assert [r.index for r in res] == [0, 1, 2]
    assert res[0].values == pytest.approx(est.StartResult.from_dict(saved["0"]).values)
    # a different problem (other data) does not pick up these starts
    other = dynamic_problem.prepare(dyn_problem.trials[:2], dyn_problem.base, animal="test")
    assert est.Checkpoint(path).finished(other, starts) == {}


@pytest.mark.parametrize("solver", ["ipopt", "trf"])
def test_the_fit_summary_reuses_the_best_starts_last_jacobian(tmp_path, monkeypatch, dyn_problem,
                                                            near_truth_fit, solver):
    """The summary's Jacobian (identifiability) is the best start's own last evaluation at
    its end point: no sensitivity pass after the starts, and the Fisher information of a
    fresh evaluation there. A start taken from a checkpoint has none: the summary then
    evaluates, to the same result."""
    z_true = near_truth_fit[1]
    pb = dataclasses.replace(dyn_problem, solver=solver)
    z0 = z_true + np.log([1.05, 0.95, 1.05, 0.95, 1.05, 1.05])
    phase, calls = ["starts"], []
    real_evaluate, real_run_starts = est.Evaluator._evaluate, est.run_starts

    def evaluate(self, z, jacobian=True):
        calls.append((phase[0], jacobian))
        return real_evaluate(self, z, jacobian)

    def run_starts(*a, **k):
        out = real_run_starts(*a, **k)
        phase[0] = "summary"
        return out

    monkeypatch.setattr(est.Evaluator, "_evaluate", evaluate)
    monkeypatch.setattr(fitting, "run_starts", run_starts)
    ckpt = tmp_path / "ckpt.json"
    res = est.fit(pb, z0[None, :], checkpoint=est.Checkpoint(ckpt))
    assert ("starts", True) in calls and ("summary", True) not in calls
    assert res.starts[0].final is None                  # not kept with the result
    assert "final" not in json.loads(ckpt.read_text())["problems"][pb.key]["starts"]["0"]
    # the same start from the checkpoint: the summary evaluates, and agrees
    phase[0], calls[:] = "starts", []
    again = est.fit(pb, z0[None, :], checkpoint=est.Checkpoint(ckpt))
    assert calls == [("summary", True)]
    a, b = res.identifiability, again.identifiability
    assert np.all(np.isfinite(a.fim)) and a.n_obs == b.n_obs
    np.testing.assert_allclose(a.fim, b.fim, rtol=1e-6)
    np.testing.assert_allclose(a.se, b.se, rtol=1e-6)
    assert res.rmse == pytest.approx(again.rmse, rel=1e-9)


def test_starts_in_spawned_processes_match_serial(dyn_problem, near_truth_fit):
    z_true = near_truth_fit[1]
    starts = np.array([z_true + 0.1, z_true - 0.1])
    pb = est.LeastSquaresProblem(**{**dyn_problem.__dict__, "ipopt": {"max_iter": 2}})
    par = est.run_starts(pb, starts, workers=2)
    ser = []
    for i, z in enumerate(starts):      # fresh simulators, as in a new worker process
        est.clear_simulators()
        ser.append(est.solve_start(pb, z, i, 2))
    for a, b in zip(par, ser):
        assert a.status == b.status and a.iterations == b.iterations
        assert a.cost == pytest.approx(b.cost, rel=1e-10)


def test_starts_on_a_dask_local_cluster(dyn_problem, near_truth_fit):
    distributed = pytest.importorskip("dask.distributed")
    z_true = near_truth_fit[1]
    pb = est.LeastSquaresProblem(**{**dyn_problem.__dict__, "ipopt": {"max_iter": 2}})
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        res = est.run_starts(pb, (z_true + 0.1)[None, :], scheduler=cluster.scheduler_address)
    est.clear_simulators()
    ser = est.solve_start(pb, z_true + 0.1, 0, 1)
    assert res[0].iterations == ser.iterations and res[0].cost == pytest.approx(ser.cost, rel=1e-10)


# -- identifiability on a linear model ------------------------------------------------------------
def test_identifiability_of_a_linear_model_and_its_weak_direction():
    rng = np.random.default_rng(5)
    m = 400
    x = np.linspace(0, 1, m)
    A = np.column_stack([np.ones(m), x, x + 1e-3 * np.sin(40 * x)])   # columns 2, 3 nearly equal
    sigma = 0.01
    r = rng.normal(0.0, sigma, m)
    idn = est.identifiability(A, r, ["a", "b", "c"])
    s2 = r @ r / (m - 3)
    cov = s2 * np.linalg.inv(A.T @ A)
    assert np.allclose(idn.cov, cov, rtol=1e-6)
    assert np.allclose(idn.se, np.sqrt(np.diag(cov)), rtol=1e-6)
    assert idn.corr[1, 2] < -0.99
    weak = idn.weak_directions(se_threshold=0.5)
    assert len(weak) == 1
    v = weak[0]["vector"]
    assert abs(v["b"]) > 0.6 and abs(v["c"]) > 0.6 and np.sign(v["b"]) != np.sign(v["c"])
    assert "b" in weak[0]["combination"] and "c" in weak[0]["combination"]
    # weighted rows: with row_scale the noise σ is recovered in force units
    s = np.linspace(1, 3, m)
    idn_w = est.identifiability(A * s[:, None], r * s, ["a", "b", "c"], row_scale=s)
    assert idn_w.sigma == pytest.approx(np.sqrt(s2), rel=1e-12)


# -- the scripts ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_recording(tmp_path_factory, truth):
    """Two virtual animals with 3 force–length and 2 dynamic trials each, noisy."""
    from huxley_casadi.io import Animal, write_animals

    path = tmp_path_factory.mktemp("rec") / "tiny.h5"
    animals = []
    for k in (1, 2):
        P = hc.Parameters.virtual_animal(k)
        fl = [isometric_trial(P, offset=d, rate=100.0, train=0.3, rest=0.1, after=0.02,
                              name=f"fl_{d * 1e3:+.2f}mm") for d in (0.0, 0.5e-3, 0.75e-3)]
        dyn = [sinusoid_trial(P, amplitude=0.25e-3, frequency=4.0, n_pulses=4, phase=ph, cycles=1)
               for ph in ("con", "ecc")]
        trials = (_measured(P, fl, NOISE, seed=k, kind="force_length")
                  + _measured(P, dyn, NOISE, seed=10 + k, kind="sinusoid"))
        animals.append(Animal(id=k, mass=P.mass, fibre_length_rest=P.l_ce_opt, trials=trials))
    write_animals(path, animals)
    return path


def test_identify_animal_script_writes_results(tmp_path, tiny_recording):
    out = tmp_path / "res"
    cmd = [sys.executable, str(ROOT / "scripts" / "identify_animal.py"), "--data",
           str(tiny_recording), "--animal", "1", "--starts", "2", "--static-starts", "1",
           "--max-rounds", "1", "--workers", "1", "--out", str(out)]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert p.returncode == 0, p.stderr
    d = json.loads((out / "animal_1.json").read_text())
    for key in ("animal", "static", "dynamic", "rmse_rel", "starts", "fim", "provenance"):
        assert key in d
    assert set(d["static"]) == set(hc.STATIC) and set(d["dynamic"]) == set(hc.DYNAMIC)
    assert len(d["starts"]) == 2 and all("status" in s and "cost" in s for s in d["starts"])
    assert d["provenance"]["casadi_version"] and d["provenance"]["seeds"]["dynamic"] == 1
    assert "[animal 1 dynamic, round 1] start 2 of 2" in p.stderr       # progress
    for suffix in ("_static.csv", "_dynamic.csv", "_starts.csv", ".checkpoint.json"):
        assert (out / f"animal_1{suffix}").exists()
    # rerunning resumes: every start comes from the checkpoint
    p2 = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert p2.returncode == 0 and "resuming" in p2.stderr and "iteration" not in p2.stderr


def test_identify_reports_a_missing_animal(tmp_path, tiny_recording):
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "identify_animal.py"), "--data",
                        str(tiny_recording), "--animal", "7", "--out", str(tmp_path)],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 1 and "no animal '7'" in p.stderr


def test_crossvalidate_script(tmp_path, tiny_recording):
    """Truth parameters as the 'fits': each animal's own dynamics predict its data best."""
    for k in (1, 2):
        P = hc.Parameters.virtual_animal(k)
        records.write_json(tmp_path / f"animal_{k}.json", {"animal": k, "parameters": P.to_dict()})
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "crossvalidate.py"), "--data",
                        str(tiny_recording), "--results", str(tmp_path), "--workers", "1"],
                       capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert p.returncode == 0, p.stderr
    d = json.loads((tmp_path / "crossval.json").read_text())
    m = np.array(d["matrix"])
    assert m.shape == (2, 2)
    assert m[0, 0] < m[0, 1] and m[1, 1] < m[1, 0]
    assert 0.2 < m[0, 0] < 0.45                        # the noise floor: 0.3 % F_max
    assert (tmp_path / "crossval.csv").exists() and (tmp_path / "crossval.png").stat().st_size > 0
