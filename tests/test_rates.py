"""Rate functions, activation and passive elements (docs/model.md §2–5)."""
import casadi as ca
import numpy as np
import pytest
from scipy import integrate

import huxley_casadi as hc
from huxley_casadi import elements, rates

P = hc.Parameters.virtual_animal(1)


def test_active_state_is_one_at_full_calcium_and_half_point():
    for kappa in (0.15, 0.26, 0.79):
        assert elements.active_state(1.0, kappa, 2.0) == pytest.approx(1.0, abs=1e-15)
        # docs/model.md §4: q(κ) = (1 + κⁿ)/2
        assert elements.active_state(kappa, kappa, 2.0) == pytest.approx((1 + kappa ** 2) / 2)


@pytest.mark.parametrize("k", [1, 2, 5, 6])
def test_rates_nonnegative(k):
    p = hc.Parameters.virtual_animal(k)
    x = np.linspace(-3, 6, 20001)
    f = rates.attachment_rate(x, p.f1, p.sigma)
    g = rates.detachment_rate(x, p.g1, p.g2, p.g3, p.sigma)
    assert f.min() >= -1e-12 * p.f1 and g.min() > 0


@pytest.mark.parametrize("x0", [-0.3, -0.05, 0.0, 0.02, 0.5, 0.97, 1.0, 1.04, 1.3, 2.5])
def test_closed_form_equals_numerical_convolution(x0):
    """f, g are the piecewise-linear rates convolved with N(0, σ²) (docs/model.md §5)."""
    s = P.sigma
    kern = lambda y: np.exp(-0.5 * (y / s) ** 2) / (s * np.sqrt(2 * np.pi))
    pts = [x0 - 0.0, x0 - 1.0]   # kinks of the shifted integrand at y = x0, x0 - 1
    fpw = lambda y: rates.attachment_rate_pw(x0 - y, P.f1) * kern(y)
    gpw = lambda y: rates.detachment_rate_pw(x0 - y, P.g1, P.g2, P.g3) * kern(y)
    fn, _ = integrate.quad(fpw, -12 * s, 12 * s, points=[p for p in pts if abs(p) < 12 * s],
                           epsabs=1e-12, epsrel=1e-12, limit=200)
    gn, _ = integrate.quad(gpw, -12 * s, 12 * s, points=[p for p in pts if abs(p) < 12 * s],
                           epsabs=1e-12, epsrel=1e-12, limit=200)
    fc = float(rates.attachment_rate(x0, P.f1, P.sigma))
    gc = float(rates.detachment_rate(x0, P.g1, P.g2, P.g3, P.sigma))
    assert fc == pytest.approx(fn, rel=1e-9, abs=1e-9 * P.f1)
    assert gc == pytest.approx(gn, rel=1e-9, abs=1e-9 * P.g2)


def test_symbolic_and_numeric_rates_agree():
    x = ca.SX.sym("x")
    F = ca.Function("F", [x], [ca.vertcat(*rates.smoothed_rates(x, P.f1, P.g1, P.g2, P.g3, P.sigma))])
    for xv in (-0.4, 0.1, 0.9, 1.2, 3.0):
        fs, gs = np.asarray(F(xv)).ravel()
        assert fs == pytest.approx(float(rates.attachment_rate(xv, P.f1, P.sigma)), rel=1e-13, abs=1e-12)
        assert gs == pytest.approx(float(rates.detachment_rate(xv, P.g1, P.g2, P.g3, P.sigma)), rel=1e-13)


def test_unsmoothed_limits_and_parameter_meaning():
    # far from the kinks the smoothed rates are the piecewise-linear ones
    assert float(rates.attachment_rate(0.5, P.f1, P.sigma)) == pytest.approx(0.5 * P.f1, rel=1e-12)
    assert float(rates.detachment_rate(-1.0, P.g1, P.g2, P.g3, P.sigma)) == pytest.approx(P.g2, rel=1e-12)
    assert float(rates.detachment_rate(2.0, P.g1, P.g2, P.g3, P.sigma)) == pytest.approx(2 * P.g1 + P.g3, rel=1e-12)


def test_springs_carry_f_max_at_their_strain():
    p = P
    assert elements.see_force(p.l_see_slack * (1 + p.eps_see), p.F_max, p.l_see_slack, p.eps_see) == pytest.approx(p.F_max)
    assert elements.pee_force(p.l_pee_slack * (1 + p.eps_pee), p.F_max, p.l_pee_slack, p.eps_pee) == pytest.approx(p.F_max)
    assert elements.see_force(0.9 * p.l_see_slack, p.F_max, p.l_see_slack, p.eps_see) == 0.0
    ls = elements.see_length(0.3 * p.F_max, p.F_max, p.l_see_slack, p.eps_see)
    assert elements.see_force(ls, p.F_max, p.l_see_slack, p.eps_see) == pytest.approx(0.3 * p.F_max)
    assert elements.f_isom(p.l_ce_opt, p.l_ce_opt, p.width) == 1.0
    # regularising spring: below 1e-5 F_max in the operating range (docs/model.md §6)
    assert abs(elements.reg_force(1.09 * p.l_ce_opt, p.F_max, p.l_ce_opt, p.eps_reg)) < 1e-5 * p.F_max
