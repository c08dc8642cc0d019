"""The ``huxley-casadi`` console script end to end: every subcommand on a tiny dataset,
the exit codes (0 ok, 1 bad input with a one-line message, 3 solver failure), ``--help``
of every subcommand and of every script in ``scripts/``.

The tiny dataset: animals 1 and 2 of the shipped virtual laboratory with three
force–length trials, one force–frequency and one short sinusoid trial (the dynamic fit),
three metabolic trials and one after blebbistatin, and the file's truth parameters.
Animal 1 is identified for real (one start, one round); animal 2 gets its truth
parameters in the identification format, so that cross-validation has two animals.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import huxley_casadi as hc
from huxley_casadi import cli
from huxley_casadi.cost import rmse_rel
from huxley_casadi.errors import EXIT_SOLVER_FAILURE
from huxley_casadi.csv_import import export_csv
from huxley_casadi.estimation import fresh_simulator
from huxley_casadi.io import Animal, load_animals, read_provenance, write_animals
from huxley_casadi.parameters import DYNAMIC, STATIC

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "data" / "virtual_lab.h5"
TINY = ("fl_-0.50mm", "fl_0.00mm", "fl_+0.50mm", "ff_100Hz", "sin_0.10mm_4Hz_con",
        "met_0.25mm_2Hz_con", "met_0.50mm_2Hz_con", "met_0.25mm_3Hz_con",
        "met_bleb_0.25mm_2Hz_con")
DYN = ("ff_100Hz", "sin_0.10mm_4Hz_con")
#: the identification run of these tests (small, so that it takes seconds)
# (one round: no joint fit; one step per sample, as fake_identification records)
IDENT = ["--starts", "1", "--static-starts", "1", "--max-rounds", "1", "--workers", "1",
         "--samples-per-step", "1"]
SUBCOMMANDS = ("simulate", "check", "import", "plot", "lab", "identify", "crossval",
               "energetics", "study", "export", "design")

pytestmark = pytest.mark.skipif(not SHIPPED.exists(), reason="data/virtual_lab.h5 not generated")


def tiny_dataset(path: Path, animals=(1, 2), names=TINY) -> Path:
    """A subset of the shipped virtual lab (trials ``names`` of ``animals``, and their truth)."""
    full = load_animals(SHIPPED, smooth_length=False)
    prov = read_provenance(SHIPPED)
    sub = [Animal(id=a.id, mass=a.mass, fibre_length_rest=a.fibre_length_rest,
                  temperature=a.temperature, notes="tiny test subset",
                  trials=[a.trial(n) for n in names])
           for a in (full[k] for k in animals)]
    keep = {k: v for k, v in prov.items() if k != "truth"}
    keep["truth"] = {str(k): prov["truth"][str(k)] for k in animals}
    write_animals(path, sub, provenance=keep)
    return path


def truth_as_identification(data: Path, k, like: dict | None = None) -> dict:
    """Animal k's truth parameters in the identification's ``animal_K.json`` format; with
    ``like`` (another result) its provenance is copied, so that a study takes the file as
    made with the same options."""
    t = read_provenance(data)["truth"][str(k)]
    P = hc.Parameters(**{n: float(t[n]) for n in hc.Parameters.NAMES})
    a = load_animals(data)[k]
    dyn = [tr for tr in a.trials if tr.kind in ("force_frequency", "sinusoid")]
    # simulated as the fits and the cross-validation simulate (one step per sample
    # interval: estimation.fresh_simulator), not with simulate()'s step control
    r = rmse_rel([tr.t for tr in dyn],
                 [fresh_simulator(tr, "collocation", P.pulse_width).run(P).force for tr in dyn],
                 [tr.force for tr in dyn], P.F_max)
    prov = dict(like["provenance"]) if like else {"options": {}}
    prov["options"] = {**prov.get("options", {}), "animal": str(k)}
    return {"animal": k, "static": {n: getattr(P, n) for n in STATIC},
            "dynamic": {n: getattr(P, n) for n in DYNAMIC}, "rmse_rel": r,
            "static_rmse": 0.5, "starts": [], "fim": None, "parameters": P.to_dict(),
            "provenance": prov, "note": "the truth, written by the test"}


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    return dict(dir=d, data=tiny_dataset(d / "tiny.h5"))


def run(argv, capsys) -> tuple[int, str, str]:
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


# -- registration and help -----------------------------------------------------------------
def test_every_subcommand_is_registered_and_answers_help(capsys):
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert set(sub.choices) == set(SUBCOMMANDS)
    # each help states units or defaults where the command has them
    expect = {"simulate": ("[N]", "[m]", "default"), "lab": ("W/kg", "F_max", "default"),
              "identify": ("[N]", "[s]", "default"), "crossval": ("%", "default"),
              "energetics": ("W/kg", "default"), "study": ("[J/kg]", "default", "Exit codes"),
              "export": ("[h]", "default"), "import": ("mm", "SI"), "plot": ("[mN]", "[s]"),
              "check": ("FILE", "Exit code"), "design": ("default", "Exit codes")}
    for name in SUBCOMMANDS:
        with pytest.raises(SystemExit) as e:
            cli.main([name, "--help"])
        assert e.value.code == 0, name
        text = capsys.readouterr().out
        assert text.startswith(f"usage: huxley-casadi {name}"), name
        for s in expect[name]:
            assert s in text, (name, s)


def test_no_command_prints_help_and_exits_1(capsys):
    assert cli.main([]) == 1
    assert "COMMAND" in capsys.readouterr().out


@pytest.mark.parametrize("script", sorted(p.name for p in (ROOT / "scripts").glob("*.py")))
def test_every_script_answers_help(script):
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / script), "--help"],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.lstrip().startswith("usage:"), f"{script}: {p.stdout[:200]!r}"


# -- data: check, import, plot, lab, simulate ---------------------------------------------
def test_check(work, capsys):
    rc, out, _ = run(["check", "--data", work["data"]], capsys)
    assert rc == 0 and str(work["data"]) in out
    bad = work["dir"] / "not_hdf5.h5"
    bad.write_text("not an HDF5 file")
    rc, out, _ = run(["check", "--quiet", "--data", bad], capsys)
    assert rc == 1 and "error" in out and str(bad) in out


def test_import_round_trip(work, capsys):
    a = load_animals(work["data"], smooth_length=False)[1]
    manifest = export_csv(a, work["dir"] / "csv", units={"time": "ms", "length": "mm",
                                                         "force": "mN", "mass": "mg"})
    out = work["dir"] / "imported.h5"
    rc, text, _ = run(["import", manifest, "--out", out], capsys)
    assert rc == 0 and f"wrote {out}" in text
    b = load_animals(out, smooth_length=False)[1]
    assert b.trial_names == a.trial_names
    for ta, tb in zip(a.trials, b.trials):
        np.testing.assert_allclose(tb.force, ta.force, rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(tb.l_mtc, ta.l_mtc, rtol=1e-12)
    # the same import again: the file exists, nothing is overwritten without --force
    rc, _, err = run(["import", manifest, "--out", out], capsys)
    assert rc == 1 and "exists" in err


def test_plot(work, capsys):
    png = work["dir"] / "look.png"
    rc, out, _ = run(["plot", "--data", work["data"], "--animal", "1", "--trial",
                      "sin_0.10mm_4Hz_con", "--out", png], capsys)
    assert rc == 0 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rc, _, err = run(["plot", "--data", work["data"], "--animal", "7", "--trial", "x"], capsys)
    assert rc == 1 and "no animal '7'" in one_line(err)


def test_lab_one_trial(work, capsys):
    """``lab`` regenerates one trial of the shipped file: same protocol, same seed."""
    prov = read_provenance(SHIPPED)
    out = work["dir"] / "lab.h5"
    rc, text, _ = run(["lab", "--out", out, "--animals", "1", "--trials", "fl_0.00mm",
                       "--c12-factor", prov["c12_factor"], "--quiet"], capsys)
    assert rc == 0, text
    a = load_animals(out, smooth_length=False)[1]
    ref = load_animals(SHIPPED, smooth_length=False)[1].trial("fl_0.00mm")
    (tr,) = a.trials
    assert tr.name == "fl_0.00mm"
    np.testing.assert_array_equal(tr.t, ref.t)
    np.testing.assert_array_equal(tr.l_mtc, ref.l_mtc)
    np.testing.assert_array_equal(tr.pulse_times, ref.pulse_times)
    F_max = read_provenance(out)["truth"]["1"]["F_max"]
    assert np.max(np.abs(tr.force - ref.force)) < 0.01 * F_max
    assert read_provenance(out)["seed"] == prov["seed"]
    rc, _, err = run(["lab", "--out", out, "--animals", "1", "--trials", "fl_0.00mm",
                      "--quiet"], capsys)
    assert rc == 1 and "exists" in one_line(err)


def test_simulate_writes_the_model_outputs(work, capsys):
    csv_path = work["dir"] / "sim.csv"
    rc, out, _ = run(["simulate", "--data", work["data"], "--animal", "1", "--trial",
                      "ff_100Hz", "--out", csv_path], capsys)
    assert rc == 0 and "RMSE_rel vs measured" in out
    with open(csv_path) as f:
        header = next(csv.reader(f))
    assert header[:3] == ["t [s]", "force [N]", "f_ce [N]"] and "p_tot [W/kg]" in header
    data = np.loadtxt(csv_path, delimiter=",", skiprows=1)
    tr = load_animals(work["data"])[1].trial("ff_100Hz")
    ref = hc.simulate(hc.Parameters.virtual_animal(1), tr)
    np.testing.assert_allclose(data[:, 1], ref.force, rtol=1e-9, atol=1e-12)
    # a user error: one line naming the file, animal and trial
    rc, _, err = run(["simulate", "--data", work["data"], "--animal", "1", "--trial", "nope"],
                     capsys)
    assert rc == 1
    line = one_line(err)
    assert "nope" in line and "animal 1" in line and str(work["data"]) in line
    rc, _, err = run(["simulate", "--data", work["dir"] / "missing.h5", "--animal", "1",
                      "--trial", "ff_100Hz"], capsys)
    assert rc == 1 and "missing.h5" in one_line(err)


# -- identification, cross-validation, energetics, export, study ----------------------------
#: a real identification takes minutes on a loaded 2-core machine (the static fit alone
#: needs 20–30 IPOPT iterations): run it only when asked
SLOW = pytest.mark.skipif(not os.environ.get("HUXLEY_CASADI_SLOW_TESTS"),
                          reason="a real identification takes minutes; set "
                                 "HUXLEY_CASADI_SLOW_TESTS=1 to run it")


def fake_identification(out: Path, data: Path, animals, starts=1, static_starts=1,
                        max_rounds=1, seed=0) -> dict:
    """The truth of each animal written as a finished identification in ``out``, with the
    provenance of ``huxley-casadi identify --starts … --static-starts … --max-rounds …``
    on ``data`` (so that a study with these options takes them as done)."""
    out.mkdir(parents=True, exist_ok=True)
    like = {"provenance": {"options": dict(data=str(data), starts=starts,
                                           static_starts=static_starts, max_rounds=max_rounds,
                                           ipopt={}),
                           "seeds": dict(static=seed, dynamic=seed + 1), "wall_time": 0.0}}
    res = {}
    for k in animals:
        res[k] = truth_as_identification(data, k, like=like)
        (out / f"animal_{k}.json").write_text(json.dumps(res[k]))
    return res


@pytest.fixture(scope="module")
def identified(work):
    """Animals 1 and 2 with their truth parameters as identification results."""
    out = work["dir"] / "study" / "identification"
    return dict(dir=out, d=fake_identification(out, work["data"], (1, 2)))


def test_identify_solver_failure_exits_3(work, capsys):
    """End to end, the failure path: one IPOPT iteration cannot converge; the message is
    one line with the IPOPT status, nothing is accepted silently."""
    out = work["dir"] / "fail"
    rc, _, err = run(["identify", "--data", work["data"], "--animal", "1", "--out", out,
                      *IDENT, "--max-iter", "1", "--quiet"], capsys)
    assert rc == EXIT_SOLVER_FAILURE == 3
    line = one_line(err)
    assert "solver failure" in line and "Maximum_Iterations_Exceeded" in line
    assert not (out / "animal_1.json").exists()
    # the finished (failed) start is in the checkpoint
    ck = json.loads((out / "animal_1.checkpoint.json").read_text())
    (entry,) = ck["problems"].values()
    assert entry["starts"]["0"]["status"] == "Maximum_Iterations_Exceeded"


def test_identify_bad_input_exits_1(work, capsys):
    rc, _, err = run(["identify", "--data", work["data"], "--animal", "9", "--out",
                      work["dir"] / "bad", *IDENT], capsys)
    assert rc == 1 and "no animal '9'" in one_line(err)
    rc, _, err = run(["identify", "--data", work["data"], "--animal", "1", "--out",
                      work["dir"] / "bad", "--starts", "0"], capsys)
    assert rc == 1 and "--starts" in one_line(err)
    rc, _, err = run(["identify", "--data", work["data"], "--animal", "1", "--out",
                      work["dir"] / "bad", "--samples-per-step", "0"], capsys)
    assert rc == 1 and "--samples-per-step" in one_line(err)


@SLOW
def test_identify_writes_a_consistent_result_and_resumes(work, capsys):
    out = work["dir"] / "ident_real"
    argv = ["identify", "--data", work["data"], "--animal", "1", "--out", out, *IDENT]
    rc, _, err = run(argv + ["--quiet"], capsys)
    assert rc == 0, err
    d = json.loads((out / "animal_1.json").read_text())
    for k in ("animal", "static", "dynamic", "rmse_rel", "starts", "fim", "provenance"):
        assert k in d, k
    assert set(d["static"]) == set(STATIC) and set(d["dynamic"]) == set(DYNAMIC)
    assert d["starts"][0]["accepted"] and not d["starts"][0]["failed"]
    # the written RMSE_rel is Eqn 14 of the written parameters on the dynamic trials
    P = hc.Parameters.from_dict(d["parameters"])
    a = load_animals(work["data"])[1]
    dyn = [a.trial(n) for n in DYN]
    # simulated as the fits and the cross-validation simulate (one step per sample
    # interval: estimation.fresh_simulator), not with simulate()'s step control
    r = rmse_rel([tr.t for tr in dyn],
                 [fresh_simulator(tr, "collocation", P.pulse_width).run(P).force for tr in dyn],
                 [tr.force for tr in dyn], P.F_max)
    assert d["rmse_rel"] == pytest.approx(r, rel=1e-6)
    assert 0.9 * a.fibre_length_rest <= d["static"]["l_ce_opt"] <= 1.1 * a.fibre_length_rest
    for suffix in ("_static.csv", "_dynamic.csv", "_starts.csv", ".checkpoint.json"):
        assert (out / f"animal_1{suffix}").exists()
    # rerunning resumes from the checkpoint and writes the same result
    rc, _, err = run(argv, capsys)
    assert rc == 0 and "resuming" in err
    d2 = json.loads((out / "animal_1.json").read_text())
    assert d2["dynamic"] == d["dynamic"] and d2["static"] == d["static"]


def test_crossval(work, identified, capsys):
    out = work["dir"] / "crossval"
    rc, text, _ = run(["crossval", "--data", work["data"], "--results", identified["dir"],
                       "--out", out, "--workers", "1"], capsys)
    assert rc == 0 and "off-diagonal" in text
    with open(out / "crossval.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0][1:] == ["1", "2"] and [r[0] for r in rows[1:]] == ["1", "2"]
    m = np.array(json.loads((out / "crossval.json").read_text())["matrix"])
    np.testing.assert_allclose([[float(v) for v in r[1:]] for r in rows[1:]], m, rtol=1e-5)
    # the diagonal is each animal's own fit (Eqn 14 of its parameters on its trials)
    assert m[0, 0] == pytest.approx(identified["d"][1]["rmse_rel"], rel=1e-9)
    assert m[1, 1] == pytest.approx(identified["d"][2]["rmse_rel"], rel=1e-9)
    assert np.all(m > 0) and (out / "crossval.png").stat().st_size > 5000


def test_energetics(work, identified, capsys):
    out = work["dir"] / "energetics"
    rc, text, _ = run(["energetics", "--data", work["data"], "--animal", "1", "--params",
                       identified["dir"] / "animal_1.json", "--out", out], capsys)
    assert rc == 0 and "c3 =" in text
    d = json.loads((out / "energetics_1.json").read_text())
    assert all(d[k] >= 0 for k in ("c1", "c2", "c3"))
    assert set(d["measured"]) == {n for n in TINY if n.startswith("met")}


def test_export(work, identified, capsys):
    out = work["dir"] / "export"
    rc, text, _ = run(["export", "--params", identified["dir"] / "animal_1.json", "--out", out,
                       "--dxi", "0.25", "--no-compile"], capsys)
    assert rc == 0 and "manifest" in text
    p = json.loads((out / "parameters.json").read_text())
    flat = p.get("values", p.get("parameters", p))
    for n in (*STATIC, *DYNAMIC):
        assert flat[n] == pytest.approx(identified["d"][1]["parameters"][n], rel=1e-15), n
    assert list(out.rglob("*.c")) and list(out.rglob("*.casadi"))


def test_study_takes_finished_identifications_and_writes_the_report(work, identified, capsys):
    """The study in the identification's directory, for animal 1: its result is taken as
    it is (same data, same options), the rest is run and the report written."""
    out = identified["dir"].parent
    rc, text, err = run(["study", "--data", work["data"], "--out", out, "--animals", "1",
                         *IDENT], capsys)
    assert rc == 0, err
    assert f"report: {out / 'report.md'}" in text
    state = json.loads((out / "study.json").read_text())
    st = state["tasks"]["1"]["stages"]
    assert st["identification"]["status"] == "skipped", st
    for s in ("checks", "energetics", "energetics_truth"):
        assert st[s]["status"] == "done", (s, st)
    assert list(state["tasks"]) == ["1"]
    md = (out / "report.md").read_text()
    for s in ("Table 2", "Table 3", "Table 4", "Table 5", "Fig. 2", "Fig. 3", "Fig. 4",
              "Recovered against truth", "needs at least two identified animals"):
        assert s in md, s
    for f in ("fig2_force_length.png", "fig3_animal_1.png", "fig4_metabolic.png"):
        assert (out / "figures" / f).read_bytes()[:4] == b"\x89PNG", f
    html = (out / "report.html").read_text()
    assert html.count("<img ") == md.count("![") == 3 and "<table>" in html


def test_study_bad_input_exits_1(work, capsys):
    rc, _, err = run(["study", "--data", work["dir"] / "missing.h5", "--out",
                      work["dir"] / "s"], capsys)
    assert rc == 1 and "missing.h5" in one_line(err)
    rc, _, err = run(["study", "--data", work["data"], "--out", work["dir"] / "s",
                      "--animals", "7"], capsys)
    assert rc == 1 and "no animal '7'" in one_line(err)
    rc, _, err = run(["study", "--data", work["data"], "--out", work["dir"] / "s",
                      "--workers", "0"], capsys)
    assert rc == 1 and "--workers" in one_line(err)
    rc, _, err = run(["study", "--data", work["data"], "--out", work["dir"] / "s",
                      "--quick", "--max-rounds", "1", "--joint"], capsys)
    assert rc == 1 and "--joint with --max-rounds 1" in one_line(err)


def test_joint_cost_line_ranks_the_trials_by_their_grid_error(work, identified, tmp_path, capsys):
    """scripts/joint_cost_line.py on an identification without the joint fit: the line
    starts at its static and dynamic values, ends at the truth (where the cost is the
    truth's), and --per-trial ranks every trial by the range of its cost difference
    between the two grids (a coarse second grid here: its step compiles in seconds)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "joint_cost_line", ROOT / "scripts" / "joint_cost_line.py")
    jcl = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(jcl)
    d = dict(identified["d"][1])
    d["static"] = {n: 1.02 * v for n, v in d["static"].items()}
    path = tmp_path / "animal_1.json"
    path.write_text(json.dumps(d))
    capsys.readouterr()
    assert jcl.main(["--result", str(path), "--data", str(work["data"]), "--dxi", "0.05,0.1",
                     "--alphas", "0,0.5,1", "--per-trial"]) == 0
    out = capsys.readouterr().out
    rows = {ln.split(" | ")[0][2:]: ln for ln in out.splitlines() if ln.startswith("| ")}
    c0, c1 = (float(rows[f"{a:+.2f}"].split(" | ")[1]) for a in (0.0, 1.0))
    assert c1 < c0                           # the truth fits the data better than +2 %
    names = [tr.name for tr in load_animals(work["data"])[1].trials
             if tr.kind in ("force_length", "sinusoid", "force_frequency")]
    ranked = [ln.split(" | ")[0][2:] for ln in out.splitlines()
              if ln.startswith("| ") and ln.split(" | ")[0][2:] in names]
    assert sorted(ranked) == sorted(names)
    spans = [float(rows[n].split(" | ")[1]) for n in ranked]
    assert spans == sorted(spans, reverse=True) and spans[0] > 0


