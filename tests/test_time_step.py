"""The collocation's time step and its energetics (docs/numerics.md, "Time step" and
"Energetics"; docs/grid_convergence.md).

* Step halving on every trial kind of the protocol (isometric train, slack-tendon
  unloading, concentric and eccentric sinusoids, the fast 4-Hz one, a metabolic trial),
  virtual animal 6 (the largest g2: the stiffest detachment on x < 0): the default steps
  against every step cut into 4, for the force and for the J1, J2 cycle integrals.
* The control is what meets the targets: without it, the 3-Hz eccentric sinusoid's force
  is off by more than 1e-4 F_max; the sampled J1 of the 4-Hz sinusoid misses its integral
  by more than 1 % (the integrals are the collocation's own quadrature).
* Collocation against IDAS (its quadrature states) on the cycle energy of the large-g2
  animals 3 and 6 at their fastest trial.
* A 1-kHz and an irregularly sampled copy of a trial give the 2-kHz original's forces and
  energies.
* Bridges that run off the window's right edge fail the run, naming the trial and the
  option that widens the window (every stepper tier); below that bound their detachments
  are counted (``n_lost``, in J2).
* The two step layouts give the same integrals and error estimates.

The protocol's noise-free trials (protocol.protocol_trials), cyclic ones cut to their first
movement cycle as the energetics simulates them; every run a fraction of a second.
"""
from __future__ import annotations

import warnings

import numpy as np
import pytest

import huxley_casadi as hc
from huxley_casadi import protocol, simulation, virtual_lab
from huxley_casadi.energetics import cycles
from huxley_casadi.simulation import SimulationError

#: (trial, cut to the first movement cycle)
KINDS = {"isometric train": ("ff_150Hz", False),
         "slack-tendon unloading": ("fl_-1.00mm", False),
         "concentric sinusoid": ("sin_0.25mm_2Hz_con", True),
         "eccentric sinusoid": ("sin_0.50mm_3Hz_ecc", True),
         "fast 4-Hz sinusoid": ("sin_0.25mm_4Hz_con", True),
         "metabolic": ("met_0.25mm_2Hz_ecc", True)}


def _trials(k: int) -> dict:
    p = hc.Parameters.virtual_animal(k)
    return {t.name: t for t in protocol.protocol_trials(p, repeat=False)}


@pytest.fixture(scope="module")
def lab():
    return {k: (hc.Parameters.virtual_animal(k), _trials(k)) for k in (3, 5, 6)}


def _trial(lab, k, name, cut=True):
    tr = lab[k][1][name]
    return cycles.first_cycle(tr) if cut else tr


def _head(tr: hc.Trial, t_end: float) -> hc.Trial:
    """``tr`` up to ``t_end`` [s]."""
    n = int(np.searchsorted(tr.t, t_end + 1e-9))
    return hc.Trial(t=tr.t[:n], l_mtc=tr.l_mtc[:n],
                    pulse_times=tr.pulse_times[tr.pulse_times < tr.t[n - 1]], name=tr.name,
                    kind=tr.kind, meta=tr.meta)


def _run(p, tr, substeps=None, **options):
    """A Simulator's run, with simulate's default time-step tolerances and growth unless
    given."""
    options = {"atol_force": simulation.ATOL_FORCE, "rtol_flux": simulation.RTOL_FLUX,
               "samples_per_step": simulation.GROWN_SAMPLES, **options}
    sim = hc.Simulator(tr, **options)
    if substeps is not None:
        sim.backend.set_substeps(substeps)
    return sim.run(p), sim.substeps


def _halving(p, tr, **options):
    """(result at the default steps, with the steps of every sample interval cut into 4
    and none grown)."""
    r, sub = _run(p, tr, **options)
    ref, _ = _run(p, tr, substeps=4 * sub, **dict(options, samples_per_step=1))
    return r, ref


@pytest.mark.parametrize("kind", list(KINDS))
def test_step_halving_force_and_cycle_integrals(lab, kind):
    """Targets of the time step (docs/numerics.md): force within 5e-5 F_max and the J1, J2
    integrals within 0.2 % of 4×-finer steps (measured on animal 6: 7e-6–2.3e-5 F_max,
    ≤ 0.03 %; scripts/benchmark_time_step.py for all animals)."""
    p = lab[6][0]
    name, cut = KINDS[kind]
    r, ref = _halving(p, _trial(lab, 6, name, cut))
    assert np.max(np.abs(r.force - ref.force)) / p.F_max <= 5e-5
    for key in ("int_j1", "int_j2"):
        a, b = getattr(r, key)[-1], getattr(ref, key)[-1]
        assert b > 0 and abs(a / b - 1) <= 2e-3, (key, a, b)
    # the integrals are cumulative, from 0, and the energies their weighted sums
    assert r.int_j1[0] == 0 and np.all(np.diff(r.int_j1) >= 0)
    np.testing.assert_allclose(r.e_cb, p.c1 * r.int_j1 + p.c2 * r.int_j2, rtol=1e-12)
    np.testing.assert_allclose(r.e_act, p.c3 * r.int_gamma, rtol=1e-12)


