"""The fitting cost (docs/model.md Eqn 14) and the force–length window cost."""
from __future__ import annotations

import numpy as np
import pytest

from huxley_casadi.cost import (Eqn14Residual, WindowResidual, rmse_rel, trapezoid_weights,
                                trial_mse)


def test_trapezoid_weights_integrate_with_second_order():
    """(1/T)∫ y dt of sin on [0, 1] with uniform and non-uniform samples; error ratio ≈ 4."""
    exact = (1 - np.cos(1.0))
    errs = []
    for n in (21, 41, 81):
        t = np.linspace(0.0, 1.0, n) ** 1.5          # non-uniform
        w = trapezoid_weights(t)
        assert w.sum() == pytest.approx(1.0, abs=1e-14)
        errs.append(abs(w @ np.sin(t) - exact))
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all(np.abs(ratios - 4.0) < 0.3), ratios


def test_trapezoid_weights_bad_input():
    with pytest.raises(ValueError, match="strictly increasing"):
        trapezoid_weights([0.0, 0.1, 0.1, 0.2])
    with pytest.raises(ValueError, match="at least 2"):
        trapezoid_weights([0.0])


def test_constant_offset_gives_its_percentage():
    t = np.arange(0, 1001) / 2000.0
    F_meas = 0.01 * np.sin(20 * t)
    assert rmse_rel([t], [F_meas + 2e-4], [F_meas], F_max=0.02) == pytest.approx(1.0, rel=1e-12)


def test_every_trial_weighs_the_same_whatever_its_duration():
    """Eqn 14: mean over trials of (1/T_i)∫e², so a 4-s trial does not outweigh a 0.5-s one."""
    t1 = np.arange(0, 1001) / 2000.0          # 0.5 s
    t2 = np.arange(0, 8001) / 2000.0          # 4 s
    e1, e2 = 1e-4, 3e-4
    got = rmse_rel([t1, t2], [np.full(t1.size, e1), np.full(t2.size, e2)],
                   [np.zeros(t1.size), np.zeros(t2.size)], F_max=0.01)
    assert got == pytest.approx(100 / 0.01 * np.sqrt((e1 ** 2 + e2 ** 2) / 2), rel=1e-12)


def test_residual_norm_is_rmse_and_jacobian_is_exact():
    rng = np.random.default_rng(3)
    times = [np.sort(rng.uniform(0, 1, 50)), np.linspace(0, 2, 80)]
    meas = [rng.normal(size=t.size) * 1e-3 for t in times]
    model = [rng.normal(size=t.size) * 1e-3 for t in times]
    res = Eqn14Residual(times, meas, F_max=0.025)
    r = res.residual(model)
    assert r.size == res.size == 130
    assert np.linalg.norm(r) == pytest.approx(rmse_rel(times, model, meas, 0.025), rel=1e-12)
    assert res.rmse(model) == pytest.approx(np.linalg.norm(r), rel=1e-14)
    # per-trial RMSE is Eqn 14 with N = 1
    for i in range(2):
        assert res.per_trial_rmse(model)[i] == pytest.approx(
            rmse_rel([times[i]], [model[i]], [meas[i]], 0.025), rel=1e-12)
    # d(½‖r‖²)/dF_model by central differences against Jᵀr with dF/dθ = I
    J = res.jacobian([np.eye(t.size) for t in times][:1] + [np.zeros((80, 50))])
    g = J.T @ r
    f = lambda m0: 0.5 * res.rmse([m0, model[1]]) ** 2   # noqa: E731
    h = 1e-9
    for k in (0, 17, 49):
        e = np.zeros(50)
        e[k] = h
        fd = (f(model[0] + e) - f(model[0] - e)) / (2 * h)
        assert g[k] == pytest.approx(fd, rel=1e-6)
    assert np.allclose(res.row_scale() * (np.concatenate(model) - np.concatenate(meas)), r)


def test_eqn14_residual_checks_its_input():
    t = np.linspace(0, 1, 10)
    with pytest.raises(ValueError, match="measured samples"):
        Eqn14Residual([t], [np.zeros(9)], 0.02)
    with pytest.raises(ValueError, match="F_max"):
        Eqn14Residual([t], [np.zeros(10)], 0.0)
    assert trial_mse(t, np.ones(10), np.zeros(10)) == pytest.approx(1.0)


def test_window_means_and_rmse():
    t = np.arange(0, 2001) / 2000.0
    meas = np.where(t < 0.2, 1e-4, 2e-2)
    model = meas + np.where(t < 0.2, 1e-4, -2e-4)
    res = WindowResidual([t], [meas], [[(0.0, 0.19), (0.6, 0.9)]], F_ref=0.02,
                         labels=[["passive", "active"]])
    assert res.means(0, meas) == pytest.approx([1e-4, 2e-2], rel=1e-12)
    # differences 1e-4 and −2e-4 N over F_ref = 0.02 N: 0.5 % and 1 %; RMS over 2 windows
    assert res.rmse([model]) == pytest.approx(np.sqrt((0.5 ** 2 + 1.0 ** 2) / 2), rel=1e-12)
    # a window mean of iid noise of SD σ has SD σ·‖a‖: row_scale carries ‖a‖
    n = np.count_nonzero((t >= 0.6) & (t <= 0.9))
    assert res.row_scale()[1] / res.scale == pytest.approx(1 / np.sqrt(n), rel=0.01)
    with pytest.raises(ValueError, match="fewer than 2 samples"):
        WindowResidual([t], [meas], [[(0.5, 0.5)]], F_ref=0.02)
