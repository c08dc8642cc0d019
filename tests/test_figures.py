"""The report's figures keep every text on the canvas, for 1, 2 and 9 animals.

Each figure of :mod:`huxley_casadi.reporting` (Fig. 2, the Table 4 heatmap, Fig. 3, Fig. 4,
the work loops) is drawn from small synthetic inputs and measured the way matplotlib
places it: after a draw, every visible text artist's window extent must lie inside the
figure's bounding box. The check itself is tested on a figure clipped on purpose. Fig. 2's
dense model curve is checked against the model's force balance, and the labels against
code names (mathtext, not ``P_met``).
"""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from matplotlib.text import Text  # noqa: E402

from huxley_casadi import elements  # noqa: E402
from huxley_casadi.parameters import Parameters  # noqa: E402
from huxley_casadi.problems.energetics import CycleTrace  # noqa: E402
from huxley_casadi.reporting import energetics_figures as ef  # noqa: E402
from huxley_casadi.reporting import figures  # noqa: E402

COUNTS = (1, 2, 9)


def _undrawn_tick_labels(fig) -> set[int]:
    """The tick labels matplotlib keeps but does not draw: those of ticks outside the view."""
    skip = set()
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            lo, hi = sorted(axis.get_view_interval())
            eps = 1e-9 * max(abs(lo), abs(hi), 1.0)
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                if not lo - eps <= tick.get_loc() <= hi + eps:
                    skip |= {id(tick.label1), id(tick.label2)}
    return skip


def texts_outside(fig, tol: float = 0.5) -> list[str]:
    """The drawn, non-empty texts of ``fig`` whose extent leaves the canvas [px]."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    box = fig.bbox
    skip = _undrawn_tick_labels(fig)
    bad = []
    for t in fig.findobj(Text):
        if not t.get_visible() or not t.get_text().strip() or id(t) in skip:
            continue
        e = t.get_window_extent(renderer)
        if (e.x0 < box.x0 - tol or e.y0 < box.y0 - tol or e.x1 > box.x1 + tol
                or e.y1 > box.y1 + tol):
            bad.append(t.get_text())
    return bad


def all_text(fig) -> str:
    return "\n".join(t.get_text() for t in fig.findobj(Text))


# -- synthetic inputs ----------------------------------------------------------------------------
def _params(k: int) -> Parameters:
    return Parameters.virtual_animal((k - 1) % 9 + 1)


def _checks(n: int) -> tuple[dict, dict]:
    """Fig. 2 points of ``n`` animals: the model's steady force at 4 lengths, plus noise."""
    rng = np.random.default_rng(1)
    checks, params = {}, {}
    for k in range(1, n + 1):
        P = _params(k)
        lm = P.l_mtc_opt + np.array([-1.0, -0.25, 0.25, 0.75]) * 1e-3
        act = figures.isometric_force(P, lm, 0.97)
        pas = figures.isometric_force(P, lm, 0.0)
        checks[str(k)] = dict(force_length=[
            dict(trial=f"fl_{i}", l_mtc=float(l), offset=float(l - P.l_mtc_opt),
                 active_model=float(a), passive_model=float(p),
                 active_measured=float(a + 2e-4 * rng.standard_normal()),
                 passive_measured=float(p + 5e-5 * rng.standard_normal()))
            for i, (l, a, p) in enumerate(zip(lm, act, pas))])
        params[str(k)] = P
    return checks, params


def _crossval(n: int) -> dict:
    rng = np.random.default_rng(2)
    m = 5 + 10 * rng.random((n, n))
    np.fill_diagonal(m, 0.3)
    return dict(animals=[str(k) for k in range(1, n + 1)], matrix=m.tolist())


CONDITIONS = [(False, "con", 0.25e-3, 2.0), (False, "ecc", 0.25e-3, 2.0),
              (False, "con", 0.5e-3, 2.0), (False, "ecc", 0.5e-3, 2.0),
              (False, "con", 0.25e-3, 3.0), (False, "ecc", 0.25e-3, 3.0),
              (True, "con", 0.25e-3, 2.0), (True, "ecc", 0.25e-3, 2.0)]


