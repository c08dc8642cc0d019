"""Simulation of the DAE (docs/model.md §6) with both integrators."""
import warnings

import numpy as np
import pytest

import huxley_casadi as hc
from huxley_casadi import elements
from huxley_casadi.io import load_animals
from huxley_casadi.simulation import EDGE_TOL, RESIDUAL_TOL

from conftest import isometric_trial, sinusoid_trial
from test_cli import SHIPPED

P1 = hc.Parameters.virtual_animal(1)


@pytest.fixture(scope="module")
def trials():
    return {
        "con": sinusoid_trial(P1, 0.5e-3, 2.0, 5, "con"),
        "ecc": sinusoid_trial(P1, 0.5e-3, 2.0, 5, "ecc"),
        "short": isometric_trial(P1, offset=-1.0e-3),      # SEE slack at rest
        "long": isometric_trial(P1, offset=0.75e-3),
        "ff150": isometric_trial(P1, rate=150.0, train=0.5),
    }


@pytest.mark.parametrize("name", ["con", "ecc", "short", "long", "ff150"])
@pytest.mark.parametrize("k", [1, 5, 6])
def test_collocation_force_balance_residual_below_1e8(trials, name, k):
    p = hc.Parameters.virtual_animal(k)
    r = hc.simulate(p, trials[name])
    assert r.max_residual <= RESIDUAL_TOL * p.F_max
    assert np.all(np.isfinite(r.force))
    # the moving window keeps its edges empty (here: well below the warning's EDGE_TOL)
    assert r.n_edge.max() <= 1e-5


def test_the_edge_warning_fires_where_the_window_costs_force_accuracy():
    """Animal 5 (slow detachment, g3 = 130 s⁻¹) on its 3-Hz eccentric sinusoid: the
    default window [-1, 5.5] h holds the force within 5.5e-5 F_max of a wider one and does
    not warn (it did with EDGE_TOL = 1e-5: attached fraction 1.7e-5 at its edge); the window
    [-1, 4.5] h, 1e-3 F_max off (docs/numerics.md, grid convergence), does."""
    P = hc.Parameters.virtual_animal(5)
    tr = next(t for t in load_animals(SHIPPED)[5].trials if t.name == "sin_0.50mm_3Hz_ecc")
    runs = {}
    for x_hi in (4.5, 5.5, 7.5):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            runs[x_hi] = hc.simulate(P, tr, x_hi=x_hi, jit=False)
        edge = [w for w in caught if "edge of the bond-length grid" in str(w.message)]
        assert bool(edge) == (x_hi == 4.5), (x_hi, runs[x_hi].n_edge.max())
    err = {x: np.max(np.abs(runs[x].force - runs[7.5].force)) / P.F_max for x in (4.5, 5.5)}
    assert err[5.5] < 1e-4 < 3e-4 < err[4.5]
    assert runs[5.5].n_edge.max() > 1e-5 and runs[4.5].n_edge.max() > EDGE_TOL


def test_idas_and_collocation_agree(trials):
    """Two discretisations: moving window + Radau IIA against a fixed covering grid + BDF."""
    for name in ("ecc", "short"):
        tr = trials[name]
        if name == "ecc":   # one cycle keeps IDAS fast enough for the suite
            tr = sinusoid_trial(P1, 0.5e-3, 2.0, 5, "ecc", cycles=1)
        rc = hc.simulate(P1, tr, "collocation")
        ri = hc.simulate(P1, tr, "idas")
        assert ri.max_residual <= RESIDUAL_TOL * P1.F_max
        # l̃_CE is re-solved at the outputs; the correction must stay inside IDAS's own
        # tolerance on it (reltol 1e-7), else IDAS's trajectory itself would be suspect
        assert 0 <= ri.stats["max_dz_polish"] < 1e-7
        err = np.max(np.abs(rc.force - ri.force)) / P1.F_max
        assert err < 1e-3, f"{name}: IDAS vs collocation {err:.2e} F_max"
        assert ri.n_states > 4 * rc.n_states     # the fixed grid covers the excursion


