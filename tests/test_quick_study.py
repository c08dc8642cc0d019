"""The quick study's identification: why it frees F_max and ends with the joint fit.

Stage 1 with the literature prior of the dynamic parameters puts F_max off by the prior's
error in the 100-Hz plateau (virtual animal 1: +8.3 %); a stage 2 held at that F_max
settles at the optimum of the wrong problem, far above the noise floor, with the
activation parameters making up for the force scale (docs/identification.md §1). The
quick study (workflows/quick.py ``QUICK``) therefore runs the default procedure with one
start per fit: F_max free in the first stage 2, the second stage 1, the joint fit.
"""
from __future__ import annotations

import numpy as np
import pytest

import huxley_casadi as hc
from huxley_casadi import estimation as est
from huxley_casadi.problems import dynamic as dynamic_problem
from huxley_casadi.problems.settings import JOINT_REFINED_DXI, IdentifySettings
from huxley_casadi.workflows import quick, study

from conftest import isometric_trial, sinusoid_trial


def test_the_quick_study_runs_the_default_procedure_with_one_start(tmp_path):
    """What ``study --quick`` applies: one start per fit, F_max free in the first stage 2,
    the joint fit in one pass on the refined grid by trust-region least squares — the
    procedure of IdentifySettings() — on two animals."""
    o = study.StudySettings(data=str(tmp_path / "x.h5"), quick=True).resolved()
    s = o.identify_settings()
    a = s.applied()
    assert (s.starts, s.static_starts) == (1, 1)
    assert a.free_F_max and a.joint and a.joint_single_pass
    assert a.joint_dxi == pytest.approx(JOINT_REFINED_DXI) and a.refine_solver == "trf"
    d = IdentifySettings()
    assert (s.samples_per_step, s.max_iter, s.static_rtol) == (d.samples_per_step, d.max_iter,
                                                               d.static_rtol)
    assert quick.QUICK["animals"] == 2


def _measured(P, trials, kinds):
    out = []
    for tr, kind in zip(trials, kinds):
        F = est.simulator(tr, "collocation", P.pulse_width).run(P).force
        out.append(hc.Trial(t=tr.t, l_mtc=tr.l_mtc, pulse_times=tr.pulse_times, force=F,
                            name=tr.name, kind=kind, meta=dict(tr.meta)))
    return out


def test_a_stage_2_held_at_a_biased_f_max_settles_far_from_the_truth():
    """On noise-free data of virtual animal 1 (a 4-Hz concentric cycle, a 30-Hz and a
    100-Hz train), stage 2 with F_max held 8.3 % high (stage 1's estimate with the prior
    dynamics) and started at the truth's dynamic parameters moves away from them to the
    optimum of its own problem: RMSE_rel well above zero, κ and τ_act more than 10 % off.
    The same fit with F_max at the truth stays at the truth (g2, the weak direction of
    these data, within 1 %). This is the quick study's
    former stall (RMSE_rel 1.13 % against a noise floor of 0.28 %), and why its first
    stage 2 fits F_max too."""
    truth = hc.Parameters.virtual_animal(1)
    trials = _measured(truth, [
        sinusoid_trial(truth, amplitude=0.25e-3, frequency=4.0, n_pulses=4, phase="con",
                       cycles=1),
        isometric_trial(truth, rate=30.0, train=0.2, rest=0.05, after=0.15, name="ff_030Hz"),
        isometric_trial(truth, rate=100.0, train=0.2, rest=0.05, after=0.15, name="ff_100Hz")],
        ["sinusoid", "force_frequency", "force_frequency"])
    dyn_truth = {n: getattr(truth, n) for n in hc.DYNAMIC}

    def fit(F_max):
        pb = dynamic_problem.prepare(trials, truth.replace(F_max=F_max), animal="test")
        return est.fit(pb, dynamic_problem.starts(pb, 1, 1, previous=dyn_truth))

    held = fit(1.083 * truth.F_max)
    assert held.starts[0].accepted
    # RMSE_rel in % of the held F_max; the truth's is 0 on these data
    assert held.rmse > 0.3
    err = {n: held.values[n] / dyn_truth[n] - 1.0 for n in hc.DYNAMIC}
    assert abs(err["kappa"]) > 0.1 and abs(err["tau_act"]) > 0.1, err
    exact = fit(truth.F_max)
    assert exact.rmse < 1e-3
    for n in hc.DYNAMIC:          # (g2, the weakly determined one, to 1 %)
        assert exact.values[n] == pytest.approx(dyn_truth[n], rel=1e-2 if n == "g2" else 1e-3), n
    assert np.isfinite(held.identifiability.condition)