def test_acceptance_report_only_judges_finished_results(work, identified, tmp_path, capsys):
    """scripts/acceptance_identification.py --report-only: the truth written as results
    passes every criterion; the rounds (with the free F_max of the first stage 2) are in
    the report; an animal without a result is a one-line error (exit 1)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "acceptance_identification", ROOT / "scripts" / "acceptance_identification.py")
    acc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(acc)
    out = tmp_path / "ident"
    out.mkdir()
    for k, d in identified["d"].items():
        d = dict(d, rounds=[
            dict(round=1, stage="static", values=d["static"], rmse=0.01, max_rel_change=None,
                 wall_time=60.0),
            dict(round=1, stage="dynamic", values=d["dynamic"], F_max=d["static"]["F_max"],
                 F_max_free=True, rmse_rel=d["rmse_rel"], wall_time=120.0)])
        (out / f"animal_{k}.json").write_text(json.dumps(d))
    (out / "animal_1_starts.csv").write_text("fit,start,wall_time [s]\na,1,60\nb,1,120\n")
    doc = tmp_path / "acc.md"
    argv = ["--data", str(work["data"]), "--animals", "1,2", "--out", str(out), "--doc",
            str(doc), "--report-only", "--quiet"]
    assert acc.main(argv) == 0
    md = doc.read_text()
    assert md.count("**pass**") == 2 and "FAIL" not in md
    assert "Animals judged: 1, 2 of the 2 in the file." in md
    assert "(1 dynamic and 1 static start(s) per animal," in md     # (IDENT's, recorded)
    assert "| 1 | 1 | dynamic |" in md and "(F_max free)" in md
    row1 = next(ln for ln in md.splitlines() if ln.startswith("| 1 | 0."))
    assert "| 3.0 |" in row1                       # 60 s + 120 s of starts, from the CSV
    stored = json.loads((out / "acceptance.json").read_text())
    assert sorted(stored) == ["1", "2"] and all(stored[k]["ok"] for k in stored)
    # a report of animal 1 alone takes its stored floor (no simulation) and keeps animal 2's
    floors = {k: v["floor"] for k, v in stored.items()}

    def no_simulation(*a, **kw):
        raise AssertionError("the truth was simulated again")

    truth_rmse, acc.truth_rmse = acc.truth_rmse, no_simulation
    assert acc.main([*argv[:2], "--animals", "1", *argv[4:]]) == 0
    stored = json.loads((out / "acceptance.json").read_text())
    assert sorted(stored) == ["1", "2"] and stored["1"]["floor"] == floors["1"]
    # another model revision (or data file, or grid) is another key: simulated again
    stored["1"]["floor_key"] += " (other)"
    (out / "acceptance.json").write_text(json.dumps(stored))
    with pytest.raises(AssertionError, match="simulated again"):
        acc.main([*argv[:2], "--animals", "1", *argv[4:]])
    acc.truth_rmse = truth_rmse
    capsys.readouterr()
    assert acc.main([*argv[:2], "--animals", "1,3", *argv[4:]]) == 1
    assert "animal_3.json" in one_line(capsys.readouterr().err)


def test_every_subcommand_follows_the_conventions():
    """One convention (commands/common.py): --quiet on every subcommand, --out with -o
    wherever there is an output, --data FILE for the recording read, --method the
    integrator, the exit codes in every --help."""
    from huxley_casadi.errors import EXIT_CODES_HELP

    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    reads_a_recording = {"simulate", "check", "plot", "identify", "crossval", "energetics",
                         "study", "design"}
    for name, p in sub.choices.items():
        opts = {s: a for a in p._actions for s in a.option_strings}
        assert "--quiet" in opts, name
        if "--out" in opts:
            assert opts["--out"] is opts["-o"], name
        else:
            assert name == "check", name
        assert ("--data" in opts) == (name in reads_a_recording), name
        if "--method" in opts:
            assert set(opts["--method"].choices) == {"collocation", "idas"}, name
        assert p.epilog == EXIT_CODES_HELP, name
    for name in ("simulate", "energetics", "export"):
        opts = {s for a in sub.choices[name]._actions for s in a.option_strings}
        assert {"--params", "--virtual"} <= opts, name