def test_fused_tetanus_at_optimum_gives_f_max():
    """Continuous stimulation: γ → 1, q → 1, l_CE → l_CE,opt, F_SEE → F_max (docs/model.md §4, §5)."""
    t = np.arange(0, 1.6 + 1e-12, 1 / 2000.0)
    pulses = np.arange(0.1, 1.6, 0.004)         # 4-ms blocks back to back: stim = 1
    tr = hc.Trial(t=t, l_mtc=np.full_like(t, P1.l_mtc_opt), pulse_times=pulses, name="fused")
    r = hc.simulate(P1, tr)
    assert r.gamma[-1] == pytest.approx(1.0, abs=1e-6)
    assert r.q[-1] == pytest.approx(1.0, abs=1e-6)
    assert r.force[-1] / P1.F_max == pytest.approx(1.0, abs=1e-9)
    assert r.l_ce[-1] / P1.l_ce_opt == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("dl", [-1e-3, 0.37e-3, 0.75e-3])
def test_fused_isometric_plateau_is_q_f_isom_f_max_whatever_g2(dl):
    """At the steady isometric state n = q f_isom f/(f+g), so Eqn 10 with M₀ summed at the
    points' current phase gives F_CE = q f_isom F_max exactly, at any CE length and for any
    g2. With M₀ of a fixed lattice both failed by up to 5e-4 F_max (the sub-cell phase;
    docs/identification.md §5)."""
    t = np.arange(0, 1.6 + 1e-12, 1 / 2000.0)
    pulses = np.arange(0.1, 1.6, 0.004)
    plateau = []
    for g2 in (16000.0, 54000.0):
        P = P1.replace(g2=g2)
        tr = hc.Trial(t=t, l_mtc=np.full_like(t, P.l_mtc_opt + dl), pulse_times=pulses,
                      name="fused")
        r = hc.simulate(P, tr)
        fiso = elements.f_isom(r.l_ce[-1], P.l_ce_opt, P.width)
        assert r.f_ce[-1] / (P.F_max * r.q[-1] * fiso) == pytest.approx(1.0, abs=1e-9)
        plateau.append(r.force[-1] / P.F_max)
    assert plateau[1] == pytest.approx(plateau[0], abs=1e-9)


def test_rest_state_is_passive_and_consistent(trials):
    r = hc.simulate(P1, trials["long"])
    f_reg = elements.reg_force(r.l_ce[0], P1.F_max, P1.l_ce_opt, P1.eps_reg)
    assert r.force[0] == pytest.approx(r.f_pee[0] + f_reg, rel=1e-12)    # F_SEE = F_PEE + F_reg
    assert r.f_ce[0] == 0.0
    assert abs(r.residual[0]) <= RESIDUAL_TOL * P1.F_max
    short = hc.simulate(P1, trials["short"])
    assert short.force[0] == 0.0 and short.l_ce[0] == pytest.approx(P1.l_ce_opt, rel=1e-9)


def test_energetics_outputs(trials):
    p = P1.replace(c1=0.4, c2=0.1, c3=50.0)
    r = hc.simulate(p, trials["con"])
    assert np.all(r.j1 >= -1e-12) and np.all(r.j2 >= -1e-12)
    assert np.allclose(r.p_cb, p.c1 * r.j1 + p.c2 * r.j2, rtol=1e-12, atol=1e-12)
    assert np.allclose(r.p_act, p.c3 * r.gamma, rtol=1e-12)
    assert np.allclose(r.p_tot, r.p_cb + r.p_act, rtol=1e-12)
    assert r.j1.max() > 0 and r.j2.max() > 0


def test_blebbistatin_removes_cross_bridge_force(trials):
    tr = trials["con"]
    bleb = hc.Trial(t=tr.t, l_mtc=tr.l_mtc, pulse_times=tr.pulse_times, name="bleb",
                    blebbistatin=True)
    r0, rb = hc.simulate(P1, tr), hc.simulate(P1, bleb)
    assert np.max(np.abs(rb.f_ce)) < 1e-12 and np.max(rb.j1 + rb.j2) < 1e-12
    assert np.allclose(rb.force, rb.f_pee, atol=2e-5 * P1.F_max)
    assert np.allclose(rb.gamma, r0.gamma, atol=1e-12)      # activation unaffected


