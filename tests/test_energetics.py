"""Energetics (docs/model.md §7): cycle features, the linear metabolic model and the c1–c3 fit.

Features come from real simulations of virtual animal 1's metabolic protocol
(docs/experiment.md §4), one cycle each; the fits are then checked for exact recovery,
the bound c ≥ 0, blebbistatin handling, bad input and the coverage of their standard
errors.
"""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

import huxley_casadi as hc
from huxley_casadi import energetics as en
from huxley_casadi.errors import UserError
from huxley_casadi.simulation import SimulationResult
from huxley_casadi.simulation.base import CUMULATIVE
from huxley_casadi.problems import energetics as pe

P = hc.Parameters.virtual_animal(1)
FS = 2000.0                      # the recordings' sampling rate [Hz]
SIM_OPTIONS: dict = {}
#: truth costs: the article's animal 1 (Table 5) with c1, c2 scaled by 6, which puts the
#: concentric 0.25 mm, 2 Hz condition near the measured 20 W/kg (docs/experiment.md)
TRUTH = {"c1": 0.16 * 6, "c2": 0.031 * 6, "c3": 159.0}
CONDITIONS = [(0.25e-3, 2.0), (0.50e-3, 2.0), (0.25e-3, 3.0)]


def metabolic_trial(amplitude, frequency, phase, bleb=False, name=None, force=None,
                    power=None, r_F=None):
    """One movement cycle of a metabolic trial: l = l_opt + A cos(2π f t), 5 pulses at
    100 Hz from the length maximum (concentric) or minimum (eccentric)."""
    T = 1.0 / frequency
    t = np.linspace(0.0, T, int(round(T * FS)) + 1)
    l = P.l_mtc_opt + amplitude * np.cos(2 * np.pi * frequency * t)
    start = 0.0 if phase == "con" else T / 2
    meta = {"frequency": frequency, "amplitude": amplitude, "phase": phase}
    if power is not None:
        meta[pe.POWER_KEY] = power
    if r_F is not None:
        meta[pe.R_F_KEY] = r_F
    name = name or f"{'bleb_' if bleb else ''}{phase}_{amplitude * 1e3:.2f}mm_{frequency:g}Hz"
    return hc.Trial(t=t, l_mtc=l, pulse_times=start + np.arange(5) / 100.0, force=force,
                    name=name, kind="metabolic", meta=meta, blebbistatin=bleb)


@pytest.fixture(scope="module")
def lab():
    """Trials, simulations and features of the protocol (one cycle each, ~3 s)."""
    trials = [metabolic_trial(A, f, ph) for A, f in CONDITIONS for ph in ("con", "ecc")]
    trials += [metabolic_trial(0.25e-3, 2.0, ph, bleb=True) for ph in ("con", "ecc")]
    results, feats = {}, []
    for tr in trials:
        res, cut = en.simulate_first_cycle(P, tr, **SIM_OPTIONS)
        results[tr.name] = (res, cut)
        feats.append(en.cycle_features(res, cut, mass=P.mass))
    # the repeated concentric 0.25 mm, 2 Hz trial: same inputs, so the same features
    feats.insert(1, dataclasses.replace(feats[0], trial="con_0.25mm_2Hz_repeat"))
    by_name = {f.trial: f for f in feats}
    bleb = np.array([f.blebbistatin for f in feats])
    rng = np.random.default_rng(5)
    r_F = np.where(bleb, np.nan, rng.uniform(0.6, 0.8, len(feats)))
    return dict(trials=trials, results=results, features=feats, by_name=by_name, bleb=bleb,
                r_F=r_F)


# -- features ------------------------------------------------------------------------------
def _fake_result(trial, **signals):
    n = trial.t.size
    z = np.zeros(n)
    # (the integrator's cumulative integrals stay None: a result built by hand has none,
    # and its features come from the sampled signals)
    fields = {f.name: z for f in dataclasses.fields(SimulationResult)
              if f.name not in ("trial", "method", "n_states", "wall_time", "stats")
              and f.name not in CUMULATIVE}
    fields.update(t=trial.t.copy(), **signals)
    return SimulationResult(trial=trial.name, method="analytic", n_states=0, wall_time=0.0,
                            **fields)