def _energetics(k: int) -> dict:
    rng = np.random.default_rng(k)
    trials = []
    for bleb, ph, amp, f in CONDITIONS:
        m = (10 if bleb else 20 + 20 * amp / 0.5e-3 + 5 * f) * (1 + 0.1 * rng.standard_normal())
        trials.append(dict(name=f"met_{ph}_{amp}_{f}_{bleb}", blebbistatin=bleb,
                           condition=dict(phase=ph, amplitude=amp, frequency=f),
                           measured=m, predicted=m * (1 + 0.05 * rng.standard_normal())))
    return dict(animal=str(k), trials=trials, rmse_pct=3.0 + k)


def _panels(n: int = 4) -> list[dict]:
    t = np.linspace(0, 1, 401)
    out = []
    for j in range(n):
        iso = j < 2
        length = np.full_like(t, -0.005) if iso else 0.25 * np.cos(2 * np.pi * 2 * t)
        force = np.clip(np.sin(np.pi * t), 0, None) * (0.8 if iso else 0.5)
        out.append(dict(trial=f"t{j}", title=["isometric, 30-Hz stimulation",
                                              "isometric, 100-Hz stimulation",
                                              "concentric sinusoid, 0.25 mm, 2 Hz",
                                              "eccentric sinusoid, 0.25 mm, 2 Hz"][j % 4],
                        t=t, length=length, force_measured=force + 0.01, force_model=force,
                        p_cb=60 * force, p_act=30 * force,
                        pulse_times=np.arange(0.2, 0.7, 0.01 if j == 1 else 0.033),
                        stats=dict(rmse_rel=2.0, activation_fraction=0.35,
                                   efficiency=None if iso else (0.15 if j == 2 else -0.13))))
    return out


def _loops() -> tuple[dict, list, float]:
    P = _params(1)
    t = np.linspace(0, 0.5, 201)
    rows, traces = [], []
    for i, (bleb, ph, amp, f) in enumerate(CONDITIONS):
        l = P.l_mtc_opt + amp * np.sin(2 * np.pi * f * t)
        F = 0.0 * t if bleb else 0.01 * np.clip(np.sin(2 * np.pi * f * t + (ph == "ecc") * np.pi),
                                                0, None)
        name = f"trial_{i}"
        rows.append(dict(name=name, blebbistatin=bleb,
                         condition=dict(phase=ph, amplitude=amp, frequency=f)))
        traces.append(CycleTrace(trial=name, t=t, l_mtc=l, force_model=F,
                                 force_measured=F * 1.02, j1=0 * t, j2=0 * t, gamma=0 * t,
                                 blebbistatin=bleb))
    return dict(animal="1", trials=rows), traces, P.l_mtc_opt


# -- the check itself ------------------------------------------------------------------------------
def test_the_check_finds_a_clipped_figure():
    """A title wider than its figure, and a label pushed off the canvas, are caught; the same
    figure without them passes."""
    fig = figures.agg_figure((3.0, 2.0))
    ax = fig.add_subplot(1, 1, 1)
    ax.plot([0, 1], [0, 1])
    ax.set_xlabel("time [s]")
    assert texts_outside(fig) == []
    fig.suptitle("Cross-validation RMSE_rel [% F_max] of every pair of animals, in full")
    ax.text(1.4, 0.5, "off the canvas", transform=ax.transAxes)
    bad = texts_outside(fig)
    assert "off the canvas" in bad and any(b.startswith("Cross-validation") for b in bad)


# -- the figures ------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", COUNTS)
def test_figure2_keeps_its_text_on_the_canvas(n):
    checks, params = _checks(n)
    fig = figures.draw_figure2(checks, params, truth=params if n == 2 else None)
    assert texts_outside(fig) == []
    assert len([ax for ax in fig.axes if ax.get_title().startswith("animal")]) == n
    # a dense curve, not a polyline through the four recorded lengths
    assert min(len(line.get_xdata()) for line in fig.axes[0].get_lines()
               if line.get_linestyle() == "-") >= 100