def test_fast_and_robust_newton_give_the_same_step(trials):
    tr = sinusoid_trial(P1, 0.25e-3, 3.0, 5, "ecc", cycles=1)
    sf = hc.Simulator(tr, newton="unrolled")
    fast = sf.run(P1)
    sr = hc.Simulator(tr, newton="rootfinder")
    sr.backend.set_substeps(sf.substeps)  # the same (adaptively refined) time grid
    robust = sr.run(P1)
    assert np.array_equal(sr.substeps, sf.substeps)
    assert fast.stats["newton"] == "unrolled" and robust.stats["newton"] == "rootfinder"
    assert np.max(np.abs(fast.force - robust.force)) < 1e-9 * P1.F_max


def test_a_failed_robust_step_is_in_its_output_not_on_the_console(trials, capfd):
    """A state that makes the rootfinder fail (NaN) gives a non-finite Newton residual,
    which the simulator checks, and no CasADi warning line on stdout or stderr."""
    sim = hc.Simulator(trials["con"], newton="rootfinder")
    step = sim.stepper.step
    X = np.full(step.size1_in(0), np.nan)
    capfd.readouterr()
    Xf, y = step(X, sim.Ustep[:, 0], P1.to_vector())
    out, err = capfd.readouterr()
    nres = float(np.asarray(y).ravel()[sim.stepper.output_names.index("newton_res")])
    assert not np.isfinite(nres) or nres > RESIDUAL_TOL
    assert "WARNING" not in out + err


def test_other_sigma_falls_back_to_robust_stepper():
    tr = sinusoid_trial(P1, 0.1e-3, 4.0, 4, "con", cycles=1)
    r = hc.Simulator(tr).run(P1.replace(sigma=0.06))
    assert r.stats["newton"] == "rootfinder" and "fallback" in r.stats
    assert r.max_residual <= RESIDUAL_TOL * P1.F_max


def test_a_run_after_a_robust_fallback_tries_the_fast_stepper_again():
    """A trial that needed the robust stepper at some parameter values (here: another σ)
    is stepped by the fast one again at the next values it suits: the robust stepper runs
    in CasADi's virtual machine, and a fit whose far start needed it once paid that at
    every later evaluation, with finite-difference gradients."""
    tr = sinusoid_trial(P1, 0.1e-3, 4.0, 4, "con", cycles=1)
    sim = hc.Simulator(tr)
    assert sim.run(P1.replace(sigma=0.06)).stats["newton"] == "rootfinder"
    r = sim.run(P1)
    assert r.stats["newton"] == "unrolled" and "fallback" not in r.stats
    assert r.max_residual <= RESIDUAL_TOL * P1.F_max
    assert sim.sensitivities(P1, ("f1",))[1].shape == (tr.t.size, 1)   # no SimulationError


def test_simulator_reruns_without_rebuilding(trials):
    sim = hc.Simulator(trials["con"])
    a = sim.run(P1)
    b = sim.run(P1.replace(f1=2 * P1.f1))
    assert sim.run(P1).force.tolist() == a.force.tolist()
    assert np.max(np.abs(a.force - b.force)) > 0.01 * P1.F_max


def test_chunked_trajectory_is_the_whole_trial_in_one_mapaccum(trials, monkeypatch):
    """The compiled trajectory runs in chunks of steps.CHUNK_STEPS steps (bounded buffers): the
    forces and sensitivities must be those of one mapaccum over the trial, to the bit,
    including chunks that end mid-trial and a short last chunk."""
    from huxley_casadi import simulation
    tr = trials["ff150"]

    def run(chunk):
        monkeypatch.setattr(simulation.steps, "CHUNK_STEPS", chunk)
        sim = hc.Simulator(tr)
        return sim.run(P1), sim.sensitivities(P1, hc.DYNAMIC), sim.grid.size - 1

    whole, (f_w, J_w), n = run(10**9)
    chunked, (f_c, J_c), n_c = run(97)
    assert n == n_c and n > 3 * 97 and n % 97     # several chunks and a short last one
    assert chunked.force.tolist() == whole.force.tolist()
    assert chunked.l_ce.tolist() == whole.l_ce.tolist()
    assert f_c.tolist() == f_w.tolist() and J_c.tolist() == J_w.tolist()


def test_an_unknown_step_layout_is_refused(trials):
    with pytest.raises(ValueError, match="layout"):
        hc.Simulator(trials["con"], layout="fused")