def test_cycle_features_analytic():
    """Averages and work of analytic signals over 1.5 cycles, cut at one period.

    With N samples per period the trapezoidal sums of trigonometric signals are known in
    closed form: means are exact, and −Σ ½(F_k + F_k+1)(l_k+1 − l_k) for
    l = L + A cos ωt, F = F0 + F1 sin ωt equals (N/2) A F1 sin(2π/N).
    """
    f, N = 2.0, 1000
    T = 1 / f
    t = np.arange(int(1.5 * N) + 1) * T / N
    w = 2 * np.pi * f
    A, L, F0, F1 = 0.3e-3, 8e-3, 5e-3, 4e-3
    trial = hc.Trial(t=t, l_mtc=L + A * np.cos(w * t), name="analytic", meta={"frequency": f})
    res = _fake_result(trial, force=F0 + F1 * np.sin(w * t), j1=3 + np.sin(w * t),
                       j2=2 * np.cos(w * t) ** 2, gamma=0.1 + 0.05 * np.cos(w * t))
    feat = en.cycle_features(res, trial, mass=2e-6)
    assert feat.period == pytest.approx(T, rel=1e-15)
    assert feat.j1 == pytest.approx(3.0, rel=1e-13)
    assert feat.j2 == pytest.approx(1.0, rel=1e-13)
    assert feat.gamma == pytest.approx(0.1, rel=1e-13)
    work = N / 2 * A * F1 * np.sin(2 * np.pi / N)
    assert feat.work == pytest.approx(work, rel=1e-12)
    assert feat.work > 0            # F leads shortening: work done by the muscle
    assert feat.mech_power == pytest.approx(work / T, rel=1e-14)
    assert feat.work_per_kg == pytest.approx(work / 2e-6, rel=1e-14)
    # force in phase with lengthening: negative work, same magnitude
    res2 = _fake_result(trial, force=F0 - F1 * np.sin(w * t), j1=0 * t, j2=0 * t, gamma=0 * t)
    assert en.cycle_features(res2, trial).work == pytest.approx(-work, rel=1e-12)
    assert math.isnan(en.cycle_features(res2, trial).work_per_kg)   # no mass given


def test_cycle_features_take_the_integrals():
    """With the integrator's cumulative integrals in the result, J̄1, J̄2, γ̄ are their
    differences over the cycle divided by T — not the trapezoidal means of the sampled
    rates, which here (rates sampled at the wrong values on purpose) are far off. 3 Hz at
    2 kHz: the cycle ends between samples, where the cumulative integral is interpolated
    linearly: off by at most Δt² max |d rate/dt| / 8 (≈ 6e-7 here, 2e-6 of the means)."""
    f = 3.0
    t = np.arange(1400) / FS
    w = 2 * np.pi * f
    trial = hc.Trial(t=t, l_mtc=8e-3 + 0.25e-3 * np.cos(w * t), name="3Hz", meta={"frequency": f})
    cum = dict(int_j1=3 * t + np.sin(w * t) / w, int_j2=t + np.sin(2 * w * t) / (2 * w),
               int_gamma=0.1 * t + 0.05 * np.sin(w * t) / w)
    res = _fake_result(trial, force=0 * t, j1=0 * t + 99, j2=0 * t - 7, gamma=0 * t + 5, **cum)
    feat = en.cycle_features(res, trial)
    # over [0, 1/3 s] the sine terms integrate to 0, up to the interpolation at t1
    assert feat.j1 == pytest.approx(3.0, rel=1e-6)
    assert feat.j2 == pytest.approx(1.0, rel=1e-5)
    assert feat.gamma == pytest.approx(0.1, rel=1e-5)


