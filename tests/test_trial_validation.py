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
    """Recorded lengths are 12-bit quantised over ±2 mm (docs/experiment.md); the smoothing spline
    must keep the movement and its velocity, not flatten them."""
    fs = 2000.0
    tt = np.arange(int(1.1 * fs) + 1) / fs
    l0, A, f = 7.97e-3, 0.25e-3, 2.0
    exact = l0 + A * np.cos(2 * np.pi * f * tt)
    lsb = 4e-3 / 4096
    rec = l0 + np.round((exact - l0) / lsb) * lsb
    tr = hc.Trial(t=tt, l_mtc=rec, name="quantised", smooth_length=True)
    assert tr.length_interpolation.startswith("discrepancy")    # λ from the known noise
    s = tr.length_spline
    assert np.max(np.abs(s(tt) - exact)) < 5e-6                 # < 2 % of the amplitude
    v_exact = -A * 2 * np.pi * f * np.sin(2 * np.pi * f * tt)
    inner = slice(50, -50)
    assert np.sqrt(np.mean((s(tt, 1) - v_exact)[inner] ** 2)) < 0.03 * np.max(np.abs(v_exact))
    # a constant length stays constant
    flat = hc.Trial(t=tt, l_mtc=np.full_like(tt, l0), name="flat", smooth_length=True)
    assert np.allclose(flat.length_spline(tt), l0, rtol=0, atol=1e-12)


def test_smoothing_spline_where_gcv_flattens_the_movement(monkeypatch):
    """Virtual animal 7's 0.25-mm, 4-Hz eccentric sinusoid as recorded (12-bit lengths).
    GCV's λ on it depends on the machine: on one it all but flattened the movement, on
    another it left the trial's end 7.4 µm off. Quantised lengths therefore take λ by the
    discrepancy principle, and the spline keeps the movement and its velocity. A signal
    with white noise keeps GCV, and falls back to the discrepancy principle where GCV
    flattens it."""
    from scipy import interpolate

    from huxley_casadi import virtual_lab as vl
    from huxley_casadi.trial import OVERSMOOTHED, noise_level

    P = vl.published(7)
    exact = vl._protocol_trial(P, 7, "sin_0.25mm_4Hz_ecc", 2000.0)
    tt, rec = exact.t, vl.measured_length(exact.l_mtc, P.l_mtc_opt)
    sigma = noise_level(rec)
    assert sigma == pytest.approx(4e-3 / 4096 / np.sqrt(12), rel=1e-6)     # quantisation

    def check(tr, data, noise, discrepancy=True):
        assert tr.length_interpolation.startswith("discrepancy") == discrepancy
        s = tr.length_spline
        inner = slice(50, -50)
        if discrepancy:
            assert np.sqrt(np.mean((s(tt) - data) ** 2)) == pytest.approx(noise, rel=1e-2)
            assert np.max(np.abs(s(tt) - exact.l_mtc)) < 5e-6      # < 2 % of the amplitude
        else:
            # GCV: within the noise, and < 2 % of the amplitude away from the ends (at the
            # fast end of this trial GCV's spline is ~7 µm off: the known limitation)
            assert np.sqrt(np.mean((s(tt) - data) ** 2)) < OVERSMOOTHED * noise
            assert np.max(np.abs(s(tt) - exact.l_mtc)[inner]) < 5e-6
        v = exact.length_spline(tt, 1)
        assert np.sqrt(np.mean((s(tt, 1) - v)[inner] ** 2)) < 0.03 * np.max(np.abs(v))

    # quantised lengths: the discrepancy principle, and GCV is not even asked
    real, gcv_calls = interpolate.make_smoothing_spline, []

    def counting(x, y, lam=None):
        if lam is None:
            gcv_calls.append(1)
        return real(x, y, lam=lam)

    monkeypatch.setattr(interpolate, "make_smoothing_spline", counting)
    check(hc.Trial(t=tt, l_mtc=rec, name="animal 7 ecc", smooth_length=True), rec, sigma)
    assert gcv_calls == []
    monkeypatch.undo()
    # animal 1's same trial, where GCV happened to keep the movement: the same rule
    P1 = vl.published(1)
    ex1 = vl._protocol_trial(P1, 1, "sin_0.25mm_4Hz_ecc", 2000.0)
    rec1 = vl.measured_length(ex1.l_mtc, P1.l_mtc_opt)
    tr1 = hc.Trial(t=ex1.t, l_mtc=rec1, name="a1", smooth_length=True)
    assert tr1.length_interpolation.startswith("discrepancy")
    assert np.max(np.abs(tr1.length_spline(ex1.t) - ex1.l_mtc)) < 5e-6
    # white noise (not quantised): GCV keeps the movement ...
    noisy = exact.l_mtc + np.random.default_rng(7).normal(0.0, 1e-6, tt.size)
    sd = noise_level(noisy)
    assert sd == pytest.approx(1e-6, rel=0.1)
    check(hc.Trial(t=tt, l_mtc=noisy, name="white", smooth_length=True), noisy, sd,
          discrepancy=False)
    # ... and where it returns a near-straight line, the discrepancy principle takes over
    gcv_calls.clear()

    def line_for_gcv(x, y, lam=None):
        if lam is None:
            gcv_calls.append(1)
        return real(x, y, lam=1e3 if lam is None else lam)

    monkeypatch.setattr(interpolate, "make_smoothing_spline", line_for_gcv)
    check(hc.Trial(t=tt, l_mtc=noisy, name="forced", smooth_length=True), noisy, sd)
    monkeypatch.undo()
    assert gcv_calls == [1]


def test_noise_level_of_quantised_and_of_white_noise():
    from huxley_casadi.trial import noise_level

    rng = np.random.default_rng(3)
    t = np.arange(4001) / 2000.0
    smooth = 1e-3 * np.sin(2 * np.pi * t)
    assert noise_level(smooth + rng.normal(0, 1e-6, t.size)) == pytest.approx(1e-6, rel=0.05)
    q = 1e-6
    assert noise_level(np.round(smooth / q) * q) == pytest.approx(q / np.sqrt(12), rel=1e-6)
    assert noise_level(np.full(10, 0.008)) == 0.0