def _largest_c_function(fun) -> int:
    """Lines of the longest function in ``fun``'s generated C."""
    import casadi as ca
    from huxley_casadi.jit import longest_function
    cg = ca.CodeGenerator("step_code", {"with_header": False})
    cg.add(fun)
    return longest_function(cg.dump())


def test_split_sensitivity_step_equals_the_fused_one(trials, monkeypatch):
    """In the unrolled layout (``Simulator(..., layout="unrolled")``), fine grids get
    the sensitivity step split into smaller functions (less compiler time and memory);
    forced onto the default grid, it must give the fused step's numbers over steps with
    stimulation, and its longest C function must be much shorter."""
    from huxley_casadi import collocation
    sim = hc.Simulator(trials["con"], layout="unrolled")
    st = sim.sens_stepper
    assert type(st) is collocation.RadauStepper and type(sim.stepper) is collocation.RadauStepper
    assert st.N <= collocation.SENS_FUSE_POINTS          # the default grid stays fused
    theta = ("f1", "g2", "tau_act", "kappa")             # two groups: 3 and 1 directions
    fused = st.sensitivity_step(theta)
    monkeypatch.setattr(collocation, "SENS_FUSE_POINTS", 0)
    split = st.sensitivity_step(theta)
    z0, g0 = sim.initial_state(P1)
    XS0 = np.concatenate([st.initial_state(z0, g0, P1),
                          sim.backend.initial_sensitivity(P1, z0, theta).ravel(order="F")])
    on = int(np.argmax(sim.Ustep[0] > 0))                # the first stimulated interval
    U = sim.Ustep[:, :on + 40]
    a = [np.asarray(v) for v in fused.mapaccum(U.shape[1])(XS0, U, P1.to_vector())]
    b = [np.asarray(v) for v in split.mapaccum(U.shape[1])(XS0, U, P1.to_vector())]
    dF = a[1][len(st.output_names):, on:]
    assert np.max(np.abs(dF)) > 0                        # the sensitivities are not trivial
    for x, y in zip(a, b):
        assert np.max(np.abs(x - y)) <= 1e-12 * np.max(np.abs(x))
    assert _largest_c_function(split) < 0.6 * _largest_c_function(fused)


# -- sensitivities against central finite differences ---------------------------------------
def _fd(sim, p, name, rel=1e-6):
    v = getattr(p, name)
    h = rel * v
    return (sim.run(p.replace(**{name: v + h})).force
            - sim.run(p.replace(**{name: v - h})).force) / (2 * h)


def test_collocation_sensitivities_match_finite_differences():
    tr = sinusoid_trial(P1, 0.5e-3, 4.0, 4, "ecc", cycles=1)
    sim = hc.Simulator(tr)
    f, J = sim.sensitivities(P1, hc.DYNAMIC)
    assert np.allclose(f, sim.run(P1).force, rtol=0, atol=1e-14)
    for j, name in enumerate(hc.DYNAMIC):
        fd = _fd(sim, P1, name)
        scale = np.max(np.abs(fd))
        # g2 barely moves the force (|dF/dg2| ~ 1e-10 N s): FD error dominates there
        tol = 1e-4 if name == "g2" else 1e-5
        assert np.max(np.abs(J[:, j] - fd)) <= tol * scale, name


def test_idas_sensitivities_match_finite_differences():
    """CasADi issues #2806/#4063: IDAS sensitivities of outputs that depend on the algebraic
    state. The force depends on l_CE (z): checked against central differences."""
    tr = isometric_trial(P1, rate=100.0, train=0.05, rest=0.02, after=0.03)
    # tight tolerances: differences of adaptive-step runs are otherwise dominated by the
    # error control (a 1e-5 step at reltol 1e-7 gave 2 % noise)
    sim = hc.Simulator(tr, "idas", dxi=0.1, params_for_grid=P1,
                       idas_options=dict(abstol=1e-12, reltol=1e-10))
    names = ("f1", "tau_act")
    f, J = sim.sensitivities(P1, names)
    for j, name in enumerate(names):
        fd = _fd(sim, P1, name, rel=1e-4)
        assert np.max(np.abs(J[:, j] - fd)) <= 1e-5 * np.max(np.abs(fd)), name