def test_cycle_features_period_between_samples():
    """3 Hz at 2 kHz: the period ends between samples; the end value is interpolated.

    The composite trapezoidal error of a periodic signal cancels except on the short last
    interval, O(Δt³ y'')/T ≈ 1e-9 here, so the means are right to 1e-8.
    """
    f = 3.0
    t = np.arange(1400) / FS
    w = 2 * np.pi * f
    trial = hc.Trial(t=t, l_mtc=8e-3 + 0.25e-3 * np.cos(w * t), name="3Hz", meta={"frequency": f})
    res = _fake_result(trial, force=1e-3 + 1e-3 * np.sin(w * t), j1=3 + np.sin(w * t),
                       j2=2 * np.cos(w * t) ** 2, gamma=0.1 + 0.05 * np.cos(w * t))
    feat = en.cycle_features(res, trial)
    assert feat.j1 == pytest.approx(3.0, rel=1e-8)
    assert feat.j2 == pytest.approx(1.0, rel=1e-8)
    # the trapezoidal work of a sinusoidal loop is low by (ωΔt)²/6 = 1.5e-5 (see above)
    assert feat.work == pytest.approx(np.pi * 0.25e-3 * 1e-3, rel=2e-5)


def test_first_cycle_cut():
    tr = metabolic_trial(0.25e-3, 3.0, "con")
    two = hc.Trial(t=np.concatenate([tr.t, tr.t[1:] + tr.t[-1]]),
                   l_mtc=np.concatenate([tr.l_mtc, tr.l_mtc[1:]]),
                   pulse_times=np.concatenate([tr.pulse_times, tr.pulse_times + tr.t[-1]]),
                   force=np.linspace(0, 1e-3, 2 * tr.t.size - 1), name="two", kind="metabolic",
                   meta={"frequency": 3.0})
    cut = en.first_cycle(two)
    assert cut.t[-1] == pytest.approx(1 / 3, abs=1e-15)
    assert cut.t[0] == 0.0 and cut.name == "two" and cut.kind == "metabolic"
    np.testing.assert_array_equal(cut.pulse_times, tr.pulse_times)   # next cycle's dropped
    # the period ends between samples at 2 kHz: a sample is added there
    assert cut.t.size == int(FS / 3) + 2
    assert cut.force[-1] == pytest.approx(np.interp(1 / 3, two.t, two.force), rel=1e-12)
    assert cut.l_mtc[-1] == pytest.approx(P.l_mtc_opt + 0.25e-3, rel=1e-9)
    # an explicit period wins over meta['frequency']
    assert en.first_cycle(two, 0.2).t[-1] == pytest.approx(0.2, abs=1e-15)
    # errors name the trial
    no_f = hc.Trial(t=tr.t, l_mtc=tr.l_mtc, name="nofreq", kind="metabolic")
    with pytest.raises(UserError, match="nofreq.*frequency"):
        en.first_cycle(no_f)
    with pytest.raises(UserError, match="'two'.*shorter than one"):
        en.first_cycle(two, 1.0)
    with pytest.raises(UserError, match="'two'.*period"):
        en.first_cycle(two, -0.5)


def _held_trial(hold, f=3.0, pulses_before=()):
    """A recorded metabolic trial: the length held for ``hold`` s, then two cycles, with
    meta 'movement_start' (the layout of huxley_casadi.protocol); samples at k / FS."""
    T = 1 / f
    t = np.arange(int(round((hold + 2 * T) * FS)) + 1) / FS
    tm = np.maximum(t - hold, 0.0)
    l = P.l_mtc_opt + 0.25e-3 * np.cos(2 * np.pi * f * tm)
    pulses = np.concatenate([list(pulses_before)]
                            + [hold + c * T + np.arange(5) / 100 for c in (0, 1)])
    return hc.Trial(t=t, l_mtc=l, pulse_times=pulses, name=f"held_{hold:g}s", kind="metabolic",
                    meta={"frequency": f, "movement_start": hold})


