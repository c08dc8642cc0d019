"""The study (huxley_casadi.workflows.study) and its report (huxley_casadi.reporting).

The expensive stage, the identification, has its own tests; here the animals' truth
parameters stand in for identification results (written in the ``animal_K.json`` format
with the study's options), so the study takes them as finished and runs the rest for real:
the model checks, energetics with the identified and the truth parameters,
cross-validation and the report. Checked: the quick subset, resuming (nothing is redone),
the report's numbers against the result files and independent computations, a failing
identification (exit code 3, the report written all the same), the Dask path on a
``LocalCluster``, and the rendering of the report blocks.
"""
from __future__ import annotations

import base64
import csv
import io
import json
import shutil

import numpy as np
import pytest

import huxley_casadi as hc
from huxley_casadi import cli, protocol
from huxley_casadi import reporting as report
from huxley_casadi.cost import trapezoid_weights
from huxley_casadi.errors import EXIT_SOLVER_FAILURE, UserError
from huxley_casadi.io import load_animals, read_provenance
from huxley_casadi.parameter_sets import lemaire2025
from huxley_casadi.parameters import DYNAMIC, STATIC
from huxley_casadi.problems.settings import REFINE_SOLVERS, IdentifySettings
from huxley_casadi.workflows import quick, study, study_task
from huxley_casadi.workflows.checks import dynamic_rmse

from test_cli import SHIPPED, TINY, fake_identification, tiny_dataset

pytestmark = pytest.mark.skipif(not SHIPPED.exists(), reason="data/virtual_lab.h5 not generated")