# -- grid refinement -----------------------------------------------------------------------
def test_grid_refinement_converges_with_observed_order():
    tr = sinusoid_trial(P1, 0.5e-3, 3.0, 5, "ecc", cycles=1)
    dxis = (0.2, 0.1, 0.05, 0.025)
    forces = {d: hc.Simulator(tr, dxi=d, jit=False).run(P1).force for d in dxis}
    ref = hc.Simulator(tr, dxi=0.0125, jit=False).run(P1).force
    err = np.array([np.max(np.abs(forces[d] - ref)) / P1.F_max for d in dxis])
    ratios = err[:-1] / err[1:]
    order = np.log2(ratios)
    assert np.all(np.diff(err) < 0), err
    assert np.all(order > 1.5), order
    assert err[2] < 1e-3      # the default spacing meets the 0.1 % F_max target


def test_symbolic_outputs_give_the_same_force_and_derivatives():
    """The MX graph of a collocation run (for users building their own NLPs) matches the
    numeric run and the compiled sensitivities."""
    import casadi as ca

    tr = sinusoid_trial(P1, 0.1e-3, 4.0, 4, "con", duration=0.05)   # short: AD in the VM
    sim = hc.Simulator(tr)
    r = sim.run(P1)
    f_sens, J = sim.sensitivities(P1, hc.DYNAMIC)
    theta = ca.MX.sym("theta")
    i = hc.Parameters.NAMES.index("tau_act")
    pv = P1.to_vector()
    p = ca.vertcat(*[theta if k == i else pv[k] for k in range(pv.size)])
    Y = sim.symbolic_outputs(p, P1)
    force = Y[hc.model.HuxleyModel.OUTPUTS.index("force"), :].T
    F = ca.Function("F", [theta], [force, ca.jacobian(force, theta)])
    f_sym, dF = (np.asarray(v).ravel() for v in F(P1.tau_act))
    assert np.allclose(f_sym, r.force, rtol=0, atol=1e-12 * P1.F_max)
    j = hc.DYNAMIC.index("tau_act")
    assert np.allclose(dF, J[:, j], rtol=0, atol=1e-9 * np.max(np.abs(J[:, j])))


def test_substep_grid_is_linspace_per_interval_bit_for_bit():
    """simulation.substep_grid, written over all intervals at once, gives exactly the points
    of one np.linspace per interval (what it replaced; a refined simulator's steps must not
    move by an ulp)."""
    from huxley_casadi.simulation import substep_grid

    rng = np.random.default_rng(3)
    for _ in range(50):
        n = int(rng.integers(2, 2000))
        g = np.cumsum(rng.uniform(1e-4, 1e-3, n)) - 1e-4
        m = rng.choice([1, 1, 1, 2, 3, 4, 7, 16, 512], n - 1)
        ref = np.concatenate([np.linspace(g[i], g[i + 1], k + 1)[:-1] for i, k in enumerate(m)]
                             + [g[-1:]])
        assert np.array_equal(substep_grid(g, m), ref)



def _both_layouts(ref, theta, X0, S0, U, pv, samples=1):
    """(X, S, y) over the steps of ``U`` from (X0, S0) with the unrolled
    (RadauStepper) and the loop (LoopStepper) sensitivity step of ``ref``'s model and
    settings, each packing its state its own way (``sens_state``)."""
    from huxley_casadi.collocation import RadauStepper
    from huxley_casadi.collocation_loop import LoopStepper

    kw = dict(max_shift=ref.max_shift, outputs="force", iterations=ref.iterations,
              chord=ref.chord, samples=samples)
    out = []
    for st in (cls(ref.model, **kw) for cls in (RadauStepper, LoopStepper)):
        traj = st.sensitivity_step(theta).mapaccum("traj", U.shape[1])
        XS, y = traj(st.sens_state(X0, S0), U, pv)
        out.append((*st.split_sens_state(XS, len(theta)), np.asarray(y)))
    return out