def test_first_cycle_after_hold():
    """The cycle starts at meta 'movement_start'; the hold before it is dropped."""
    f, hold = 3.0, 0.1
    T = 1 / f
    tr = _held_trial(hold, f)
    assert en.cycle_window(tr) == (hold, hold + T)
    cut = en.first_cycle(tr)
    assert cut.t[0] == pytest.approx(hold, abs=1e-15)
    assert cut.t[-1] == pytest.approx(hold + T, abs=1e-15)
    np.testing.assert_array_equal(cut.pulse_times, tr.pulse_times[:5])
    assert cut.meta["movement_start"] == hold
    # with a pulse in the hold the state at the movement start is not rest: keep the hold
    early = _held_trial(hold, f, pulses_before=[0.02])
    assert en.first_cycle(early).t[0] == 0.0
    late = hc.Trial(t=tr.t, l_mtc=tr.l_mtc, name="late", kind="metabolic",
                    meta={"frequency": f, "movement_start": 0.5})
    with pytest.raises(UserError, match="'late'.*shorter than one movement cycle"):
        en.first_cycle(late)
    outside = hc.Trial(t=tr.t, l_mtc=tr.l_mtc, name="outside", kind="metabolic",
                       meta={"frequency": f, "movement_start": -1.0})
    with pytest.raises(UserError, match="'outside'.*movement start"):
        en.cycle_window(outside)


def test_hold_does_not_change_features():
    """The bundle is at rest during the hold, so the features of the held trial are those
    of the same cycle recorded without a hold (same samples, shifted)."""
    held = en.first_cycle_features(P, _held_trial(0.1), **SIM_OPTIONS)
    ref = en.first_cycle_features(P, _held_trial(0.0), **SIM_OPTIONS)
    for k in ("j1", "j2", "gamma", "work"):
        assert getattr(held, k) == pytest.approx(getattr(ref, k), rel=1e-8), k


def test_simulated_features_consistent(lab):
    feats, results = lab["by_name"], lab["results"]
    for name, f in feats.items():
        assert f.gamma > 100 * P.gamma_rest, name
        assert f.mech_power == pytest.approx(f.work / f.period, rel=1e-14)
        if f.blebbistatin:
            continue
        assert f.j1 > 0 and f.j2 > 0, name
        if name.startswith("con"):
            assert f.work > 0, name
            # shortening: most bridges detach at small bond lengths (J1); lengthening
            # drags them past x_split (J2)
            assert f.j1 > f.j2, name
        else:
            assert f.work < 0, name
            assert f.j2 > f.j1, name
    # activation does not depend on the cross-bridges or the movement: γ̄ is set by the
    # pulse train and its place in the cycle
    con, ecc = feats["con_0.25mm_2Hz"], feats["ecc_0.25mm_2Hz"]
    assert feats["bleb_con_0.25mm_2Hz"].gamma == pytest.approx(con.gamma, rel=1e-12)
    assert feats["bleb_ecc_0.25mm_2Hz"].gamma == pytest.approx(ecc.gamma, rel=1e-12)
    assert feats["con_0.50mm_2Hz"].gamma == pytest.approx(con.gamma, rel=1e-12)
    # larger amplitude at the same frequency: more work
    assert feats["con_0.50mm_2Hz"].work > con.work
    assert feats["ecc_0.50mm_2Hz"].work < ecc.work
    # one call does the same as simulate + cycle_features
    tr = lab["trials"][4]
    again = en.first_cycle_features(P, tr, **SIM_OPTIONS)
    ref = feats[tr.name]
    for k in ("period", "j1", "j2", "gamma", "work", "mech_power"):
        assert getattr(again, k) == pytest.approx(getattr(ref, k), rel=1e-12), k
    assert again.mass == P.mass


