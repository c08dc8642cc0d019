import math

import numpy as np
import pytest

import huxley_casadi as hc
from huxley_casadi.parameter_sets import lemaire2025


def test_defaults_follow_model_md_table9():
    p = hc.Parameters()
    assert (p.g1, p.width, p.eps_see, p.n_coop) == (100.0, 0.56, 0.04, 2.0)
    assert (p.s_opt, p.h, p.sigma, p.x_split) == (2.6e-6, 10e-9, 0.05, 0.8)
    assert (p.pulse_width, p.eps_reg, p.gamma_rest) == (4e-3, 1e-4, 1e-4)
    assert p.l_pee_slack == p.l_ce_opt


@pytest.mark.parametrize("k", range(1, 10))
def test_virtual_animals_carry_published_values(k):
    p = hc.Parameters.virtual_animal(k)
    f1, g2, g3, ta, td, kappa, _ = lemaire2025.TABLE3[k]
    assert (p.f1, p.g2, p.g3, p.tau_act, p.tau_deact, p.kappa) == (f1, g2, g3, ta, td, kappa)
    fmax, lce, lsee, epee, _ = lemaire2025.VIRTUAL_STATIC[k]
    assert p.F_max == pytest.approx(fmax * 1e-3) and p.l_ce_opt == pytest.approx(lce * 1e-3)
    assert p.l_see_slack == pytest.approx(lsee * 1e-3) and p.eps_pee == epee
    assert p.c3 == lemaire2025.TABLE5[k][2]
    # docs/experiment.md: bundle mass about 1 mg
    assert 0.5e-6 < p.mass < 2e-6


def test_replace_returns_modified_copy_and_vector_round_trip():
    p = hc.Parameters()
    q = p.replace(f1=500.0)
    assert q.f1 == 500.0 and p.f1 == 340.0
    # the energetic costs default to unknown (None); the vector, which has no "unknown",
    # holds 0.0 for them, and a set with known costs goes round exactly
    assert (p.c1, p.c2, p.c3) == (None, None, None) and not p.costs_known
    assert hc.Parameters.from_vector(q.to_vector()) == q.replace(c1=0.0, c2=0.0, c3=0.0)
    k = q.replace(c1=1.0e3, c2=2.0e3, c3=40.0)
    assert hc.Parameters.from_vector(k.to_vector()) == k
    assert hc.Parameters.from_dict(q.to_dict()) == q
    assert hc.Parameters.from_dict(k.to_dict()) == k


@pytest.mark.parametrize("change, word", [
    (dict(f1=-1.0), "f1"), (dict(g2=math.nan), "g2"), (dict(width=0.0), "width"),
    (dict(tau_act=math.inf), "tau_act"), (dict(l_ce_opt=6.1), "l_ce_opt"),
    (dict(gamma_rest=1.5), "gamma_rest"), (dict(c1=-0.1), "c1"),
])
def test_invalid_values_name_the_parameter(change, word):
    with pytest.raises(ValueError, match=word):
        hc.Parameters().replace(**change)


def test_unknown_parameter_rejected():
    with pytest.raises(ValueError, match="unknown"):
        hc.Parameters().replace(f4=1.0)
    with pytest.raises(ValueError, match="1..9"):
        hc.Parameters.virtual_animal(10)


def test_derived_quantities():
    p = hc.Parameters.virtual_animal(1)
    assert p.l_mtc_opt == pytest.approx(6.1e-3 + 1.8e-3 * 1.04)
    assert p.x_per_m == pytest.approx(2.6e-6 / (2 * 10e-9 * 6.1e-3))
    assert np.isfinite(p.to_vector()).all()
