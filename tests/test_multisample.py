"""Collocation steps over several samples in the sensitivity passes (Simulator option
``samples_per_step``; docs/numerics.md, "Steps over several samples").

Run in CasADi's VM (jit=False): the multi-sample sensitivity steps are not among the
functions the test session compiles, and the VM gives the same numbers. They are laid out
in loops (collocation_loop.LoopStepper, the default layout); one test compares them with
the unrolled layout.
"""
import numpy as np
import pytest

import huxley_casadi as hc
from huxley_casadi import simulation
from huxley_casadi.collocation import RadauStepper
from huxley_casadi.estimation import LeastSquaresProblem
from huxley_casadi.simulation import MAX_DRIFT, MERGE_FORCE_TOL

from conftest import isometric_trial, sinusoid_trial

P1 = hc.Parameters.virtual_animal(1)


@pytest.fixture(scope="module")
def ecc():
    return sinusoid_trial(P1, 0.5e-3, 4.0, 4, "ecc", cycles=1)


@pytest.fixture(scope="module")
def pair(ecc):
    """(one step per sample, two samples per step): force and sensitivities."""
    one = hc.Simulator(ecc, jit=False)
    two = hc.Simulator(ecc, jit=False, samples_per_step=2)
    return one, one.sensitivities(P1), two, two.sensitivities(P1)


def test_two_samples_per_step_keep_the_force(pair):
    one, (F1, J1), two, (F2, J2) = pair
    assert F2.shape == F1.shape and J2.shape == J1.shape
    # fast motion (4 Hz): where one step per sample already needs substeps, or two samples
    # would move the material points farther than MAX_DRIFT, steps stay short
    n1, n2 = one.grid.size - 1, two.backend.plan.steps["n_steps"]
    assert n2 < n1, (n1, n2)
    # the steps are checked against one step per sample at the first evaluation
    err = np.max(np.abs(F2 - F1)) / P1.F_max
    assert err <= MERGE_FORCE_TOL, f"{err:.2e} F_max"
    assert F2[0] == F1[0]                       # the rest state is shared


def test_slow_motion_takes_about_half_the_steps():
    tr = sinusoid_trial(P1, 0.5e-3, 2.0, 5, "con", duration=0.25)
    sim = hc.Simulator(tr, jit=False, samples_per_step=2)
    F2, _ = sim.sensitivities(P1)
    F1, _ = hc.Simulator(tr, jit=False).sensitivities(P1)
    n_samples = tr.t.size - 1
    assert sim.backend.plan.steps["n_steps"] < 0.55 * n_samples
    assert np.max(np.abs(F2 - F1)) / P1.F_max <= MERGE_FORCE_TOL


def test_multisample_sensitivities_are_the_derivatives_of_its_force(pair):
    """The gradient of a fit must be that of the cost it minimises: the multi-sample force
    differentiated by central differences (the steps fixed), against its sensitivities."""
    *_, two, (F2, J2) = pair
    for j, name in enumerate(hc.DYNAMIC):
        v = getattr(P1, name)
        h = 1e-6 * v
        fp = two.sensitivities(P1.replace(**{name: v + h}))[0]
        fm = two.sensitivities(P1.replace(**{name: v - h}))[0]
        fd = (fp - fm) / (2 * h)
        scale = np.max(np.abs(fd))
        tol = 1e-4 if name == "g2" else 1e-5      # as for one step per sample
        assert np.max(np.abs(J2[:, j] - fd)) <= tol * scale, name