def test_blebbistatin_features(lab):
    """After blebbistatin: no cross-bridge force, no fluxes; the force is passive only."""
    for name in ("bleb_con_0.25mm_2Hz", "bleb_ecc_0.25mm_2Hz"):
        res, cut = lab["results"][name]
        f = lab["by_name"][name]
        assert f.j1 == 0.0 and f.j2 == 0.0
        assert np.max(np.abs(res.j1)) == 0.0 and np.max(np.abs(res.j2)) == 0.0
        assert np.max(np.abs(res.f_ce)) < 1e-12 * P.F_max
        # F_SEE = F_PEE + F_reg: the regularising spring is below 1e-5 F_max (docs/model.md §6)
        assert np.max(np.abs(res.force - res.f_pee)) < 1e-5 * P.F_max
        # purely elastic: the loop encloses (next to) nothing
        assert abs(f.work) < 1e-3 * lab["by_name"]["con_0.25mm_2Hz"].work
    # the stimulated trial with the same inputs does develop active force
    res, _ = lab["results"]["con_0.25mm_2Hz"]
    assert np.max(res.f_ce) > 0.3 * P.F_max


# -- the linear model and the fit ---------------------------------------------------------------
def test_predict_power_formula(lab):
    feats, r_F, bleb = lab["features"], lab["r_F"], lab["bleb"]
    p = en.predict_power(TRUTH, feats, r_F)
    for pi, f, r in zip(p, feats, r_F):
        expect = TRUTH["c3"] * f.gamma
        if not f.blebbistatin:
            expect += r * (TRUTH["c1"] * f.j1 + TRUTH["c2"] * f.j2)
        assert pi == pytest.approx(expect, rel=1e-14)
    # a Parameters and a tuple give the same
    np.testing.assert_allclose(en.predict_power(P.replace(**TRUTH), feats, r_F), p, rtol=1e-15)
    # array features: the bleb flags zero the cross-bridge term whatever J̄ says
    arr = np.array([[5.0, 2.0, 0.1], [5.0, 2.0, 0.1]])
    np.testing.assert_allclose(en.predict_power((1, 1, 100), arr, [0.5, np.nan], [False, True]),
                               [13.5, 10.0], rtol=1e-15)
    # concentric 0.25 mm, 2 Hz near the measured 20 W/kg, every condition within 5–40
    assert 15 < lab_powers(lab)[0] < 25
    assert np.all((lab_powers(lab) > 5) & (lab_powers(lab) < 40))


def lab_powers(lab, c=TRUTH):
    return en.predict_power(c, lab["features"], lab["r_F"])


@pytest.mark.parametrize("method", en.METHODS)
def test_exact_recovery(lab, method):
    feats, r_F = lab["features"], lab["r_F"]
    meas = lab_powers(lab)
    fit = en.fit_energetics(feats, meas, r_F, method=method, animal=1)
    for k in en.COSTS:
        assert fit.c[k] == pytest.approx(TRUTH[k], rel=1e-9), k
        assert fit.c_unconstrained[k] == pytest.approx(TRUTH[k], rel=1e-9), k
        assert not fit.at_bound[k]
        assert fit.se[k] < 1e-8 * TRUTH[k]          # noise-free: residual variance ~ 0
    np.testing.assert_allclose(fit.predicted, meas, rtol=1e-10)
    assert fit.rmse_pct < 1e-8 and fit.rmse_w_per_kg < 1e-9
    assert fit.rmse_bleb_pct < 1e-8
    np.testing.assert_allclose(fit.p_cb + fit.p_act, fit.predicted, rtol=1e-15)
    np.testing.assert_allclose(fit.activation_fraction, fit.p_act / fit.predicted, rtol=1e-15)
    assert np.all(fit.activation_fraction[lab["bleb"]] == 1.0)
    for f, e in zip(feats, fit.efficiency):
        if f.blebbistatin:
            assert e is None
            continue
        e_met = (TRUTH["c1"] * f.j1 + TRUTH["c2"] * f.j2 + TRUTH["c3"] * f.gamma) * f.period
        assert e == pytest.approx(f.work / P.mass / e_met, rel=1e-8)
        assert (e > 0) == f.trial.startswith("con")