def test_the_loop_layout_of_the_sensitivity_step_gives_the_unrolled_steps_numbers():
    """collocation_loop.LoopStepper (the default layout of the one-sample sensitivity
    steps, simulation.DEFAULT_STEP_LAYOUT) computes RadauStepper.sensitivity_step with its
    per-point work in loops: the same states, forces and sensitivities within rounding, on
    300 steps of a concentric sinusoid with a stimulus train (CasADi's virtual machine, no
    compiler). The default grid and a finer one (other pruning runs)."""
    from huxley_casadi import simulation
    from huxley_casadi.collocation_loop import LoopStepper

    p = hc.Parameters.virtual_animal(1)
    tr = sinusoid_trial(p, amplitude=0.5e-3, frequency=2.0, n_pulses=5, phase="con", cycles=1)
    theta = ("f1", "tau_act", "l_see_slack")
    for dxi in (0.05, 0.0375):
        sim = hc.Simulator(tr, dxi=dxi, jit=False)
        sim.run(p)
        ref = sim.stepper
        assert sim.layout == simulation.DEFAULT_STEP_LAYOUT == "loop"
        assert isinstance(sim.sens_stepper, LoopStepper)
        n = 300
        z0, g0 = sim.initial_state(p)
        X0 = ref.initial_state(z0, g0, p)
        S0 = sim.backend.initial_sensitivity(p, z0, theta)
        assert np.max(np.abs(S0)) > 0       # (each layout packs its own way: sens_state)
        U, pv = sim.Ustep[:, :n], p.to_vector()
        (Xa, Sa, ya), (Xb, Sb, yb) = _both_layouts(ref, theta, X0, S0, U, pv)
        assert np.ptp(ya[0]) > 0.05 * p.F_max                 # the force moves in these steps
        assert np.all(np.max(np.abs(ya[-3:]), axis=1) > 0)    # d force/dθ are not zero
        # the force, its derivatives and the state to rounding: the loop layout sums over
        # the points run by run, in another order (measured: at most 1.3e-12 of a row's
        # largest value over these 300 steps); the force-balance and Newton residuals are
        # themselves rounding, so they are bounded absolutely
        names = list(sim.sens_stepper.output_names)
        noise = [names.index("residual"), names.index("newton_res")]
        keep = [i for i in range(ya.shape[0]) if i not in noise]
        scale = np.max(np.abs(ya[keep]), axis=1, keepdims=True)
        assert np.all(np.abs(yb[keep] - ya[keep]) <= 1e-11 * scale)
        assert np.max(np.abs(yb[noise[0]])) <= 1e-10 * p.F_max
        assert np.max(np.abs(yb[noise[1]])) <= 1e-10
        np.testing.assert_allclose(Xb, Xa, rtol=0, atol=1e-11 * np.max(np.abs(Xa)))
        for k in range(len(theta)):
            np.testing.assert_allclose(Sb[:, k], Sa[:, k], rtol=0,
                                       atol=1e-11 * np.max(np.abs(Sa[:, k])))


def _plain_both_layouts(ref, X0, U, pv, outputs="all", samples=1):
    """(X, y) over the steps of ``U`` from X0 with the unrolled (RadauStepper) and the
    loop (LoopStepper) plain step of ``ref``'s model and settings; and the step's output
    names."""
    from huxley_casadi.collocation import RadauStepper
    from huxley_casadi.collocation_loop import LoopStepper

    kw = dict(max_shift=ref.max_shift, outputs=outputs, iterations=ref.iterations,
              chord=ref.chord, samples=samples)
    out = []
    for st in (cls(ref.model, **kw) for cls in (RadauStepper, LoopStepper)):
        X, y = st.step.mapaccum("traj", U.shape[1])(X0, U, pv)
        out.append((np.asarray(X), np.asarray(y)))
    return out, list(st.output_names)