@pytest.mark.parametrize("n", (2, 9))
def test_crossval_heatmap_keeps_its_text_on_the_canvas(n):
    fig = figures.draw_crossval(_crossval(n))
    assert texts_outside(fig) == []
    assert "dynamic parameters of animal" in all_text(fig)


def test_figure3_keeps_its_text_on_the_canvas():
    for panels in (_panels(4), _panels(1)):
        fig = ef.draw_figure3(panels)
        assert texts_outside(fig) == []
        text = all_text(fig)
        assert "stimulus pulses" in text and "total" in text and "ff_" not in text
    # an isometric trial's length panel: a fixed ±0.1 mm window, not an autoscaled 5 µm
    ax_l = fig.axes[0]
    lo, hi = ax_l.get_ylim()
    assert hi - lo == pytest.approx(0.2) and lo < -0.005 < hi


@pytest.mark.parametrize("n", COUNTS)
def test_figure4_keeps_its_text_on_the_canvas(n):
    fig = ef.draw_figure4([_energetics(k) for k in range(1, n + 1)])
    assert texts_outside(fig) == []
    text = all_text(fig)
    assert f"animal {n}: {3.0 + n:.1f} %" in text and "RMSE" in text
    assert ("mean over animals ± s.d." in text) == (n > 1)
    # the two blebbistatin conditions have different symbols, none of the filled ones
    marks = ef._markers([_energetics(1)], True)
    bleb = [m for key, m in marks.items() if key[0]]
    assert len(set(bleb)) == 2 and not set(bleb) & set(ef.MARKERS_PRE)


def test_work_loops_keep_their_text_on_the_canvas():
    result, traces, l_opt = _loops()
    fig = ef.draw_work_loops(result, traces, l_opt)
    assert texts_outside(fig) == []
    text = all_text(fig)
    assert "−0.00" not in text and "-0.00" not in text and "blebbistatin" in text


def test_labels_are_mathtext_not_code_names():
    checks, params = _checks(2)
    figs = [figures.draw_figure2(checks, params), ef.draw_figure3(_panels(2)),
            ef.draw_figure4([_energetics(1), _energetics(2)])]
    for fig in figs:
        for ax in fig.axes:
            for lab in (ax.get_xlabel(), ax.get_ylabel()):
                assert "P_met" not in lab and "F_max" not in lab and "l_MTC" not in lab, lab


def test_the_dense_force_length_curve_solves_the_force_balance():
    """Fig. 2's curve: at each length, F_SEE(l_MTC − l_CE) = q F_max f_isom + F_PEE + F_reg
    (docs/model.md Eqns 1–4), checked by solving for l_CE independently (brentq)."""
    from scipy.optimize import brentq

    P = _params(3)
    lm = P.l_mtc_opt + np.linspace(-1.2e-3, 1.0e-3, 7)
    for q in (0.0, 0.9):
        F = figures.isometric_force(P, lm, q)
        for l, f in zip(lm, F):
            def resid(lce):
                return (elements.see_force(l - lce, P.F_max, P.l_see_slack, P.eps_see)
                        - q * P.F_max * elements.f_isom(lce, P.l_ce_opt, P.width)
                        - elements.pee_force(lce, P.F_max, P.l_pee_slack, P.eps_pee)
                        - elements.reg_force(lce, P.F_max, P.l_ce_opt, P.eps_reg))
            lce = brentq(resid, l - elements.see_length(3 * P.F_max, P.F_max, P.l_see_slack,
                                                         P.eps_see), l,
                         xtol=1e-15)
            ref = elements.see_force(l - lce, P.F_max, P.l_see_slack, P.eps_see)
            assert f == pytest.approx(ref, rel=1e-9, abs=1e-12 * P.F_max)
    # at l_MTC,opt fully active, the CE sits at its optimum and carries F_max
    assert figures.isometric_force(P, [P.l_mtc_opt], 1.0)[0] == pytest.approx(P.F_max, rel=1e-9)