@pytest.mark.parametrize("method", en.METHODS)
def test_negative_unconstrained_c2_is_clipped(lab, method):
    """Data made with c2 < 0: Moore–Penrose returns it; the constrained fit puts c2 = 0
    and refits c1 alone (the KKT conditions of min ||Ac − y||², c ≥ 0)."""
    feats, r_F = lab["features"], lab["r_F"]
    bad = dict(TRUTH, c2=-0.3)
    meas = lab_powers(lab, bad)
    assert np.all(meas > 0)
    fit = en.fit_energetics(feats, meas, r_F, method=method, animal=1)
    assert fit.c_unconstrained["c2"] == pytest.approx(-0.3, rel=1e-9)
    assert fit.c_unconstrained["c1"] == pytest.approx(bad["c1"], rel=1e-9)
    assert fit.c["c2"] == 0.0 and fit.at_bound["c2"]
    assert not fit.at_bound["c1"] and not fit.at_bound["c3"]
    A = en.design_matrix(feats, r_F)
    c = np.array([fit.c[k] for k in en.COSTS])
    grad = A.T @ (A @ c - meas)
    if method == "sequential":
        # c3 from the blebbistatin trials is untouched by c2; c1 is the 1-D fit to the rest
        assert fit.c["c3"] == pytest.approx(TRUTH["c3"], rel=1e-9)
        pre = ~lab["bleb"]
        y = meas[pre] - fit.c["c3"] * A[pre, 2]
        a1, a2 = A[pre, 0], A[pre, 1]
        assert fit.c["c1"] == pytest.approx(a1 @ y / (a1 @ a1), rel=1e-10)
        grad = A[pre, :2].T @ (A[pre, :2] @ c[:2] - y)
        assert abs(grad[0]) < 1e-9 * np.linalg.norm(a1) * np.linalg.norm(y)
        assert grad[1] > 0                   # raising c2 from 0 would increase the cost
    else:
        assert abs(grad[0]) < 1e-9 * np.linalg.norm(A[:, 0]) * np.linalg.norm(meas)
        assert abs(grad[2]) < 1e-9 * np.linalg.norm(A[:, 2]) * np.linalg.norm(meas)
        assert grad[1] > 0
    # the clipped fit cannot reproduce the data; its SE of c2 comes from the full model
    assert fit.rmse_pct > 0.1
    assert np.isfinite(fit.se["c2"]) and fit.se["c2"] > 0


def test_sequential_c3_from_blebbistatin_only(lab):
    feats, r_F, bleb = lab["features"], lab["r_F"], lab["bleb"]
    meas = lab_powers(lab)
    rng = np.random.default_rng(1)
    shifted = meas + np.where(bleb, 0.0, rng.normal(0, 3, meas.size))
    fit = en.fit_energetics(feats, shifted, r_F, animal=1)
    assert fit.c["c3"] == pytest.approx(TRUTH["c3"], rel=1e-12)   # pre-bleb data do not move it
    g = np.array([f.gamma for f in feats])[bleb]
    y = meas[bleb] + np.array([0.8, -0.2])
    m2 = meas.copy()
    m2[bleb] = y
    fit2 = en.fit_energetics(feats, m2, r_F, animal=1)
    assert fit2.c["c3"] == pytest.approx(g @ y / (g @ g), rel=1e-12)
    # r_F of the blebbistatin trials is not used
    r2 = r_F.copy()
    r2[bleb] = 123.0
    assert en.fit_energetics(feats, meas, r2, animal=1).c == pytest.approx(
        en.fit_energetics(feats, meas, r_F, animal=1).c, rel=1e-14)
    # a features-flag contradiction is an error
    with pytest.raises(UserError, match="animal 1, trial .bleb_con"):
        en.fit_energetics(feats, meas, r_F, bleb=np.zeros(len(feats), bool), animal=1)


