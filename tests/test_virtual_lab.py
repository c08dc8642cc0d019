"""The shipped virtual laboratory matches docs/experiment.md, and regenerates from its seed."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from huxley_casadi import Parameters, elements, protocol
from huxley_casadi import virtual_lab as vl
from huxley_casadi.io import DataError, check_file, load_animals, read_provenance

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "data" / "virtual_lab.h5"
pytestmark = pytest.mark.skipif(not SHIPPED.exists(), reason="data/virtual_lab.h5 not generated")


@pytest.fixture(scope="module")
def lab():
    return load_animals(SHIPPED, smooth_length=False)


@pytest.fixture(scope="module")
def prov():
    return read_provenance(SHIPPED)


def truth_of(prov, k) -> Parameters:
    d = {n: prov["truth"][str(k)][n] for n in Parameters.NAMES}
    return Parameters(**d)


# -- the file -------------------------------------------------------------------------------
def test_shipped_file_passes_the_checker():
    report = check_file(SHIPPED)
    assert report.ok and not report.warnings, str(report)
    assert SHIPPED.stat().st_size <= 25e6


def test_provenance(prov):
    import huxley_casadi

    assert prov["generator"] == "huxley_casadi.virtual_lab"
    assert prov["generator_version"] == vl.GENERATOR_VERSION
    assert prov["package_version"] == huxley_casadi.__version__
    assert prov["model_revision"] == huxley_casadi.model.MODEL_REVISION
    assert prov["seed"] == vl.DEFAULT_SEED and prov["trial_patterns"] == "*"
    assert prov["c12_factor"] > 0
    for k in range(1, 10):
        P = truth_of(prov, k)
        pub = vl.published(k)
        # the truth is the published animal with c1, c2 scaled by the recorded factor
        assert P.to_dict() == pub.replace(c1=pub.c1 * prov["c12_factor"],
                                          c2=pub.c2 * prov["c12_factor"]).to_dict()
        assert json.loads(prov["truth"][str(k)]["units"])["F_max"] == "N"


# -- the protocol ---------------------------------------------------------------------------
def test_trial_counts_per_kind_and_animal(lab):
    assert sorted(lab) == list(range(1, 10))
    for k, a in lab.items():
        kinds = [t.kind for t in a.trials]
        repeat = k not in vl.ANIMALS_WITHOUT_REPEAT
        assert kinds.count("force_length") == 8
        assert kinds.count("force_frequency") == 7
        assert kinds.count("sinusoid") == 20
        assert kinds.count("metabolic") == 8 + repeat
        met = a.of_kind("metabolic")
        assert sum(t.blebbistatin for t in met) == 2
        assert all(t.meta["phase"] == "con" and t.meta["amplitude"] == 0.25e-3
                   and t.meta["frequency"] == 2.0 for t in met if t.meta["repeat"] == 1)
        assert sum(t.meta["repeat"] for t in met) == repeat
    assert sum(k not in vl.ANIMALS_WITHOUT_REPEAT for k in lab) == 7


def test_conditions_follow_experiment_md(lab, prov):
    a = lab[4]
    P = truth_of(prov, 4)
    step = 2 * vl.LENGTH_RANGE / 2 ** vl.ADC_BITS
    offsets = sorted(t.meta["offset"] for t in a.of_kind("force_length"))
    np.testing.assert_allclose(offsets, np.arange(-1.0, 0.76, 0.25) * 1e-3, atol=1e-15)
    for t in a.of_kind("force_length"):
        assert abs(np.mean(t.l_mtc) - (P.l_mtc_opt + t.meta["offset"])) <= step / 2
        assert t.pulse_times.size == 30 and np.allclose(np.diff(t.pulse_times), 0.01)
    rates = sorted(t.meta["pulse_rate"] for t in a.of_kind("force_frequency"))
    assert rates == [10, 20, 30, 50, 80, 100, 150]
    sins = {(t.meta["amplitude"] * 1e3, t.meta["frequency"], t.meta["n_pulses"], t.meta["phase"])
            for t in a.of_kind("sinusoid")}
    expected = {(round(A, 2), f, n) for A, f, n in protocol.SINUSOIDS}
    assert {(round(A, 2), f, n) for A, f, n, _ in sins} == expected and len(sins) == 20
    for t in a.of_kind("sinusoid") + a.of_kind("metabolic"):
        f, t0 = t.meta["frequency"], t.meta["movement_start"]
        # 2 kHz, two cycles after the hold, one train per cycle at the extremum
        assert np.allclose(np.diff(t.t), 5e-4, rtol=0, atol=1e-15)
        assert abs(t.t[-1] - (t0 + 2 / f)) <= 0.25e-3    # the nearest sample
        i0 = np.searchsorted(t.t, t.pulse_times[0])
        ext = np.argmax if t.meta["phase"] == "con" else np.argmin
        win = slice(i0, i0 + int(0.5 / f * 2000))
        assert abs(t.t[win][ext(t.l_mtc[win])] - t.pulse_times[0]) < 0.01 / f


# -- the measurement model ----------------------------------------------------------------
def test_force_and_length_are_quantised(lab, prov):
    fstep = 2 * vl.FORCE_RANGE / 2 ** vl.ADC_BITS
    lstep = 2 * vl.LENGTH_RANGE / 2 ** vl.ADC_BITS
    for k in (1, 9):
        l_opt = truth_of(prov, k).l_mtc_opt
        for t in lab[k].trials[::5]:
            cf = (t.force + vl.FORCE_RANGE) / fstep
            cl = (t.l_mtc - (l_opt - vl.LENGTH_RANGE)) / lstep
            assert np.max(np.abs(cf - np.round(cf))) < 1e-6
            assert np.max(np.abs(cl - np.round(cl))) < 1e-6


def test_noise_from_passive_baseline(lab, prov):
    """Force s.d. at rest before each tetanus ≈ 0.3 % F_max (plus the 12-bit step)."""
    q = 2 * vl.FORCE_RANGE / 2 ** vl.ADC_BITS
    for k, a in lab.items():
        F_max = truth_of(prov, k).F_max
        res = []
        for t in a.of_kind("force_length"):
            base = t.force[t.t < t.pulse_times[0] - 1e-9]
            assert base.size == 400
            res.append(base - base.mean())
        res = np.concatenate(res)
        sd = np.sqrt(np.sum(res ** 2) / (res.size - 8))
        expected = np.hypot(vl.FORCE_NOISE * F_max, q / np.sqrt(12))
        # 3200 samples: relative s.e. of an s.d. is 1.25 %; 5 % is 4 s.e.
        assert abs(sd / expected - 1) < 0.05, (k, sd / F_max)


def test_metabolic_powers(lab, prov):
    """Powers are prediction + noise, calibrated to 20 W/kg, and (docs/experiment.md) within 5–40."""
    factor = prov["c12_factor"]
    powers, resid = [], []
    for k, a in lab.items():
        P = truth_of(prov, k)
        fc_all = prov["truth"][str(k)]["first_cycle"]
        for t in a.of_kind("metabolic"):
            fc = fc_all[t.name]
            assert vl.R_F_RANGE[0] <= t.meta["r_F"] <= vl.R_F_RANGE[1]
            pred = t.meta["r_F"] * (P.c1 * fc["j1_mean"] + P.c2 * fc["j2_mean"]) \
                + P.c3 * fc["gamma_mean"]
            assert pred == pytest.approx(fc["p_pred"], rel=1e-12)
            if t.blebbistatin:
                assert fc["j1_mean"] == 0 and fc["j2_mean"] == 0
            powers.append(t.meta["p_met"])
            resid.append(t.meta["p_met"] - pred)
    powers, resid = np.array(powers), np.array(resid)
    assert powers.size == 9 * 8 + 7
    # measurement noise 1.5 W/kg: the s.d. of 79 draws has a relative s.e. of 8 %
    assert abs(np.std(resid, ddof=1) / vl.POWER_NOISE - 1) < 0.32
    # calibration: noise-free mean reference power at r_F = 0.7 is the 20 W/kg target
    ref = [vl.FirstCycle(**{k2: prov["truth"][str(k)]["first_cycle"][vl.REFERENCE_TRIAL][k2 + m]
                            for k2, m in (("j1", "_mean"), ("j2", "_mean"), ("gamma", "_mean"))})
           .power(truth_of(prov, k), 0.7) for k in lab]
    assert np.mean(ref) == pytest.approx(vl.TARGET_POWER, rel=10 ** (1 - vl.FACTOR_DIGITS))
    assert factor == float(f"{factor:.{vl.FACTOR_DIGITS}g}")


def test_metabolic_powers_within_experiment_range(lab, prov):
    """docs/experiment.md asks for 5–40 W/kg. With the published c3 and the one c1/c2 factor that
    puts the concentric (0.25 mm, 2 Hz) mean at 20 W/kg, a few trials cannot meet it even
    noise-free: blebbistatin powers are c3·γ̄ alone (< 5 W/kg for c3 ≈ 50 W/kg) and 3-Hz
    trials of high-c1 animals exceed 40 W/kg. This is a conflict between the published
    values and the range, kept as published and recorded in the file (power_range_ok,
    docs/data_format.md). Asserted: every power outside the range is so already without
    noise (within 3 σ of it or beyond the bound), none is far out, and the file says so."""
    lo, hi = vl.POWER_RANGE
    sd = vl.POWER_NOISE
    outside = []
    for k, a in lab.items():
        fc = prov["truth"][str(k)]["first_cycle"]
        for t in a.of_kind("metabolic"):
            p, pred = t.meta["p_met"], fc[t.name]["p_pred"]
            assert 0.5 * lo <= p <= 1.5 * hi, (k, t.name, p)
            if not lo <= p <= hi:
                outside.append((k, t.name))
                assert not (lo + 3 * sd <= pred <= hi - 3 * sd), \
                    f"animal {k} {t.name}: {p:.2f} W/kg out of range by noise alone ({pred:.2f} noise-free)"
    assert bool(prov["power_range_ok"]) == (not outside)
    assert len(outside) <= 0.1 * sum(len(a.of_kind("metabolic")) for a in lab.values())


def _passive_force(P: Parameters, l_mtc: float) -> float:
    """F_SEE with no cross-bridge force: the static balance F_SEE = F_PEE + F_reg (§2, §6)."""
    def g(l_ce):
        return (elements.see_force(l_mtc - l_ce, P.F_max, P.l_see_slack, P.eps_see)
                - elements.pee_force(l_ce, P.F_max, P.l_pee_slack, P.eps_pee)
                - elements.reg_force(l_ce, P.F_max, P.l_ce_opt, P.eps_reg))
    l_ce = brentq(g, 0.5 * P.l_ce_opt, l_mtc, xtol=1e-15)
    return float(elements.see_force(l_mtc - l_ce, P.F_max, P.l_see_slack, P.eps_see))


@pytest.mark.parametrize("k", [2, 6])
def test_blebbistatin_trials_carry_only_passive_force(lab, prov, k):
    P = truth_of(prov, k)
    noise = vl.FORCE_NOISE * P.F_max
    for phase in ("con", "ecc"):
        bleb = lab[k].trial(f"met_bleb_0.25mm_2Hz_{phase}")
        normal = lab[k].trial(f"met_0.25mm_2Hz_{phase}")
        for t, only_passive in ((bleb, True), (normal, False)):
            levels, inv = np.unique(t.l_mtc, return_inverse=True)
            passive = np.array([_passive_force(P, l) for l in levels])[inv]
            r = t.force - passive
            if only_passive:
                assert abs(r.mean()) < 4 * noise / np.sqrt(r.size)
                assert abs(np.std(r) / noise - 1) < 0.1
                assert np.max(np.abs(r)) < 6 * noise
            else:    # the same check fails on an active trial
                assert np.max(r) > 30 * noise


# -- the protocol and the generator (no shipped file needed) ----------------------------------
def test_protocol_counts_and_timing():
    P = vl.published(1)
    trs = protocol.protocol_trials(P)
    assert len(trs) == 8 + 7 + 20 + 9 and len(protocol.protocol_trials(P, repeat=False)) == 43
    assert len({t.name for t in trs}) == len(trs)
    for t in trs:
        assert np.allclose(np.diff(t.t), 1 / protocol.FS, rtol=0, atol=1e-15) and t.t[0] == 0
        if t.kind in ("force_length", "force_frequency"):
            assert np.ptp(t.l_mtc) == 0
            assert t.pulse_times[0] == protocol.REST_BEFORE
            assert t.t[-1] == pytest.approx(protocol.REST_BEFORE + t.meta["train_duration"]
                                            + protocol.REST_AFTER, abs=1e-12)
        else:
            t0, t1 = protocol.first_cycle(t)
            assert t0 == protocol.HOLD_BEFORE and t.pulse_times[0] == t0
            sign = 1 if t.meta["phase"] == "con" else -1
            # the train starts at the length maximum (con) or minimum (ecc), velocity 0
            assert t.l_mtc[int(t0 * protocol.FS)] == pytest.approx(
                P.l_mtc_opt + sign * t.meta["amplitude"], abs=1e-15)
            assert t.pulse_times.size == 2 * t.meta["n_pulses"]
    assert sum(t.blebbistatin for t in trs) == 2


def test_cycle_mean_is_over_exactly_one_period():
    t = np.arange(1534) / 2000.0             # a 3-Hz trial: the cycle ends between samples
    y = np.sin(2 * np.pi * 3.0 * (t - 0.1)) ** 2
    assert protocol.cycle_mean(t, y, 0.1, 0.1 + 1 / 3) == pytest.approx(0.5, abs=1e-8)
    with pytest.raises(ValueError, match="not within the samples"):
        protocol.cycle_mean(t, y, 0.1, 0.9)


def test_first_cycle_agrees_with_energetics():
    energetics = pytest.importorskip("huxley_casadi.energetics")
    from huxley_casadi import simulate

    P = vl.published(2)
    tr = next(t for t in protocol.metabolic_trials(P) if t.name == "met_0.25mm_3Hz_ecc")
    r = simulate(P, tr, **vl.UNCONTROLLED["collocation"])
    fc = vl.FirstCycle.of(r, tr)
    # the generator's means are the sampled ones: equal to the energetics' cycle features
    # computed from the sampled rates (no integrals) ...
    sampled = dataclasses.replace(r, int_j1=None, int_j2=None, int_gamma=None)
    ef = energetics.cycle_features(sampled, tr)
    assert (fc.j1, fc.j2, fc.gamma) == pytest.approx((ef.j1, ef.j2, ef.gamma), rel=1e-12)
    assert fc.j1 > 0 and fc.j2 > 0 and 0 < fc.gamma < 1
    # ... and close to the integrals the energetics fits use (animal 2: small g2, so the
    # sampled J̄1 is within a fraction of a per cent of the integral)
    exact = energetics.cycle_features(r, tr)
    assert (fc.j1, fc.j2, fc.gamma) == pytest.approx((exact.j1, exact.j2, exact.gamma),
                                                     rel=5e-3)



def test_quantise():
    step = 0.1 / 4096
    x = np.array([-1.0, -0.05, -1e-9, 0.0, 0.6 * step, 0.0499, 0.04999, 0.06])
    y = vl.quantise(x, -0.05, 0.05)
    np.testing.assert_allclose(y, [-0.05, -0.05, 0.0, 0.0, step, 0.05 - 4 * step,
                                   0.05 - step, 0.05 - step], rtol=0, atol=1e-17)


def test_solve_c12_factor_meets_the_target():
    cyc = {k: vl.FirstCycle(j1=5.0 + k, j2=1.0 + 0.3 * k, gamma=0.05 + 0.01 * k)
           for k in range(1, 10)}
    f = vl.solve_c12_factor(cyc)
    mean = np.mean([c.power(vl.truth(k, f), 0.7) for k, c in cyc.items()])
    assert mean == pytest.approx(vl.TARGET_POWER, rel=1e-3)
    with pytest.raises(ValueError, match="activation alone"):
        vl.solve_c12_factor({k: vl.FirstCycle(1.0, 1.0, 1.0) for k in range(1, 10)})


def test_random_streams_do_not_depend_on_the_subset():
    a = vl.trial_rng(1, 3, "sin_0.25mm_2Hz_con").normal(size=4)
    b = vl.trial_rng(1, 3, "sin_0.25mm_2Hz_con").normal(size=4)
    c = vl.trial_rng(1, 4, "sin_0.25mm_2Hz_con").normal(size=4)
    d = vl.trial_rng(1, 3, "sin_0.25mm_2Hz_ecc").normal(size=4)
    assert np.array_equal(a, b) and not np.allclose(a, c) and not np.allclose(a, d)


def test_regenerate_a_subset_from_the_seed(tmp_path, lab, prov):
    names = ["fl_+0.25mm", "met_0.25mm_3Hz_con"]
    out = tmp_path / "sub.h5"
    s = vl.generate(out, seed=prov["seed"], animals=[3], trials=names,
                    c12_factor=prov["c12_factor"], progress=False)
    assert s.n_trials == 2
    sub = load_animals(out, smooth_length=False)[3]
    assert sub.trial_names == names
    with pytest.raises(DataError, match="include no force_length trial"):
        vl.generate(tmp_path / "x.h5", animals=[3], trials=["sin_*"], c12_factor=1.0)
    for n in names:
        a, b = sub.trial(n), lab[3].trial(n)
        for f in ("t", "l_mtc", "force", "pulse_times"):
            np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=0, atol=1e-12)
        assert a.meta.keys() == b.meta.keys()
        # conditions are exact; the measured power (p_met) comes from simulated first-cycle
        # means, reproducible to the simulator's solution tolerance, not to the last bit:
        # a solver change (the adaptive Newton) moves p_met by about 4e-14 relative. A generator change (noise streams, r_F, c1–c3) moves it by > 1e-3.
        for key, v in a.meta.items():
            if isinstance(v, str):
                assert v == b.meta[key], key
            else:
                assert v == pytest.approx(b.meta[key], rel=1e-10, abs=1e-12), key
    assert read_provenance(out)["truth"]["3"]["c1"] == prov["truth"]["3"]["c1"]


def test_script_runs_and_refuses_to_overwrite(tmp_path, prov):
    out = tmp_path / "one.h5"
    cmd = [sys.executable, str(ROOT / "scripts" / "make_virtual_lab.py"), "--out", str(out),
           "--animals", "7", "--trials", "fl_0.00mm", "ff_030Hz",
           "--c12-factor", repr(prov["c12_factor"]), "--quiet"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "2 trials" in p.stdout and "run time" in p.stdout
    assert check_file(out).ok
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 1 and "file exists" in p.stderr
