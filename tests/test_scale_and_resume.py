"""Checks that hold at every force scale (the force-balance residual relative to F_max, an
implausible F_max refused at the input), and fits whose numbers do not depend on what the
process ran before: a reset simulator is a new one, and a fit resumed from a checkpoint
repeats an uninterrupted one bit for bit."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import huxley_casadi as hc
from huxley_casadi import estimation as est
from huxley_casadi.problems import dynamic as dynamic_problem
from huxley_casadi.simulation import RESIDUAL_TOL, SimulationError
from huxley_casadi.simulation.result import verify
from huxley_casadi.simulation.simulator import F_MAX_RANGE

from conftest import isometric_trial, sinusoid_trial

P1 = hc.Parameters.virtual_animal(1)


@pytest.fixture(scope="module")
def iso():
    return isometric_trial(P1, offset=0.0, rate=50.0, train=0.1, rest=0.05, after=0.1,
                           name="iso_short")


# -- the force scale ----------------------------------------------------------------------
@pytest.mark.parametrize("F_max", [1e12, 1e-300, 1.01 * F_MAX_RANGE[1], 0.99 * F_MAX_RANGE[0]])
def test_an_implausible_F_max_is_refused_naming_it_and_its_range(iso, F_max):
    """The model is scale-free in F_max, so F_max = 1e12 N ran (a residual of 7 N, 7e-12
    F_max) and F_max = 1e-300 N ran too (an RMSE_rel of 1e171 %), unflagged."""
    P = P1.replace(F_max=F_max)
    sim = hc.Simulator(iso)
    for call in (lambda: sim.run(P), lambda: sim.sensitivities(P, ("g3",)),
                 lambda: hc.simulate(P, iso)):
        with pytest.raises(ValueError, match=r"F_max = .* N is not a plausible .*"
                                             r"\(expected 1e-09 to 1e\+06 N\)") as e:
            call()
        assert "\n" not in str(e.value)


def test_the_ends_of_the_plausible_range_run_with_the_same_relative_numbers(iso):
    """Inside the range nothing changes: the relative force and residual are those of the
    animal's own F_max."""
    ref = hc.simulate(P1, iso)
    for F_max in F_MAX_RANGE:
        r = hc.simulate(P1.replace(F_max=F_max), iso)
        assert r.max_residual <= RESIDUAL_TOL * F_max
        np.testing.assert_allclose(r.force / F_max, ref.force / P1.F_max, rtol=1e-9,
                                   atol=1e-12)


@pytest.mark.parametrize("F_max", [F_MAX_RANGE[0], P1.F_max, F_MAX_RANGE[1]])
def test_the_residual_check_is_relative_and_fails_on_nan(iso, F_max):
    """The force-balance residual is held to RESIDUAL_TOL × F_max at every scale, and a
    residual that is not a number fails the check (it passed: NaN > tol is False)."""
    P = P1.replace(F_max=F_max)
    r = hc.simulate(P, iso)
    i = r.t.size // 2
    for value, fails in ((0.5 * RESIDUAL_TOL * F_max, False), (2 * RESIDUAL_TOL * F_max, True),
                         (np.nan, True), (np.inf, True)):
        bad = dataclasses.replace(r, residual=r.residual.copy())
        bad.residual[i] = value
        if fails:
            with pytest.raises(SimulationError, match=r"solve failed at t = 0\.125 s .*F_max"):
                verify(bad, P)
        else:
            verify(bad, P)


# -- re-used simulators -------------------------------------------------------------------
#: far-off values: a compliant SEE and fast activation refine the eccentric trial's steps
def _far(P):
    return P.replace(tau_act=0.2 * P.tau_act, f1=0.2 * P.f1, g3=0.2 * P.g3)


@pytest.fixture(scope="module")
def data():
    """A concentric and an eccentric 4-Hz cycle and a 50-Hz train, with the forces of the
    truth (animal 1) plus seeded noise of 0.3 % F_max."""
    P, rng = P1, np.random.default_rng(3)
    trs = [sinusoid_trial(P, amplitude=0.25e-3, frequency=4.0, n_pulses=4, phase="con", cycles=1),
           sinusoid_trial(P, amplitude=0.25e-3, frequency=4.0, n_pulses=4, phase="ecc", cycles=1),
           isometric_trial(P, offset=0.0, rate=50.0, train=0.1, rest=0.05, after=0.2,
                           name="ff_050Hz")]
    out = []
    for tr, kind in zip(trs, ["sinusoid", "sinusoid", "force_frequency"]):
        F = hc.Simulator(tr).run(P).force + rng.normal(0.0, 0.003 * P.F_max, tr.t.size)
        out.append(hc.Trial(t=tr.t, l_mtc=tr.l_mtc, pulse_times=tr.pulse_times, force=F,
                            name=tr.name, kind=kind))
    return out