def test_without_control_the_targets_are_missed(lab):
    """The step control and the integrals are what meet the targets: without the control,
    the 3-Hz eccentric sinusoid's force is off by 2.8e-4 F_max (measured; with it
    2.3e-5); the trapezoidal integral of the sampled J1 of the 4-Hz sinusoid misses the
    integral by 2.4 % at one step per sample (the detachment rate at g2 on x < 0 varies
    within a sample interval), the quadrature by 0.013 %."""
    p = lab[6][0]
    off = dict(atol_force=None, rtol_flux=None)
    r, ref = _halving(p, _trial(lab, 6, "sin_0.50mm_3Hz_ecc"), **off)
    assert np.max(np.abs(r.force - ref.force)) / p.F_max > 1e-4
    r, ref = _halving(p, _trial(lab, 6, "sin_0.25mm_4Hz_con"), **off)
    sampled = np.sum(0.5 * (r.j1[1:] + r.j1[:-1]) * np.diff(r.t))
    assert abs(sampled / ref.int_j1[-1] - 1) > 1e-2
    assert abs(r.int_j1[-1] / ref.int_j1[-1] - 1) < 5e-4


@pytest.mark.parametrize("k", [3, 6])
def test_cycle_energy_against_idas(lab, k):
    """Animals 3 and 6 (g2 = 7.8e4, 1.4e5 s⁻¹), their fastest trial (4 Hz), over its
    stimulated shortening (the first 0.1 s of the movement; IDAS takes ≈ 10 s for it):
    the cross-bridge energy with the published costs within 0.3 % of IDAS's quadrature
    (over the whole cycle: 0.013 %, and 2.4 % when J1 was sampled;
    scripts/benchmark_time_step.py), γ's integral (exact on a step) within 1e-6, and the
    features the energetics fits take (averages over the window) within 0.3 %."""
    p = lab[k][0]
    tr = _head(_trial(lab, k, "sin_0.25mm_4Hz_con"), 0.2)
    r = hc.simulate(p, tr)
    ri = hc.simulate(p, tr, "idas")
    c = virtual_lab.published(k)
    energy = lambda x: c.c1 * x.int_j1[-1] + c.c2 * x.int_j2[-1]  # noqa: E731
    assert abs(energy(r) / energy(ri) - 1) <= 3e-3
    assert abs(r.int_gamma[-1] / ri.int_gamma[-1] - 1) <= 1e-6
    T = tr.t[-1] - tr.t[0]
    f, fi = cycles.cycle_features(r, tr, T), cycles.cycle_features(ri, tr, T)
    for key in ("j1", "j2"):
        assert abs(getattr(f, key) / getattr(fi, key) - 1) <= 3e-3, key
    assert np.all(ri.n_lost == 0)


def _resampled(tr: hc.Trial, t: np.ndarray, name: str) -> hc.Trial:
    return hc.Trial(t=t, l_mtc=np.asarray(tr.length_spline(t)), pulse_times=tr.pulse_times,
                    name=name, kind=tr.kind, meta=tr.meta)


def test_sampling_rate_and_irregular_sampling(lab):
    """A 1-kHz copy and an irregularly sampled one (every fourth sample of the original
    and a seeded random half of the others) of animal 6's 4-Hz sinusoid: force within
    5e-5 F_max of the 2-kHz original at their common samples, and the cycle's J̄1, J̄2, γ̄
    within 0.2 %. The control gives the coarser samples the steps they need."""
    p = lab[6][0]
    tr = _trial(lab, 6, "sin_0.25mm_4Hz_con")
    rng = np.random.default_rng(28)
    keep = np.zeros(tr.t.size, dtype=bool)
    keep[::4] = True
    keep |= rng.random(tr.t.size) < 0.5
    keep[-1] = True
    copies = {"1kHz": _resampled(tr, tr.t[::2], "sin_1kHz"),
              "irregular": _resampled(tr, tr.t[keep], "sin_irregular")}
    r = hc.simulate(p, tr)
    f = cycles.cycle_features(r, tr)
    for label, cp in copies.items():
        rc = hc.simulate(p, cp)
        at = np.searchsorted(tr.t, cp.t)
        assert np.allclose(tr.t[at], cp.t, rtol=0, atol=1e-12)
        err = np.max(np.abs(rc.force - r.force[at])) / p.F_max
        assert err <= 5e-5, (label, err)
        fc = cycles.cycle_features(rc, cp)
        for key in ("j1", "j2", "gamma"):
            assert abs(getattr(fc, key) / getattr(f, key) - 1) <= 2e-3, (label, key)