OPTS = ["--starts", "1", "--static-starts", "1", "--max-rounds", "1", "--workers", "1",
        "--samples-per-step", "1"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("study")
    return tiny_dataset(d / "tiny.h5")


@pytest.fixture(scope="module")
def done(tiny, tmp_path_factory):
    """A finished study of the tiny dataset's two animals."""
    out = tmp_path_factory.mktemp("study_out")
    ident = fake_identification(out / study_task.IDENT_DIR, tiny, (1, 2))
    rc = cli.main(["study", "--data", str(tiny), "--out", str(out), *OPTS, "--quiet"])
    return dict(out=out, rc=rc, ident=ident, state=json.loads((out / "study.json").read_text()))


def _csv(path):
    with open(path) as f:
        return list(csv.reader(f))


# -- the quick subset --------------------------------------------------------------------------
def test_quick_trials_follow_the_conditions():
    P = hc.Parameters.virtual_animal(4)
    trials = protocol.protocol_trials(P)
    names = [tr.name for tr in quick.quick_trials(trials)]
    met = [tr.name for tr in trials if tr.kind == "metabolic"]
    assert names == ["fl_-1.00mm", "fl_-0.25mm", "fl_+0.25mm", "fl_+0.75mm", "ff_030Hz",
                     "ff_100Hz", "sin_0.25mm_2Hz_con", "sin_0.25mm_2Hz_ecc",
                     "sin_0.50mm_3Hz_con", "sin_0.50mm_3Hz_ecc"] + met
    # without the 30-Hz trial the nearest rate is taken; protocol order is kept
    names = [tr.name for tr in quick.quick_trials([t for t in trials if t.name != "ff_030Hz"])]
    assert "ff_020Hz" in names and "ff_030Hz" not in names


def test_quick_data_is_written_once(tiny, tmp_path):
    p = quick.write_quick_data(tiny, tmp_path / "q.h5", [2])
    a = load_animals(p)
    assert list(a) == [2]
    # the tiny set has one sinusoid (nearest to both quick conditions) and force–length
    # trials at -0.5, 0 and +0.5 mm: -0.5 is nearest to -1.0 and -0.25 mm, +0.5 to
    # +0.75 mm, and for +0.25 mm the tie of 0 and +0.5 goes to the first name in order
    assert a[2].trial_names == [n for n in TINY if n != "fl_0.00mm"]
    assert read_provenance(p)["truth"]["2"] == read_provenance(tiny)["truth"]["2"]
    mtime = p.stat().st_mtime_ns
    quick.write_quick_data(tiny, p, [2])
    assert p.stat().st_mtime_ns == mtime                      # same source: kept
    quick.write_quick_data(tiny, p, [1, 2])
    assert list(load_animals(p)) == [1, 2]                    # other animals: rewritten


def test_options_are_checked(tiny):
    with pytest.raises(UserError, match="--starts"):
        study.StudySettings(data=str(tiny), starts=0).resolved()
    # the quick study: the default procedure with one start per fit (two rounds: the
    # joint fit follows round 2's stage 1)
    o = study.StudySettings(data=str(tiny), quick=True).resolved()
    assert (o.starts, o.static_starts, o.max_rounds) == (1, 1, 2)
    assert (o.samples_per_step, o.joint, o.joint_single_pass, o.refine_solver) == (
        2, True, True, "trf")
    # the full study's defaults: the procedure that passes the acceptance
    o = study.StudySettings(data=str(tiny)).resolved()
    assert (o.starts, o.static_starts, o.max_rounds) == (4, 1, 4)
    assert (o.samples_per_step, o.joint, o.joint_single_pass, o.refine_solver) == (
        2, True, True, "trf")
    assert o.joint_dxi == pytest.approx(0.025)
    # one round leaves no place for the default joint fit: off, no error
    o = study.StudySettings(data=str(tiny), max_rounds=1).resolved()
    assert not o.joint and o.max_rounds == 1
    o = study.StudySettings(data=str(tiny), joint=False, refine_solver="ipopt",
                            joint_single_pass=False, samples_per_step=1).resolved()
    assert (o.samples_per_step, o.joint, o.joint_single_pass, o.refine_solver) == (
        1, False, False, "ipopt")
    with pytest.raises(UserError, match="--samples-per-step"):
        study.StudySettings(data=str(tiny), samples_per_step=0).resolved()
    # the joint fit follows round 2's stage 1: not with one round
    with pytest.raises(UserError, match="--joint with --max-rounds 1"):
        study.StudySettings(data=str(tiny), quick=True, max_rounds=1, joint=True).resolved()
    o = study.StudySettings(data=str(tiny), quick=True, max_rounds=1).resolved()
    assert not o.joint and o.max_rounds == 1
    with pytest.raises(UserError, match="--joint-dxi -0.1"):
        study.StudySettings(data=str(tiny), joint=True, joint_dxi=-0.1).resolved()
    o = study.StudySettings(data=str(tiny), joint=True).resolved()
    assert o.joint and o.joint_dxi == pytest.approx(0.025)


def test_the_command_lines_default_to_the_procedure(tiny):
    """`identify` and `study` run IdentifySettings()'s procedure unless told otherwise
    (their argparse defaults are its fields); the --no-… switches give the alternation
    alone, one step per sample."""
    from huxley_casadi.cli import build_parser
    from huxley_casadi.commands import identify as identify_cmd
    from huxley_casadi.commands import study as study_cmd

    d = IdentifySettings()
    # the procedure that passes the acceptance (the values commands.identify.PROCEDURE had)
    assert (d.static_starts, d.samples_per_step, d.joint, d.joint_single_pass,
            d.refine_solver) == (1, 2, True, True, "trf")
    parser = build_parser()
    a = parser.parse_args(["identify", "--data", str(tiny), "--animal", "1"])
    assert identify_cmd.settings_from(a) == d
    a = parser.parse_args(["identify", "--data", str(tiny), "--animal", "1", "--no-joint",
                           "--no-joint-single-pass"])
    assert not a.joint and not a.joint_single_pass
    assert identify_cmd.settings_from(a) == d.replace(joint=False, joint_single_pass=False)
    o = study_cmd.settings_from(parser.parse_args(["study", "--data", str(tiny)])).resolved()
    assert {k: getattr(o, k) for k in study.FULL} == {k: getattr(d, k) for k in study.FULL}
    # every animal's identification (its starts with the study's workers) is identify's
    assert o.identify_settings(workers=d.workers) == d
    o = study_cmd.settings_from(parser.parse_args(
        ["study", "--data", str(tiny), "--no-joint", "--samples-per-step", "1"])).resolved()
    assert not o.joint and o.samples_per_step == 1 and o.static_starts == 1
    assert o.identify_settings(workers=d.workers) == d.replace(joint=False, samples_per_step=1)


def test_the_report_names_the_procedure(tiny):
    from huxley_casadi.reporting.document import _procedure_text

    o = study.StudySettings(data=str(tiny)).resolved().to_dict()
    assert _procedure_text(o) == ("then the joint fit of all parameters in one pass on Δξ = "
                                  "0.025 h (trf), stage 2's sensitivity passes over up to 2 "
                                  "samples per step")
    o.update(joint_single_pass=False, refine_solver="ipopt")
    assert "then again on Δξ = 0.025 h (ipopt)" in _procedure_text(o)
    assert _procedure_text({**o, "max_rounds": 1}).startswith("the alternation alone")
    assert _procedure_text({}) == "the alternation alone, one collocation step per sample"


def _asked(**kw) -> IdentifySettings:
    """The identification a study asks for, in the resume check below: one start, no joint
    fit, one collocation step per sample, IPOPT (what a spec without those keys meant
    before the settings were IdentifySettings), ``kw`` overriding."""
    return IdentifySettings(**{**dict(starts=1, static_starts=1, max_rounds=1, seed=0,
                                      max_iter=None, samples_per_step=1, joint=False,
                                      refine_solver="ipopt", joint_single_pass=False), **kw})


def test_identification_with_other_samples_per_step_is_redone(tmp_path):
    """An identification made with one collocation step per sample (or before the option
    existed) is not taken for one asked with two, and the other way round."""
    path = tmp_path / "animal_1.json"
    spec = dict(max_rounds=1)
    opts = dict(data="d.h5", starts=1, static_starts=1, max_rounds=1, ipopt={})
    path.write_text(json.dumps({"provenance": {"options": opts, "seeds": {"static": 0}}}))
    assert study_task.identification_done(path, "d.h5", _asked(**spec))
    assert study_task.identification_done(path, "d.h5", _asked(**spec, samples_per_step=1))
    assert not study_task.identification_done(path, "d.h5", _asked(**spec, samples_per_step=2))
    assert not study_task.identification_done(path, "other.h5", _asked(**spec))      # other data
    path.write_text(json.dumps({"provenance": {"options": {**opts, "samples_per_step": 2},
                                               "seeds": {"static": 0}}}))
    assert study_task.identification_done(path, "d.h5", _asked(**spec, samples_per_step=2))
    assert not study_task.identification_done(path, "d.h5", _asked(**spec))


def test_identification_with_other_joint_options_is_redone(tmp_path):
    """An identification without the joint fit is not taken for one asked with it, nor
    one whose second pass ran on another grid (or was skipped); with one round the joint
    fit is never made, so asking for it changes nothing."""
    path = tmp_path / "animal_1.json"
    spec = dict(max_rounds=2)
    opts = dict(data="d.h5", starts=1, static_starts=1, max_rounds=2, ipopt={})

    def write(**o):
        path.write_text(json.dumps({"provenance": {"options": {**opts, **o},
                                                   "seeds": {"static": 0}}}))

    def done(**kw):
        return study_task.identification_done(path, "d.h5", _asked(**{**spec, **kw}))

    write(joint=False)
    assert done()
    assert not done(joint=True)
    write(joint=True, joint_dxi=0.025)
    assert done(joint=True)
    assert done(joint=True, joint_dxi=0.025)
    assert not done(joint=True, joint_dxi=0.0125)
    assert not done(joint=True, joint_dxi=0)
    assert not done()
    write(joint=True)                               # second pass skipped (joint_dxi 0)
    assert done(joint=True, joint_dxi=0)
    assert not done(joint=True)
    spec["max_rounds"] = 1
    opts["max_rounds"] = 1
    write(joint=False)
    assert done(joint=True)
    # the study asks every animal's identification for its options as they are
    o = study.StudySettings(data="d.h5", starts=1, static_starts=1, max_rounds=2,
                            joint=True, joint_dxi=0.0125).resolved().identify_settings()
    assert (o.joint, o.joint_dxi) == (True, 0.0125)
    assert IdentifySettings.from_dict(o.to_dict()) == o       # (the task's spec holds a dict)


def test_identification_with_another_refinement_solver_is_redone(tmp_path):
    """--refine-solver takes part in the resume check as the identification records it:
    only where it applies (the joint fit's second pass)."""
    path = tmp_path / "animal_1.json"
    spec = dict(max_rounds=2, joint=True)
    opts = dict(data="d.h5", starts=1, static_starts=1, max_rounds=2, ipopt={}, joint=True,
                joint_dxi=0.025)

    def write(**o):
        path.write_text(json.dumps({"provenance": {"options": {**opts, **o},
                                                   "seeds": {"static": 0}}}))

    def done(**kw):
        return study_task.identification_done(path, "d.h5", _asked(**{**spec, **kw}))

    write()
    assert done()
    assert not done(refine_solver="trf")
    write(refine_solver="trf")
    assert done(refine_solver="trf")
    assert not done()
    # without the second pass (or the joint fit) it does not apply, nor is it recorded
    opts.update(joint_dxi=None)
    write()
    assert done(joint_dxi=0, refine_solver="trf")
    o = study.StudySettings(data="d.h5", starts=1, static_starts=1, max_rounds=2, joint=True,
                            refine_solver="trf").resolved().identify_settings()
    assert o.refine_solver == "trf"
    with pytest.raises(UserError, match="--refine-solver newton"):
        study.StudySettings(data="d.h5", refine_solver="newton").resolved()
    # the settings' list (kept free of CasADi imports) is the library's and the command
    # line's
    from huxley_casadi.cli import build_parser
    from huxley_casadi.estimation import SOLVERS
    assert REFINE_SOLVERS == SOLVERS
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name in ("identify", "study"):
        (act,) = [a for a in sub.choices[name]._actions if a.dest == "refine_solver"]
        assert tuple(act.choices) == REFINE_SOLVERS, name


# -- a finished study and its report ------------------------------------------------------------
def test_study_runs_every_stage(done):
    assert done["rc"] == 0
    for k in ("1", "2"):
        st = done["state"]["tasks"][k]["stages"]
        assert st["identification"]["status"] == "skipped"
        for s in ("checks", "energetics", "energetics_truth"):
            assert st[s]["status"] == "done", (k, s)
    assert done["state"]["errors"] == []
    out = done["out"]
    for f in ("report.md", "report.html", "crossval/crossval.json", "checks/checks_1.json",
              "energetics/energetics_2.json", "energetics_truth/energetics_1.json",
              "logs/animal_1.log"):
        assert (out / f).exists(), f
    for f in ("fig2_force_length.png", "fig3_animal_1.png", "fig3_animal_2.png",
              "fig4_metabolic.png", "table4_crossval.png"):
        png = out / "figures" / f
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000, f
    # the workers' progress reaches the study directory and ends in the finished state
    for k in ("1", "2"):
        assert json.loads((out / f"logs/animal_{k}.progress.json").read_text())["state"] == "done"


def test_checks_are_the_data_and_the_model(done, tiny):
    """Fig. 2 points: the static fit's window means (trapezoidal, docs/model.md §8 step 1) of
    the measured force and of the model simulated with the identified parameters; the
    truth's dynamic RMSE_rel is Eqn 14."""
    from huxley_casadi.problems import static

    a = load_animals(tiny)[1]
    chk = json.loads((done["out"] / "checks" / "checks_1.json").read_text())
    P = hc.Parameters.from_dict(done["ident"][1]["parameters"])
    fl = static.force_length_trials(a.trials)
    pts = chk["force_length"]
    assert [p["trial"] for p in pts] == [tr.name for tr in fl]

    def mean(tr, y, w):
        m = (tr.t >= w[0]) & (tr.t <= w[1])
        return trapezoid_weights(tr.t[m]) @ y[m]

    for p, tr in zip(pts, fl):
        wp, wa = static.windows(tr, P.pulse_width)
        assert p["passive_measured"] == pytest.approx(mean(tr, tr.force, wp), rel=1e-12)
        assert p["active_measured"] == pytest.approx(mean(tr, tr.force, wa), rel=1e-12)
        assert p["offset"] == pytest.approx(np.median(tr.l_mtc) - P.l_mtc_opt, abs=1e-12)
    tr = fl[1]
    # (the checks simulate on the fits' steps: a Simulator without time-step control,
    # so that the fitted model is compared with the data as the fit saw it)
    F = hc.Simulator(tr).run(P).force
    wp, wa = static.windows(tr, P.pulse_width)
    assert pts[1]["active_model"] == pytest.approx(mean(tr, F, wa), rel=1e-9)
    assert pts[1]["passive_model"] == pytest.approx(mean(tr, F, wp), rel=1e-9)
    # fitted model and data agree to the noise (the fake identification is the truth)
    for p in pts:
        assert abs(p["active_model"] - p["active_measured"]) < 0.02 * P.F_max
    # the truth is the fake identification here, so its RMSE is the identification's
    assert chk["truth_dynamic"]["rmse_rel"] == pytest.approx(done["ident"][1]["rmse_rel"],
                                                             rel=1e-9)


def test_reported_numbers_do_not_depend_on_what_the_process_simulated_before(tiny):
    """The checks' RMSE_rel and a cross-validation row of the truth parameters are the
    same after the process's re-used simulators were refined for far-off parameter values
    (as a fit's trial points refine them) as in a fresh process. They were not: 6e-7 of
    the RMSE_rel apart, which failed the rel-1e-9 check above under pytest-xdist."""
    from huxley_casadi import estimation
    from huxley_casadi.problems import crossval

    t = read_provenance(tiny)["truth"]["1"]
    P = hc.Parameters(**{n: float(t[n]) for n in hc.Parameters.NAMES})
    trials = load_animals(tiny)[1].trials
    estimation.clear_simulators()
    fresh = dynamic_rmse(P, trials, P.F_max)["rmse_rel"]
    row, *_ = crossval._row("1", trials, P, ["1"], [{n: getattr(P, n) for n in DYNAMIC}])
    # far-off values (a compliant SEE, fast activation) make the re-used simulators refine
    far = P.replace(eps_see=4 * P.eps_see, tau_act=0.2 * P.tau_act)
    sims = [estimation.simulator(tr, "collocation", P.pulse_width)
            for tr in trials if tr.kind in ("sinusoid", "force_frequency")]
    before = [int(s.substeps.sum()) for s in sims]
    for s in sims:
        s.run(far)
    assert any(int(s.substeps.sum()) > b for s, b in zip(sims, before))
    assert dynamic_rmse(P, trials, P.F_max)["rmse_rel"] == pytest.approx(fresh, rel=1e-13)
    # a row is the same after that history as in a fresh process (its own simulators)
    assert crossval._row("1", trials, P, ["1"], [{n: getattr(P, n) for n in DYNAMIC}])[0] == row
    assert row[0] == pytest.approx(fresh, rel=1e-13)
    estimation.clear_simulators()


def test_crossvalidation_names_the_pair_of_a_simulation_warning(tiny, monkeypatch):
    """A simulation's warning (here: every one, with the edge tolerance below zero) comes
    back with the cross-validation, naming the data's animal and the parameters' animal —
    the warning itself names only its trial (a study printed "trial 'sin_0.50mm_3Hz_ecc':
    attached fraction 1.7e-05 at the edge", from a worker, for an unknown pair)."""
    from huxley_casadi.problems import crossval
    from huxley_casadi.simulation import result as sim_result   # (where EDGE_TOL is read)

    t = read_provenance(tiny)["truth"]["1"]
    P = hc.Parameters(**{n: float(t[n]) for n in hc.Parameters.NAMES})
    trials = [tr for tr in load_animals(tiny)[1].trials if tr.kind == "sinusoid"][:1]
    # (animal 2: another F_max, so that its row differs, and another g3)
    fits = {"1": P, "2": P.replace(g3=0.9 * P.g3, F_max=1.05 * P.F_max)}
    cv = crossval.crossval_matrix({"1": trials, "2": trials}, fits, workers=1)
    assert cv.warnings == []
    # the rows in two processes: the same matrix, in the animals' order
    cv2 = crossval.crossval_matrix({"1": trials, "2": trials}, fits, workers=2)
    np.testing.assert_array_equal(cv2.matrix, cv.matrix)
    assert not np.allclose(cv.matrix[0], cv.matrix[1])
    monkeypatch.setattr(sim_result, "EDGE_TOL", -1.0)
    cv = crossval.crossval_matrix({"1": trials, "2": trials}, fits, workers=1)
    name = trials[0].name
    assert [w.split(": trial")[0] for w in cv.warnings] == [
        f"data of animal {a}, parameters of animal {b}" for a in "12" for b in "12"]
    assert all(f"trial {name!r}: attached fraction" in w for w in cv.warnings)
    assert cv.to_dict()["warnings"] == cv.warnings
    assert np.all(np.isfinite(cv.matrix)) and cv.matrix[0, 0] < cv.matrix[0, 1]


def test_report_tables_hold_the_result_files(done):
    out = done["out"]
    t3 = _csv(out / "tables" / "table3_dynamic.csv")
    head = t3[0]
    assert head[:7] == ["animal"] + [f"{n} [{report.SI_UNIT[n]}]" for n in DYNAMIC]
    for row in t3[1:]:
        k = int(row[0])
        d = done["ident"][k]
        for j, n in enumerate(DYNAMIC):
            assert float(row[1 + j]) == pytest.approx(d["dynamic"][n], rel=1e-12)
            # the article's Table 3 beside ours
            assert float(row[8 + j]) == pytest.approx(lemaire2025.TABLE3[k][j], rel=1e-12)
        assert float(row[7]) == pytest.approx(d["rmse_rel"], rel=1e-12)
    t2 = _csv(out / "tables" / "table2_static.csv")
    for row in t2[1:]:
        d = done["ident"][int(row[0])]
        for j, n in enumerate(STATIC):
            assert float(row[1 + j]) == pytest.approx(d["static"][n], rel=1e-12)
    # recovered against truth: the fake identification is the truth, so every error is 0
    rec = _csv(out / "tables" / "recovery.csv")
    assert [r[0] for r in rec[1:]] == ["1", "2"]
    for r in rec[1:]:
        assert all(abs(float(v)) < 1e-12 for v in r[1:11])
        assert r[-2:] == ["True", "recovered"]
    # Table 4 in the article's layout (rows: parameter sets, columns: data), the transpose
    # of crossval.json; its diagonal is each animal's own RMSE_rel; the last column is each
    # parameter set's mean over the other animal's data
    cv = json.loads((out / "crossval" / "crossval.json").read_text())
    t4 = _csv(out / "tables" / "table4_crossval.csv")
    assert t4[0] == ["parameters \\ data", "1", "2", "mean over the others' data"]
    m = np.array([[float(v) for v in r[1:3]] for r in t4[1:]])
    np.testing.assert_allclose(m, np.array(cv["matrix"]).T, rtol=1e-12)
    assert [float(r[3]) for r in t4[1:]] == pytest.approx([m[0, 1], m[1, 0]], rel=1e-12)
    for i, k in enumerate((1, 2)):
        assert m[i, i] == pytest.approx(done["ident"][k]["rmse_rel"], rel=1e-6)
    # the starts: the solver's status code in the CSV, in words in the report
    st = _csv(out / "tables" / "starts.csv")
    for row in st[1:]:
        s = done["ident"][int(row[0])]["starts"][int(row[1])]
        assert row[2] == s["status"] and row[3] == report.formatting.status_words(s["status"])
        assert float(row[7]) == pytest.approx(s["rmse_rel"], rel=1e-12)
    # Table 5: the energetics results and the article's Table 5
    t5 = _csv(out / "tables" / "table5_energetics.csv")
    for row in t5[1:]:
        k = int(row[0])
        e = json.loads((out / "energetics" / f"energetics_{k}.json").read_text())
        assert float(row[1]) == pytest.approx(e["c1"], rel=1e-12)
        assert float(row[5]) == pytest.approx(e["c3"], rel=1e-12)
        assert float(row[7]) == pytest.approx(e["rmse_pct"], rel=1e-12)
        assert float(row[14]) == lemaire2025.TABLE5[k][2]


def test_report_text(done):
    md = (done["out"] / "report.md").read_text()
    html = (done["out"] / "report.html").read_text()
    for s in ("Summary: this study against the article", "Table 2", "Table 3", "Table 4",
              "Table 5", "Recovered against truth", "5.1 ± 1.6 (Table 3)", "2.3 ± 0.8 (text)",
              "11.4 ± 2.8 (text", "17.4 ± 12.8 (Table 5); the text says 20.3 (s.d. 12.6)",
              "1.8 ± 1.7 (text), 7 animals", "1.2 ± 0.7 (text), 9 animals", "Provenance",
              # the procedure (one round: no joint fit)
              "1 static/dynamic rounds, the alternation alone, one collocation step per sample"):
        assert s in md, s
    # the first lines: what was fitted, how well, and the recovery of the truth
    head = md.split("## Summary")[0]
    assert head.index("Fitted: the model's static parameters") < head.index("How well:") \
        < head.index("Every fit recovered the truth: both animals") < head.index("Data: ")
    assert "- animal 1: recovered" in md and "- animal 2: recovered" in md
    assert "within tolerance" not in md and "Stalled_Cost" not in md
    # the figures in the article's order; the HTML embeds every one (no file beside it
    # needed) and links the CSV files
    imgs = [ln.split("](")[1].rstrip(")") for ln in md.splitlines() if ln.startswith("![")]
    assert imgs == ["figures/fig2_force_length.png", "figures/table4_crossval.png",
                    "figures/fig3_animal_1.png", "figures/fig3_animal_2.png",
                    "figures/fig4_metabolic.png"]
    embedded = [base64.b64decode(x.split('"')[0])
                for x in html.split('<img src="data:image/png;base64,')[1:]]
    assert embedded == [(done["out"] / p).read_bytes() for p in imgs]
    assert 'href="tables/table5_energetics.csv"' in html and "<caption>" not in html
    n_tables = sum(ln.startswith("|---") for ln in md.splitlines())
    assert html.startswith("<!DOCTYPE html>") and html.count("<table>") == n_tables >= 7


def test_rerun_resumes_without_redoing(done, tiny):
    out = done["out"]
    before = (out / "energetics" / "energetics_1.json").read_bytes()
    s = study.run_study(study.StudySettings(data=str(tiny), out=str(out), starts=1,
                                            static_starts=1, max_rounds=1, workers=1,
                                            samples_per_step=1),
                        stream=io.StringIO())
    assert s.exit_code == 0
    for k in ("1", "2"):
        assert {v["status"] for v in s.tasks[k]["stages"].values()} == {"skipped"}
    assert s.crossval["status"] == "skipped"
    assert (out / "energetics" / "energetics_1.json").read_bytes() == before


def test_other_options_redo_the_identification(done, tiny, tmp_path):
    """Results made with other options are not taken: with --max-iter 1 the identification
    runs and fails (a solver failure: exit code 3), and the report says so."""
    out = tmp_path / "s"
    shutil.copytree(done["out"] / study_task.IDENT_DIR, out / study_task.IDENT_DIR)
    rc = cli.main(["study", "--data", str(tiny), "--out", str(out), "--animals", "1", *OPTS,
                   "--max-iter", "1", "--quiet"])
    assert rc == EXIT_SOLVER_FAILURE == 3
    state = json.loads((out / "study.json").read_text())
    (err,) = state["errors"]
    assert err["animal"] == "1" and err["stage"] == "identification" and err["kind"] == "solver"
    md = (out / "report.md").read_text()
    assert "## Failures" in md and "no start converged" in md


def test_dask_scheduler(done, tiny):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        s = study.run_study(study.StudySettings(data=str(tiny), out=str(done["out"]), starts=1,
                                                static_starts=1, max_rounds=1,
                                                samples_per_step=1,
                                                scheduler=cluster.scheduler_address),
                            stream=io.StringIO())
    assert s.exit_code == 0 and set(s.tasks) == {"1", "2"}
    assert s.tasks["1"]["stages"]["identification"]["status"] == "skipped"


def test_quick_study(tiny, tmp_path):
    """--quick: the study runs on DIR/quick_data.h5 (here: identical trials, one animal)."""
    out = tmp_path / "q"
    out.mkdir()
    quick.write_quick_data(tiny, out / quick.QUICK_DATA, [2])
    # a finished identification with the quick study's options (as identify records them)
    ident = study.StudySettings(data=str(tiny), quick=True).resolved().identify_settings()
    a = ident.applied()
    fake_identification(out / study_task.IDENT_DIR, out / quick.QUICK_DATA, (2,),
                        max_rounds=ident.max_rounds)
    f = out / study_task.IDENT_DIR / "animal_2.json"
    d = json.loads(f.read_text())
    d["provenance"]["options"].update(samples_per_step=ident.samples_per_step, joint=a.joint,
                                      joint_dxi=a.joint_dxi, refine_solver=a.refine_solver,
                                      joint_single_pass=a.joint_single_pass)
    f.write_text(json.dumps(d))
    rc = cli.main(["study", "--quick", "--data", str(tiny), "--out", str(out), "--animals", "2",
                   "--workers", "1", "--quiet"])
    assert rc == 0
    state = json.loads((out / "study.json").read_text())
    assert state["work_data"] == str(out / quick.QUICK_DATA)
    assert state["tasks"]["2"]["stages"]["identification"]["status"] == "skipped"
    md = (out / "report.md").read_text()
    assert "**quick**" in md and "needs at least two identified animals" in md


def test_the_report_lists_the_crossvalidation_warnings(done, tmp_path):
    out = tmp_path / "study"
    shutil.copytree(done["out"], out)
    f = out / "crossval" / "crossval.json"
    cv = json.loads(f.read_text())
    assert not cv["warnings"] and "simulations warned" not in (out / "report.md").read_text()
    w = "data of animal 1, parameters of animal 2: trial 'x': attached fraction 1.7e-05 at the edge"
    f.write_text(json.dumps({**cv, "warnings": [w]}))
    report.write_report(out)
    md = (out / "report.md").read_text()
    assert "The simulations warned:" in md and f"- {w}" in md


def test_report_only_and_empty_directory(done, tmp_path, capsys):
    assert cli.main(["study", "--out", str(done["out"]), "--report-only", "--quiet"]) == 0
    assert "report:" in capsys.readouterr().out
    with pytest.raises(UserError, match="no study results"):
        report.write_report(tmp_path)


def test_blocks_render_to_markdown_and_html(tmp_path):
    blocks = [report.H(1, "Title <x>"), report.P("a `code` and **bold** & more"),
              report.T(["a|b", "c"], [["1", "<2>"]], "cap"), report.F("figures/x.png", "fig"),
              report.L(["one", "two"])]
    md = report.to_markdown(blocks)
    assert "# Title <x>" in md and "| a\\|b | c |" in md and "![fig](figures/x.png)" in md
    assert "- one\n- two" in md
    html = report.to_html(blocks, "t")
    assert "<h1>Title &lt;x&gt;</h1>" in html and "<code>code</code>" in html
    assert "<strong>bold</strong> &amp; more" in html and "<td>&lt;2&gt;</td>" in html
    assert '<img src="figures/x.png"' in html and "<li>two</li>" in html
    # given the report's directory, a figure is embedded; links and italics render
    (tmp_path / "figures").mkdir()
    (tmp_path / "figures" / "x.png").write_bytes(b"\x89PNG fake")
    html = report.to_html(blocks + [report.P("see [t.csv](tables/t.csv) and *this*")], "t",
                          base=tmp_path)
    b64 = base64.b64encode(b"\x89PNG fake").decode()
    assert f'src="data:image/png;base64,{b64}"' in html
    assert '<a href="tables/t.csv">t.csv</a>' in html and "<em>this</em>" in html
