"""Steady states at constant velocity against Huxley (1957) and the simulation."""
import numpy as np
import pytest

import huxley_casadi as hc
from huxley_casadi.steady_state import huxley1957_force, velocity_to_u

from conftest import FS


@pytest.mark.parametrize("k", [1, 5, 6])
@pytest.mark.parametrize("v_rel", [-0.05, -0.3, -1.0, -3.0])
def test_shortening_matches_huxley_1957_closed_form(k, v_rel):
    p = hc.Parameters.virtual_animal(k).replace(g3=0.0, sigma=1e-3)   # unsmoothed limit
    u = float(velocity_to_u(p, v_rel))
    exact = huxley1957_force(p, u)
    if exact < 0.05:
        pytest.skip("near V_max the relative comparison is meaningless")
    numeric = hc.steady_state(p, u, dx=2e-5).force_rel
    assert numeric == pytest.approx(exact, rel=1e-2)
    # the piecewise-linear rates themselves give the closed form to discretisation accuracy
    assert hc.steady_state(p, u, dx=2e-5, smoothed=False).force_rel == pytest.approx(exact, rel=2e-3)


def test_isometric_and_force_velocity_shape():
    p = hc.Parameters.virtual_animal(1)
    assert hc.steady_state(p, 0.0).force_rel == pytest.approx(1.0, abs=1e-12)
    v = np.array([-2.0, -1.0, -0.3, -0.1, 0.0, 0.1, 0.3, 1.0])
    f = hc.force_velocity(p, v)
    assert np.all(np.diff(f[:5]) > 0)      # shortening: force falls with speed
    # lengthening with g3 > f1 (animal 1) detaches stretched bridges faster than their
    # strain adds force: below isometric here (checked against simulation below)
    assert np.all(f[5:] < 1.0)
    ss = hc.steady_state(p, float(velocity_to_u(p, -1.0)))
    assert ss.j1 > 0 and ss.j2 >= 0 and np.all(ss.n >= -1e-15)


@pytest.mark.parametrize("v_rel", [-0.2, 0.2])
def test_simulation_reaches_the_steady_state_of_a_constant_velocity_ramp(v_rel):
    """A ramp with continuous stimulation: F_CE / (F_max f_isom) → the steady state."""
    p = hc.Parameters.virtual_animal(1)
    T = 0.4
    t = np.arange(int(T * FS) + 1) / FS
    # CE speed = MTC speed once the force is steady (SEE length constant)
    l = p.l_mtc_opt + 0.02 * p.l_ce_opt + v_rel * p.l_ce_opt * np.clip(t - 0.25, 0, None)
    pulses = np.arange(0.0, T, 0.004)
    tr = hc.Trial(t=t, l_mtc=l, pulse_times=pulses, name="ramp")
    r = hc.simulate(p, tr)
    fiso = 1 - ((r.l_ce[-1] / p.l_ce_opt - 1) / p.width) ** 4
    steady = hc.steady_state(p, float(velocity_to_u(p, v_rel))).force_rel
    assert r.f_ce[-1] / (p.F_max * fiso) == pytest.approx(steady, rel=5e-3)