@pytest.mark.parametrize("dxi", [0.05, 0.0375])
@pytest.mark.parametrize("refine_every_step", [False, True])
def test_the_loop_layout_of_the_plain_step_gives_the_unrolled_steps_numbers(
        dxi, refine_every_step, monkeypatch):
    """collocation_loop.LoopStepper.step (the default layout of simulate's steps,
    simulation.DEFAULT_STEP_LAYOUT) computes RadauStepper.step with its per-point work in loops:
    every model output — the energetics too, whose flux split at x_split makes other runs
    of points — and the states within rounding, over the steps of a concentric sinusoid
    up to and into its first stimulus train (CasADi's VM); and with the refinement branch
    (its own Newton iterations over the points) taken on every step (NEWTON_TOL = 0)."""
    from huxley_casadi import collocation, simulation
    from huxley_casadi.collocation_loop import LoopStepper

    if refine_every_step:
        monkeypatch.setattr(collocation, "NEWTON_TOL", 0.0)
    p = hc.Parameters.virtual_animal(1)
    tr = sinusoid_trial(p, amplitude=0.5e-3, frequency=2.0, n_pulses=5, phase="con", cycles=1)
    sim = hc.Simulator(tr, dxi=dxi, jit=False)
    assert sim.layout == simulation.DEFAULT_STEP_LAYOUT == "loop"
    assert isinstance(sim.stepper, LoopStepper)
    ref = sim.stepper
    z0, g0 = sim.initial_state(p)
    X0 = ref.initial_state(z0, g0, p)
    on = int(np.argmax(sim.Ustep[0] > 0))                # the first stimulated interval
    n = on + (25 if refine_every_step else 200)
    ((Xa, ya), (Xb, yb)), names = _plain_both_layouts(ref, X0, sim.Ustep[:, :n], p.to_vector())
    taken = names.index("newton_extra")
    assert np.all(ya[taken] >= 1) == refine_every_step
    np.testing.assert_array_equal(yb[taken], ya[taken])
    for name in ("force", "j1", "j2", "p_tot"):           # they move in these steps
        assert np.ptp(ya[names.index(name)]) > 0.05 * np.max(np.abs(ya[names.index(name)]))
    # every output to rounding (the loop layout sums the points run by run, in another
    # order); the force-balance and Newton residuals are themselves rounding, so they
    # are bounded absolutely
    noise = [names.index("residual"), names.index("newton_res")]
    keep = [i for i in range(taken) if i not in noise]
    scale = np.max(np.abs(ya[keep]), axis=1, keepdims=True)
    assert np.all(np.abs(yb[keep] - ya[keep]) <= 1e-11 * scale)
    assert np.max(np.abs(yb[noise[0]])) <= 1e-10 * p.F_max
    assert np.max(np.abs(yb[noise[1]])) <= 1e-10
    np.testing.assert_allclose(Xb, Xa, rtol=0, atol=1e-11 * np.max(np.abs(Xa)))


def test_the_loop_layouts_refinement_branch_gives_the_unrolled_steps_numbers(monkeypatch):
    """With NEWTON_TOL at 0 every step takes the refinement branch (extra Newton
    iterations, then the post-step again): the loop layout's branch must still give the
    unrolled step's states, sensitivities and outputs."""
    from huxley_casadi import collocation

    monkeypatch.setattr(collocation, "NEWTON_TOL", 0.0)
    p = hc.Parameters.virtual_animal(1)
    tr = sinusoid_trial(p, amplitude=0.5e-3, frequency=2.0, n_pulses=5, phase="con", cycles=1)
    theta = ("g2", "kappa")
    sim = hc.Simulator(tr, jit=False)
    ref = sim.stepper
    z0, g0 = sim.initial_state(p)
    X0, S0 = ref.initial_state(z0, g0, p), sim.backend.initial_sensitivity(p, z0, theta)
    on = int(np.argmax(sim.Ustep[0] > 0))                # the first stimulated interval
    U, pv = sim.Ustep[:, :on + 25], p.to_vector()
    (Xa, Sa, ya), (Xb, Sb, yb) = _both_layouts(ref, theta, X0, S0, U, pv)
    taken = list(sim.sens_stepper.output_names).index("newton_res") + 1
    assert np.all(ya[taken] >= 1) and np.array_equal(ya[taken], yb[taken])   # every step refined
    assert np.max(np.abs(ya[taken + 1:])) > 0                                 # d force/dθ
    np.testing.assert_allclose(yb[0], ya[0], rtol=0, atol=1e-11 * np.max(np.abs(ya[0])))
    for k in range(len(theta)):
        np.testing.assert_allclose(yb[taken + 1 + k], ya[taken + 1 + k], rtol=0,
                                   atol=1e-11 * np.max(np.abs(ya[taken + 1 + k])))
        np.testing.assert_allclose(Sb[:, k], Sa[:, k], rtol=0,
                                   atol=1e-11 * np.max(np.abs(Sa[:, k])))
    np.testing.assert_allclose(Xb, Xa, rtol=0, atol=1e-11 * np.max(np.abs(Xa)))