@pytest.mark.parametrize("newton", ["unrolled", "rootfinder"])
def test_bridges_off_the_right_edge_fail_the_run(lab, newton):
    """Animal 5 (g3 = 130 s⁻¹: bridges carried farthest) on its 3-Hz eccentric sinusoid
    in a window [-1, 3.5] h: the attached fraction at its right edge exceeds
    simulation.result.EDGE_ERROR, and the run fails, naming the trial and x_hi — on both
    stepper tiers, in CasADi's virtual machine (a window of its own would be compiled),
    on the trial's first 0.2 s (0.1 s of lengthening)."""
    p = lab[5][0]
    tr = _head(_trial(lab, 5, "sin_0.50mm_3Hz_ecc"), 0.2)
    with pytest.raises(SimulationError, match=r"sin_0.50mm_3Hz_ecc.*right edge.*x_hi"):
        hc.simulate(p, tr, x_hi=3.5, newton=newton, jit=False)


def test_bridges_leaving_the_window_are_counted(lab):
    """Below the error bound, in [-1, 4.5] h (a warning), the bridges that leave on the
    right are counted as detached in J2 (``n_lost``): the J2 integral stays within 1e-4 of
    a window wide enough to keep them ([-1, 7.5] h; measured 3.7e-5), while without them
    it would be 6e-4 low. The trial's first 0.25 s, in CasADi's virtual machine."""
    p = lab[5][0]
    tr = _head(_trial(lab, 5, "sin_0.50mm_3Hz_ecc"), 0.25)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        narrow = hc.simulate(p, tr, x_hi=4.5, jit=False)
    assert any("edge of the bond-length grid" in str(w.message) for w in caught)
    wide = hc.simulate(p, tr, x_hi=7.5, jit=False)
    lost = narrow.n_lost[-1]
    assert lost > 2e-4 * wide.int_j2[-1] and wide.n_lost[-1] < 1e-3 * lost
    assert abs(narrow.int_j2[-1] / wide.int_j2[-1] - 1) <= 1e-4
    assert abs((narrow.int_j2[-1] - lost) / wide.int_j2[-1] - 1) > abs(
        narrow.int_j2[-1] / wide.int_j2[-1] - 1)


def test_window_left_edge_must_be_below_the_kink(lab):
    p = lab[6][0]
    tr = _trial(lab, 6, "sin_0.25mm_4Hz_con")
    with pytest.raises(ValueError, match=r"sin_0.25mm_4Hz_con.*x_lo = -0.3"):
        hc.simulate(p, tr, x_lo=-0.3)


def test_layouts_give_the_same_integrals_and_estimates(lab):
    """The loop layout against the unrolled step (CasADi's virtual machine) on the same
    steps: the step integrals within 1e-12 of their largest values, the error estimates
    (sums of |e_j x_j|, a few terms far larger than their sum) within 1e-10, over the
    first 0.1 s of the 4-Hz sinusoid's cycle (contraction)."""
    from huxley_casadi.simulation import _run_chunked, _trajectory

    p = lab[6][0]
    tr = _trial(lab, 6, "sin_0.25mm_4Hz_con")
    loop = hc.Simulator(tr)
    loop.run(p)
    unrolled = hc.Simulator(tr, layout="unrolled", jit=False)
    n = int(np.searchsorted(loop.grid, tr.t[0] + 0.1))
    outs = []
    for sim, jit in ((loop, True), (unrolled, False)):
        st = sim.stepper
        X0 = st.initial_state(*sim.initial_state(p), p)
        Y, _ = _run_chunked(lambda m: _trajectory(st, m, jit), X0, loop.Ustep[:, :n],
                            p.to_vector(), st.N + 1)
        outs.append(dict(zip(st.output_names, Y)))
    for key in ("int_j1", "int_j2", "int_gamma", "n_lost", "err_force", "err_mass"):
        a, b = outs[0][key], outs[1][key]
        scale = max(np.max(np.abs(b)), 1e-300)
        tol = 1e-10 if key.startswith("err") else 1e-12
        assert np.max(np.abs(a - b)) <= tol * scale + 1e-300, key


def test_grouping_of_intervals_into_steps():
    """``plan.group_intervals``, which both multi-sample mechanisms group with: from the
    left, at most k intervals, m³ × the largest ratio below the safety, the drift bound,
    and never across a base point that may not be joined."""
    from huxley_casadi.simulation.plan import group_intervals

    ratio = np.array([0.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0])
    drift = np.zeros(7)
    joinable = np.ones(8, dtype=bool)
    joined = group_intervals(joinable, 3, drift, 1.0, ratio, 0.5)
    assert joined.tolist() == [False, True, True, False, False, False, True, False]
    joinable[2] = False
    assert group_intervals(joinable, 3, drift, 1.0, ratio, 0.5).tolist() == [
        False, True, False, True, False, False, True, False]
    drift[:] = 0.3              # two intervals move 0.6, three 0.9 > 0.7
    assert group_intervals(np.ones(8, dtype=bool), 3, drift, 0.7).tolist() == [
        False, True, False, True, False, True, False, False]