def test_noisy_recovery_within_two_se(lab):
    feats, r_F = lab["features"], lab["r_F"]
    rng = np.random.default_rng(20250)
    meas = lab_powers(lab) + rng.normal(0.0, 1.5, len(feats))
    for method in en.METHODS:
        fit = en.fit_energetics(feats, meas, r_F, method=method, animal=1, noise_sd=1.5)
        for k in en.COSTS:
            assert abs(fit.c[k] - TRUTH[k]) <= 2 * fit.se[k], (method, k, fit.c[k], fit.se[k])
        # the prediction error is at the level of the noise (RMS over 7 trials)
        assert 0.5 < fit.rmse_w_per_kg < 2.5
    est = en.fit_energetics(feats, meas, r_F, animal=1)          # residual-based SEs
    assert all(np.isfinite(est.se[k]) for k in en.COSTS)
    assert est.dof == {"bleb": 1, "pre": 5}


def test_standard_error_coverage(lab):
    """The SEs are the sampling SDs: over 2000 seeded noise draws, ĉ ± 2 SE covers the
    truth in 95.4 % of the draws (unconstrained, known noise; binomial SD 0.5 %) and in
    P(|t_dof| < 2) of them with the residual variance (joint fit, dof = 9 − 3)."""
    feats, r_F = lab["features"], lab["r_F"]
    p0 = lab_powers(lab)
    rng = np.random.default_rng(7)
    n_rep = 2000
    hit_seq = np.zeros(3)
    hit_joint = np.zeros(3)
    for _ in range(n_rep):
        meas = p0 + rng.normal(0.0, 1.5, p0.size)
        f1 = en.fit_energetics(feats, meas, r_F, animal=1, noise_sd=1.5)
        f2 = en.fit_energetics(feats, meas, r_F, method="joint", animal=1)
        for i, k in enumerate(en.COSTS):
            hit_seq[i] += abs(f1.c_unconstrained[k] - TRUTH[k]) <= 2 * f1.se_unconstrained[k]
            hit_joint[i] += abs(f2.c_unconstrained[k] - TRUTH[k]) <= 2 * f2.se_unconstrained[k]
    from scipy.stats import norm, t as student
    expect_known = norm.cdf(2) - norm.cdf(-2)
    expect_t = student.cdf(2, 6) - student.cdf(-2, 6)
    np.testing.assert_allclose(hit_seq / n_rep, expect_known, atol=0.02)
    np.testing.assert_allclose(hit_joint / n_rep, expect_t, atol=0.025)


# -- bad input ---------------------------------------------------------------------------------
def test_bad_input(lab):
    feats, r_F, bleb = lab["features"], lab["r_F"], lab["bleb"]
    meas = lab_powers(lab)
    m = meas.copy()
    m[2] = np.nan
    with pytest.raises(UserError, match=r"animal 4, trial 'ecc_0.25mm_2Hz'.*without measured power"):
        en.fit_energetics(feats, m, r_F, animal=4)
    pre = [f for f in feats if not f.blebbistatin]
    with pytest.raises(UserError, match="animal 4: no blebbistatin trials"):
        en.fit_energetics(pre, meas[~bleb], r_F[~bleb], animal=4)
    broken = list(feats)
    broken[3] = dataclasses.replace(feats[3], j2=math.inf)
    with pytest.raises(UserError, match=f"animal 4, trial '{feats[3].trial}'.*non-finite"):
        en.fit_energetics(broken, meas, r_F, animal=4)
    r = r_F.copy()
    r[0] = np.nan
    with pytest.raises(UserError, match="trial 'con_0.25mm_2Hz'.*r_F"):
        en.fit_energetics(feats, meas, r, animal=4)
    m = meas.copy()
    m[0] = -1.0
    with pytest.raises(UserError, match="trial 'con_0.25mm_2Hz'.*> 0"):
        en.fit_energetics(feats, m, r_F, animal=4)
    one = [feats[0]] + [f for f in feats if f.blebbistatin]
    with pytest.raises(UserError, match="animal 4: 1 pre-blebbistatin"):
        en.fit_energetics(one, [20, 10, 10], [0.7, 1, 1], animal=4)
    with pytest.raises(UserError, match="animal 4: 9 trials but 8 measured"):
        en.fit_energetics(feats, meas[:-1], r_F, animal=4)
    with pytest.raises(ValueError, match="method"):
        en.fit_energetics(feats, meas, r_F, method="pinv")
    assert issubclass(UserError, ValueError)