@pytest.mark.parametrize("refine_every_step", [False, True])
def test_the_loop_layout_of_a_multisample_step_gives_the_unrolled_steps_numbers(
        pair, monkeypatch, refine_every_step):
    """The steps over two samples of the default (loop) layout compute
    RadauStepper.sensitivity_step's numbers: forces at the steps' ends and inside them,
    their sensitivities, the states and theirs, within rounding — on the steps of the
    fixture's eccentric trial, and with the refinement branch taken on every step
    (NEWTON_TOL = 0)."""
    from huxley_casadi import collocation
    from huxley_casadi.collocation_loop import LoopStepper

    from test_simulation import _both_layouts

    if refine_every_step:
        monkeypatch.setattr(collocation, "NEWTON_TOL", 0.0)
    *_, two, _ = pair
    assert isinstance(two.sens_stepper, LoopStepper) and two.sens_stepper.samples == 2
    theta = ("f1", "g2", "tau_act", "l_see_slack")
    n = 120
    U, pv = two.backend.plan.steps["U"][:, :n], P1.to_vector()
    assert np.sum(U[len(collocation.U_NAMES)] > 0) > n // 2      # most steps span two samples
    z0, g0 = two.initial_state(P1)
    X0 = two.stepper.initial_state(z0, g0, P1)
    S0 = two.backend.initial_sensitivity(P1, z0, theta)
    (Xa, Sa, ya), (Xb, Sb, yb) = _both_layouts(two.stepper, theta, X0, S0, U, pv, samples=2)
    names = list(two.sens_stepper.output_names)
    assert names[3] == "force1"
    taken = names.index("newton_extra")
    assert np.all(ya[taken] >= 1) == refine_every_step
    np.testing.assert_array_equal(yb[taken], ya[taken])
    dF = list(range(taken + 1, ya.shape[0]))
    assert len(dF) == 2 * len(theta) and np.all(np.max(np.abs(ya[dF]), axis=1) > 0)
    for i in [0, 3] + dF:                        # the two forces and d force/dθ
        np.testing.assert_allclose(yb[i], ya[i], rtol=0, atol=1e-11 * np.max(np.abs(ya[i])))
    np.testing.assert_allclose(Xb, Xa, rtol=0, atol=1e-11 * np.max(np.abs(Xa)))
    for k in range(len(theta)):
        np.testing.assert_allclose(Sb[:, k], Sa[:, k], rtol=0,
                                   atol=1e-11 * np.max(np.abs(Sa[:, k])))


def test_the_loop_layout_of_a_plain_multisample_step_gives_the_unrolled_steps_numbers(pair):
    """The plain step with force outputs over two samples (LoopStepper.step, whose end
    rate of l̃_CE comes from the points' sums) gives the unrolled step's forces at the
    steps' ends and inside them, and its states, within rounding, over the fixture's
    eccentric trial."""
    from test_simulation import _plain_both_layouts

    *_, two, _ = pair
    U, pv = two.backend.plan.steps["U"], P1.to_vector()              # the whole trial
    z0, g0 = two.initial_state(P1)
    X0 = two.stepper.initial_state(z0, g0, P1)
    ((Xa, ya), (Xb, yb)), names = _plain_both_layouts(two.stepper, X0, U, pv, "force", 2)
    assert names[:4] == ["force", "residual", "n_edge", "force1"]
    assert np.ptp(ya[0]) > 0.05 * P1.F_max
    taken = names.index("newton_extra")
    np.testing.assert_array_equal(yb[taken], ya[taken])
    for i in (0, 3):
        np.testing.assert_allclose(yb[i], ya[i], rtol=0, atol=1e-11 * np.max(np.abs(ya[i])))
    np.testing.assert_allclose(Xb, Xa, rtol=0, atol=1e-11 * np.max(np.abs(Xa)))


def test_multisample_steps_end_at_every_stimulus_edge_and_bound_the_drift(pair, ecc):
    *_, two, _ = pair
    m = two.backend.plan.steps
    U = m["U"]
    assert np.all(U[2] > 0)
    t_end = ecc.t[0] + np.cumsum(U[2])
    t_start = t_end - U[2]
    edges = ecc.stimulus_intervals(two.pulse_width).ravel()
    for a, b in zip(t_start, t_end):
        assert not np.any((edges > a + 1e-12) & (edges < b - 1e-12))
    # every sample but the first is a step's end or inside a step, at most one inside
    assert np.all(m["step_of"][two.base_index[1:]] >= 0)
    assert set(m["slot"][two.base_index[1:]]) <= {0, 1}
    # the drift over each step of the last pass stays within the bound
    z0, _ = two.initial_state(P1)
    st = two.sens_stepper
    _, z_end = simulation._run_chunked(
        lambda n: simulation._Buffered(st.step.mapaccum("t", n, [0], [0])),
        st.initial_state(z0, P1.gamma_rest, P1), U, P1.to_vector(), two.model.N + 1)
    drift = np.abs(np.diff(np.concatenate([[z0], z_end]))) * P1.s_opt / (2 * P1.h)
    assert drift.max() <= MAX_DRIFT