def test_a_reset_simulator_computes_what_a_new_one_computes(data):
    ecc = data[1]
    used = hc.Simulator(ecc)
    used.run(_far(P1))
    new = hc.Simulator(ecc)
    a = new.run(P1)
    refined = int(used.substeps.sum())
    assert refined > int(new.substeps.sum())
    b = used.reset().run(P1)
    assert np.array_equal(used.substeps, new.substeps)
    np.testing.assert_array_equal(a.force, b.force)
    np.testing.assert_array_equal(a.residual, b.residual)
    (Fa, dFa), (Fb, dFb) = (s.reset().sensitivities(P1, ("g3", "tau_act"))
                            for s in (hc.Simulator(ecc), used))
    np.testing.assert_array_equal(Fa, Fb)
    np.testing.assert_array_equal(dFa, dFb)


def test_the_process_simulator_is_reset_whenever_it_is_taken(data):
    ecc = data[1]
    est.clear_simulators()
    sim = est.simulator(ecc, "collocation", P1.pulse_width)
    base = int(sim.substeps.sum())
    sim.run(_far(P1))
    assert int(sim.substeps.sum()) > base
    again = est.simulator(ecc, "collocation", P1.pulse_width)
    assert again is sim and int(again.substeps.sum()) == base and not again.backend.settled
    est.clear_simulators()


def _comparable(res: est.FitResult) -> dict:
    """A fit's result without its clocks."""
    d = res.to_dict()
    d.pop("wall_time")
    for s in d["starts"]:
        for k in ("wall_time", "eval_time", "sim_time"):
            s.pop(k)
    return d


def test_a_resumed_fit_repeats_an_uninterrupted_one_bit_for_bit(tmp_path, data):
    """Two starts: a far one, whose iterations refine the eccentric trial's steps, and a
    near one. Straight, the near start ran on simulators the far one had refined; resumed
    (the far start from the checkpoint, the near one in a new process, or after other
    simulations in this one), it did not, and the values differed. Now every start takes
    reset simulators: the results are equal to the last bit. With every start from the
    checkpoint, the summary evaluates the Jacobian at the optimum again: everything but the
    identifiability is still equal to the last bit, and that is the start's own where the
    start ran in this process, within 1e-6 where it did not (measured: 1.6e-7 in σ,
    3.2e-7 in the Fisher information, 5.7e-7 in the standard errors)."""
    pb = dataclasses.replace(dynamic_problem.prepare(data, P1, animal="test"),
                             ipopt={"max_iter": 7, "tol": 1e-4})
    z_true = pb.space.to_z({n: getattr(P1, n) for n in hc.DYNAMIC})
    far = pb.space.to_z({n: getattr(_far(P1), n) for n in hc.DYNAMIC})
    starts = np.array([far, z_true + np.log([1.1, 0.9, 1.1, 0.9, 1.1, 1.1])])

    est.clear_simulators()
    straight = est.fit(pb, starts)
    assert straight.best_index == 1 and straight.starts[1].accepted
    expected = _comparable(straight)

    first = tmp_path / "first.json"
    est.clear_simulators()
    est.run_starts(pb, starts[:1], checkpoint=est.Checkpoint(first))   # (interrupted)
    assert list(est.Checkpoint(first).data["problems"][pb.key]["starts"]) == ["0"]
    for history in ("new process", "other simulations"):
        path = tmp_path / f"{history}.json"
        path.write_text(first.read_text())
        est.clear_simulators()
        if history == "other simulations":
            for tr in data:
                est.simulator(tr, "collocation", P1.pulse_width).run(_far(P1))
        resumed = est.fit(pb, starts, checkpoint=est.Checkpoint(path))
        assert _comparable(resumed) == expected, history
        assert resumed.values == straight.values        # (floats, to the last bit)

    # every start from the checkpoint (the last one holds both): the best start ran in
    # this process (its simulators' state is taken up again), or in another one
    for history, rtol in (("this process", 1e-12), ("another process", 5e-6)):
        if history == "another process":
            est.clear_simulators()
        done = est.fit(pb, starts, checkpoint=est.Checkpoint(path))
        got = _comparable(done)
        a, b = got.pop("identifiability"), expected["identifiability"]
        assert got == {k: v for k, v in expected.items() if k != "identifiability"}
        for k in ("sigma", "fim", "se_log"):
            np.testing.assert_allclose(a[k], b[k], rtol=rtol, err_msg=f"{history}: {k}")
    est.clear_simulators()