def test_problem_bad_input(lab):
    met = lab["trials"]
    no_power = [metabolic_trial(0.25e-3, 2.0, "con", r_F=0.7)] + [
        metabolic_trial(0.25e-3, 2.0, "con", bleb=True, power=10.0)]
    with pytest.raises(UserError, match="animal 6, trial 'con_0.25mm_2Hz'.*measured metabolic power"):
        pe.prepare(P, no_power, animal=6)
    with pytest.raises(UserError, match="animal 6: no blebbistatin"):
        pe.prepare(P, [t for t in met if not t.blebbistatin], animal=6)
    with pytest.raises(UserError, match="animal 6: no metabolic trials"):
        pe.prepare(P, [hc.Trial(t=met[0].t, l_mtc=met[0].l_mtc, kind="sinusoid")], animal=6)
    with pytest.raises(UserError, match="animal 6, trial 'con_0.25mm_2Hz'.*r_F"):
        pe.prepare(P, met, animal=6, measured={t.name: 10.0 for t in met})


# -- the problem, end to end ---------------------------------------------------------------------
def test_problem_end_to_end(lab):
    """Trials carrying their measured power and r_F in meta, and a measured force 1 % of
    F_max off the model: the problem re-simulates, recovers the truth, and its result is
    JSON with the documented keys."""
    feats = lab["by_name"]
    powers = dict(zip((f.trial for f in lab["features"]), lab_powers(lab)))
    r_F = dict(zip((f.trial for f in lab["features"]), lab["r_F"]))
    offset = 0.01 * P.F_max
    trials = []
    for tr in lab["trials"] + [metabolic_trial(0.25e-3, 2.0, "con", name="con_0.25mm_2Hz_repeat")]:
        src = "con_0.25mm_2Hz" if tr.name.endswith("repeat") else tr.name
        res, _ = lab["results"][src]
        trials.append(metabolic_trial(tr.meta["amplitude"], tr.meta["frequency"], tr.meta["phase"],
                                      bleb=tr.blebbistatin, name=tr.name, force=res.force + offset,
                                      power=powers[tr.name],
                                      r_F=None if tr.blebbistatin else r_F[tr.name]))
    trials.append(hc.Trial(t=trials[0].t, l_mtc=trials[0].l_mtc, kind="sinusoid", name="not me"))
    problem = pe.prepare(P, trials, animal=1, sim_options=SIM_OPTIONS)
    assert len(problem.trials) == 9
    out = problem.solve()
    text = json.dumps(out, allow_nan=False)
    back = json.loads(text)
    for k in ("c1", "c2", "c3", "c1_se", "c2_se", "c3_se", "rmse_pct", "rmse_w_per_kg",
              "predicted", "measured", "trials", "unconstrained", "provenance"):
        assert k in back, k
    for k in en.COSTS:
        assert back[k] == pytest.approx(TRUTH[k], rel=1e-8)
    assert back["rmse_pct"] < 1e-7
    assert back["force_rmse_rel_pct"] == pytest.approx(1.0, rel=1e-8)
    for row in back["trials"]:
        assert row["measured"] == pytest.approx(powers[row["name"]], rel=1e-14)
        assert row["predicted"] == pytest.approx(row["measured"], rel=1e-8)
        assert row["force_rmse_rel_pct"] == pytest.approx(1.0, rel=1e-8)
        assert row["j1"] == pytest.approx(feats[row["name"]].j1, rel=1e-10)
    assert back["provenance"]["casadi"] and back["provenance"]["simulation_method"] == "collocation"
    # the fit from precomputed features gives the same
    again = pe.solve_features(lab["features"], lab_powers(lab), lab["r_F"], animal=1,
                              F_max=P.F_max)
    assert again["c1"] == pytest.approx(back["c1"], rel=1e-8)