def test_a_failed_multisample_step_is_split(monkeypatch):
    """Four samples per step at a tetanus onset: the step that does not converge is split
    into steps of one sample, and the pass succeeds. (The accuracy check is switched off:
    it would split steps too.)"""
    monkeypatch.setattr(simulation.plan, "MERGE_FORCE_TOL", np.inf)
    tr = isometric_trial(P1, rate=10.0, train=0.2, rest=0.1, after=0.05)
    calls = []
    split = simulation.MergePlan.split

    def spy(self, bad):
        calls.append(int(bad.sum()))
        return split(self, bad)

    monkeypatch.setattr(simulation.MergePlan, "split", spy)
    sim = hc.Simulator(tr, jit=False, samples_per_step=4)
    F4, _ = sim.sensitivities(P1)
    assert max(calls) > 0
    F1, _ = hc.Simulator(tr, jit=False).sensitivities(P1)
    assert np.max(np.abs(F4 - F1)) / P1.F_max < 1e-3    # (unchecked: 4 samples per step)


def test_bad_samples_per_step_is_refused(ecc):
    with pytest.raises(ValueError, match="samples_per_step"):
        hc.Simulator(ecc, samples_per_step=0)
    with pytest.raises(ValueError, match="samples_per_step"):
        hc.Simulator(ecc, samples_per_step=1.5)
    stepper = simulation._stepper(hc.BondGrid().n_points, 0.05, -1.0, 63, "unrolled")
    with pytest.raises(ValueError, match="force outputs only"):
        RadauStepper(stepper.model, outputs="all", samples=2)


def test_samples_per_step_enters_the_checkpoint_key_only_when_set(ecc):
    from huxley_casadi.problems import dynamic

    tr = hc.Trial(t=ecc.t, l_mtc=ecc.l_mtc, pulse_times=ecc.pulse_times, name="sin_x",
                  kind="sinusoid", force=np.zeros_like(ecc.t))
    a = dynamic.prepare([tr], P1, animal=1)
    b = dynamic.prepare([tr], P1, animal=1, samples_per_step=1)
    c = dynamic.prepare([tr], P1, animal=1, samples_per_step=2)
    assert a.key == b.key != c.key
    with pytest.raises(ValueError, match="samples_per_step"):
        LeastSquaresProblem(**{**a.__dict__, "samples_per_step": 0})


@pytest.fixture
def vm_simulators(monkeypatch):
    """estimation.simulator builds VM simulators (no compiled multi-sample step)."""
    from functools import partial

    from huxley_casadi import estimation
    from huxley_casadi.estimation import problem

    estimation.clear_simulators()
    monkeypatch.setattr(problem, "Simulator", partial(hc.Simulator, jit=False))
    yield estimation
    estimation.clear_simulators()


def test_fit_evaluations_use_one_discretisation(vm_simulators, ecc):
    """With several samples per step the cost IPOPT's line search sees is that of the
    multi-sample passes (not of plain runs), and the gradient is its derivative."""
    from huxley_casadi.problems import dynamic

    est = vm_simulators
    F = hc.Simulator(ecc, jit=False).run(P1).force
    noisy = F + np.random.default_rng(3).normal(0.0, 0.003 * P1.F_max, F.size)
    tr = hc.Trial(t=ecc.t, l_mtc=ecc.l_mtc, pulse_times=ecc.pulse_times, force=noisy,
                  name="sin_0.50mm_4Hz_ecc", kind="sinusoid")
    pb = dynamic.prepare([tr], P1, animal="test", samples_per_step=2)
    z = pb.space.to_z({n: getattr(P1, n) for n in hc.DYNAMIC}) + np.log(
        [1.1, 0.9, 1.1, 1.05, 0.95, 1.1])
    ev = est.Evaluator(pb)
    e = ev(z)
    assert e.ok and not e.fd_trials
    fresh = est.Evaluator(pb)
    assert np.array_equal(fresh(z, jacobian=False).r, e.r)
    assert fresh.stats["n_value"] == 0        # (it was a full evaluation)
    g = e.J.T @ e.r
    h = 1e-5
    fd = np.array([(ev.cost(z + h * d) - ev.cost(z - h * d)) / (2 * h) for d in np.eye(z.size)])
    assert np.allclose(g, fd, rtol=2e-5, atol=1e-7 * np.abs(g).max()), (g, fd)