def test_steps_grow_where_the_estimate_allows(lab):
    """Animal 6's isometric train: the controlled run joins the sample intervals of the
    rest before the train and of the relaxation after it into steps of up to
    GROWN_SAMPLES intervals (measured: 2100 steps without growth, ≈ 750 with), and what
    it reports at the samples inside them is the model's: γ exact (Eqn 6) as in the run
    without growth, the powers their Eqns 11–13 of the reported rates, the cumulative
    integrals non-decreasing, the force within 2e-5 F_max of the run without growth. A
    re-run keeps the steps and repeats the numbers."""
    p = lab[6][0]
    tr = _trial(lab, 6, "ff_150Hz", cut=False)
    sim = hc.Simulator(tr, atol_force=simulation.ATOL_FORCE, rtol_flux=simulation.RTOL_FLUX,
                       samples_per_step=simulation.GROWN_SAMPLES)
    r = sim.run(p)
    r1, _ = _run(p, tr, samples_per_step=1)
    samples = tr.t.size - 1
    assert r1.stats["steps"] >= samples and r.stats["steps"] < 0.6 * samples
    spans = np.diff(sim.backend.step_points)
    assert spans.max() == simulation.GROWN_SAMPLES and np.all(spans >= 1)
    np.testing.assert_allclose(r.gamma, r1.gamma, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.p_act, p.c3 * r.gamma, rtol=1e-12)
    np.testing.assert_allclose(r.p_cb, p.c1 * r.j1 + p.c2 * r.j2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(r.p_tot, r.p_cb + r.p_act, rtol=1e-12)
    for key in ("int_j1", "int_j2", "int_gamma"):
        assert np.all(np.diff(getattr(r, key)) >= 0), key
    assert np.max(np.abs(r.force - r1.force)) / p.F_max <= 2e-5
    again = sim.run(p)
    assert again.stats["steps"] == r.stats["steps"]
    np.testing.assert_array_equal(again.force, r.force)
    np.testing.assert_array_equal(again.int_j1, r.int_j1)


def test_grown_steps_that_miss_the_tolerance_are_split(lab, monkeypatch):
    """Grown without the prediction (every joinable interval joined, up to 4, whatever its
    estimate and drift), the steps whose own estimate, inner samples or drift miss their
    bounds are split into their sample intervals for good, and the run still meets the
    targets against 4×-finer steps (animal 6's 4-Hz sinusoid)."""
    from huxley_casadi.simulation import control, plan

    def everything(joinable, k, drift, max_drift, ratio=None, safety=np.inf):
        return plan.group_intervals(joinable, k, 0 * drift, max_drift)

    monkeypatch.setattr(control, "group_intervals", everything)
    p = lab[6][0]
    tr = _trial(lab, 6, "sin_0.25mm_4Hz_con")
    sim = hc.Simulator(tr, atol_force=simulation.ATOL_FORCE, rtol_flux=simulation.RTOL_FLUX,
                       samples_per_step=4)
    r = sim.run(p)
    assert sim.backend.no_join.sum() > 50
    ref, _ = _run(p, tr, substeps=4 * sim.substeps, samples_per_step=1)
    assert np.max(np.abs(r.force - ref.force)) / p.F_max <= 5e-5
    for key in ("int_j1", "int_j2"):
        assert abs(getattr(r, key)[-1] / getattr(ref, key)[-1] - 1) <= 2e-3, key


def test_sensitivities_after_a_grown_run(lab):
    """A controlled simulator whose plain run grew its steps still gives the sensitivity
    passes their steps of one sample and their own multi-sample plan, checked against
    that run: the force there within MERGE_FORCE_TOL of it (measured 1.8e-4 F_max)."""
    p = lab[6][0]
    tr = _trial(lab, 6, "met_0.25mm_2Hz_ecc")
    sim = hc.Simulator(tr, atol_force=simulation.ATOL_FORCE, rtol_flux=simulation.RTOL_FLUX,
                       samples_per_step=2)
    r = sim.run(p)
    assert r.stats["steps"] < tr.t.size - 1
    F, dF = sim.sensitivities(p, ("g2",))
    assert F.shape == r.force.shape and dF.shape == (F.size, 1)
    assert np.max(np.abs(F - r.force)) / p.F_max <= simulation.MERGE_FORCE_TOL
