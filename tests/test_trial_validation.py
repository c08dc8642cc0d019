"""Bad input is reported at the boundary in one ValueError naming the trial."""
import numpy as np
import pytest

import huxley_casadi as hc

t = np.arange(0, 0.1, 5e-4)
l = np.full_like(t, 8e-3)


@pytest.mark.parametrize("kw, pattern", [
    (dict(t=t[::-1].copy()), "not strictly increasing"),
    (dict(l_mtc=np.where(t > 0.05, np.nan, l)), "NaN or inf"),
    (dict(l_mtc=np.where(t > 0.05, np.inf, l)), "NaN or inf"),
    (dict(pulse_times=[0.05, 0.2]), "outside the trial"),
    (dict(pulse_times=[-0.01]), "outside the trial"),
    (dict(l_mtc=l * 1e3), "not plausible SI metres"),
    (dict(l_mtc=l * 1e-3), "not plausible SI metres"),
    (dict(l_mtc=l[:-3]), "mismatched array lengths"),
    (dict(force=np.zeros(5)), "mismatched array lengths"),
    (dict(kind="isokinetic"), "unknown kind"),
])
def test_bad_input_names_trial_and_problem(kw, pattern):
    args = dict(t=t, l_mtc=l, pulse_times=[0.01], name="bad trial")
    args.update(kw)
    with pytest.raises(ValueError, match=pattern) as e:
        hc.Trial(**args)
    assert "trial 'bad trial'" in str(e.value)
    assert "\n" not in str(e.value)


def test_simulate_rejects_wrong_types():
    tr = hc.Trial(t=t, l_mtc=l, pulse_times=[0.01], name="ok")
    with pytest.raises(TypeError):
        hc.simulate({"f1": 1.0}, tr)
    with pytest.raises(ValueError, match="method"):
        hc.simulate(hc.Parameters(), tr, method="euler")


def test_stimulus_and_time_grid():
    tr = hc.Trial(t=t, l_mtc=l, pulse_times=[0.01, 0.0123, 0.05], name="ok")
    iv = tr.stimulus_intervals(4e-3)
    assert np.allclose(iv, [[0.01, 0.0163], [0.05, 0.054]], rtol=0, atol=1e-15)  # overlaps merge
    grid, idx = tr.time_grid(4e-3)
    assert np.array_equal(grid[idx], tr.t)
    assert np.isclose(grid, 0.0163, rtol=0, atol=1e-15).any()   # an edge off the sample grid
    U = tr.interval_inputs(grid, 4e-3)
    assert U.shape == (7, grid.size - 1)
    mid = 0.5 * (grid[:-1] + grid[1:])
    inside = (mid > 0.01) & (mid < 0.0163) | (mid > 0.05) & (mid < 0.054)
    assert np.array_equal(U[0] == 1, inside)


def test_smoothing_spline_keeps_a_quantised_movement():
    """Recorded lengths are 12-bit quantised over ±2 mm (EXPERIMENT.md); the smoothing spline
    must keep the movement and its velocity, not flatten them."""
    fs = 2000.0
    tt = np.arange(int(1.1 * fs) + 1) / fs
    l0, A, f = 7.97e-3, 0.25e-3, 2.0
    exact = l0 + A * np.cos(2 * np.pi * f * tt)
    lsb = 4e-3 / 4096
    rec = l0 + np.round((exact - l0) / lsb) * lsb
    tr = hc.Trial(t=tt, l_mtc=rec, name="quantised", smooth_length=True)
    s = tr.length_spline
    assert np.max(np.abs(s(tt) - exact)) < 5e-6                 # < 2 % of the amplitude
    v_exact = -A * 2 * np.pi * f * np.sin(2 * np.pi * f * tt)
    inner = slice(50, -50)
    assert np.sqrt(np.mean((s(tt, 1) - v_exact)[inner] ** 2)) < 0.03 * np.max(np.abs(v_exact))
    # a constant length stays constant
    flat = hc.Trial(t=tt, l_mtc=np.full_like(tt, l0), name="flat", smooth_length=True)
    assert np.allclose(flat.length_spline(tt), l0, rtol=0, atol=1e-12)
