"""The energetics command line: ``scripts/fit_energetics.py`` and
``huxley-casadi energetics`` end to end on one animal of the shipped virtual lab, the
tables and figures they write, ``--collect``, ``--help``, and bad input (one-line errors,
exit code 1; solver failure, exit code 3).

The subset: the first animal of ``data/virtual_lab.h5`` with one force–length trial (the
file checker wants one) and five metabolic trials — concentric and eccentric 0.25 mm, 2 Hz,
concentric 0.50 mm, 2 Hz, and both blebbistatin trials — plus its truth parameters.
"""
from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from huxley_casadi import cli, energetics as en
from huxley_casadi.errors import EXIT_SOLVER_FAILURE
from huxley_casadi.reporting import energetics_figures as figs
from huxley_casadi.reporting import energetics_tables as rep
from huxley_casadi.io import Animal, load_animals, read_provenance, write_animals
from huxley_casadi.parameters import DYNAMIC, STATIC
from huxley_casadi.simulation import SimulationError

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "data" / "virtual_lab.h5"
SCRIPT = ROOT / "scripts" / "fit_energetics.py"
KEEP = ("met_0.25mm_2Hz_con", "met_0.25mm_2Hz_ecc", "met_0.50mm_2Hz_con",
        "met_bleb_0.25mm_2Hz_con", "met_bleb_0.25mm_2Hz_ecc")

pytestmark = pytest.mark.skipif(not SHIPPED.exists(), reason="data/virtual_lab.h5 not generated")


def _subset(path: Path, names, animal: Animal, prov: dict) -> Path:
    fl = next(tr for tr in animal.trials if tr.kind == "force_length")
    trials = [fl] + [animal.trial(n) for n in names]
    sub = Animal(id=animal.id, mass=animal.mass, fibre_length_rest=animal.fibre_length_rest,
                 temperature=animal.temperature, notes="test subset", trials=trials)
    keep = {k: v for k, v in prov.items() if k != "truth"}
    keep["truth"] = {str(animal.id): prov["truth"][str(animal.id)]}
    write_animals(path, [sub], provenance=keep)
    return path


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    d = tmp_path_factory.mktemp("energetics_cli")
    animals = load_animals(SHIPPED)
    a = next(iter(animals.values()))
    prov = read_provenance(SHIPPED)
    sub = _subset(d / "sub.h5", KEEP, a, prov)
    nobleb = _subset(d / "nobleb.h5", [n for n in KEEP if "bleb" not in n], a, prov)
    nopower = d / "nopower.h5"
    nopower.write_bytes(sub.read_bytes())
    with h5py.File(nopower, "r+") as f:
        del f[f"animals/{a.id}/trials/{KEEP[1]}"].attrs["p_met"]
    truth = prov["truth"][str(a.id)]
    ident = {"animal": a.id, "static": {k: float(truth[k]) for k in STATIC},
             "dynamic": {k: float(truth[k]) for k in DYNAMIC}, "rmse_rel": 0.0,
             "provenance": {"note": "truth values in the identification format"}}
    pj = d / f"animal_{a.id}.json"
    pj.write_text(json.dumps(ident))
    other = d / "animal_other.json"
    other.write_text(json.dumps({**ident, "animal": "not-me"}))
    return dict(dir=d, sub=sub, nobleb=nobleb, nopower=nopower, id=a.id, animal=a,
                params=pj, other=other, truth=truth)


@pytest.fixture(scope="module")
def script_run(lab):
    """The script, as a user runs it, with the truth parameters."""
    out = lab["dir"] / "script"
    p = subprocess.run([sys.executable, str(SCRIPT), "--data", str(lab["sub"]), "--animal",
                        str(lab["id"]), "--truth", "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    return p, out


def test_script_writes_the_documented_json(lab, script_run):
    p, out = script_run
    assert p.returncode == 0, p.stderr
    assert f"animal {lab['id']}" in p.stdout
    d = json.loads((out / f"energetics_{lab['id']}.json").read_text())
    for k in ("c1", "c2", "c3", "c1_se", "c2_se", "c3_se", "rmse_pct", "rmse_w_per_kg",
              "predicted", "measured", "provenance", "force_rmse_rel_pct", "unconstrained"):
        assert k in d, k
    assert set(d["predicted"]) == set(KEEP) == set(d["measured"])
    # measured: the file's p_met, untouched
    for n in KEEP:
        assert d["measured"][n] == lab["animal"].trial(n).meta["p_met"]
    # predicted: Eqn 11–13 with the fitted costs and the written features and r_F
    rows = {r["name"]: r for r in d["trials"]}
    feats = np.array([[rows[n]["j1"], rows[n]["j2"], rows[n]["gamma"]] for n in KEEP])
    bleb = np.array(["bleb" in n for n in KEEP])
    r_F = np.array([lab["animal"].trial(n).meta["r_F"] for n in KEEP])
    pred = en.predict_power(d, feats, r_F, bleb)
    np.testing.assert_allclose([d["predicted"][n] for n in KEEP], pred, rtol=1e-12)
    assert all(rows[n]["j1"] == 0 == rows[n]["j2"] for n in KEEP if "bleb" in n)
    # Table 5 RMSE: over the pre-blebbistatin trials, in W/kg and % of measured
    e = np.array([d["predicted"][n] - d["measured"][n] for n in KEEP if "bleb" not in n])
    m = np.array([d["measured"][n] for n in KEEP if "bleb" not in n])
    assert d["rmse_w_per_kg"] == pytest.approx(math.sqrt(np.mean(e ** 2)), rel=1e-12)
    assert d["rmse_pct"] == pytest.approx(100 * math.sqrt(np.mean((e / m) ** 2)), rel=1e-12)
    # the file records the truth: it is reported as the reference
    assert d["reference"] == {k: pytest.approx(float(lab["truth"][k]), rel=1e-15)
                              for k in ("c1", "c2", "c3")}
    prov = d["provenance"]
    assert prov["parameters_source"] == "truth" and prov["casadi"] and prov["data_sha256"]
    assert prov["argv"][:2] == ["--data", str(lab["sub"])]
    # the tables hold the JSON's numbers
    with open(out / f"energetics_{lab['id']}_table5.csv") as f:
        t5 = list(csv.DictReader(f))
    assert len(t5) == 1 and float(t5[0]["c1 [J/kg]"]) == d["c1"]
    assert float(t5[0]["force RMSE_rel [% F_max]"]) == d["force_rmse_rel_pct"]
    with open(out / f"energetics_{lab['id']}_conditions.csv") as f:
        cond = list(csv.DictReader(f))
    assert [c["condition"] for c in cond] == ["con 0.25 mm 2 Hz", "ecc 0.25 mm 2 Hz",
                                              "con 0.50 mm 2 Hz", "bleb. con 0.25 mm 2 Hz",
                                              "bleb. ecc 0.25 mm 2 Hz"]
    md = (out / f"energetics_{lab['id']}.md").read_text()
    assert "Table 5 row" in md and "met_bleb_0.25mm_2Hz_ecc" in md


def test_subcommand_with_identified_params_and_figures(lab, script_run, capsys):
    """``huxley-casadi energetics --params animal_K.json --figures``: the identification
    format with the truth values gives the script's numbers; the figures are written."""
    _, ref_dir = script_run
    out = lab["dir"] / "cli"
    rc = cli.main(["energetics", "--data", str(lab["sub"]), "--animal", str(lab["id"]),
                   "--params", str(lab["params"]), "--out", str(out), "--figures"])
    assert rc == 0, capsys.readouterr().err
    d = json.loads((out / f"energetics_{lab['id']}.json").read_text())
    ref = json.loads((ref_dir / f"energetics_{lab['id']}.json").read_text())
    for k in ("c1", "c2", "c3", "c1_se", "c2_se", "c3_se", "rmse_pct", "force_rmse_rel_pct"):
        assert d[k] == pytest.approx(ref[k], rel=1e-9, abs=1e-12), k
    assert d["provenance"]["parameters_source"] == str(lab["params"])
    for name in ("fig3", "fig4", "workloops"):
        png = out / f"energetics_{lab['id']}_{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    # Fig. 3 falls back to the metabolic trials here (the subset has no sinusoids)
    panels = d["figure3"]
    assert [p["trial"] for p in panels] == ["met_0.25mm_2Hz_con", "met_0.25mm_2Hz_ecc"]
    assert panels[0]["efficiency"] > 0 > panels[1]["efficiency"]
    assert all(0 < p["activation_fraction"] < 1 for p in panels)


def test_collect(lab, script_run, capsys):
    _, out = script_run
    assert cli.main(["energetics", "--collect", str(out)]) == 0
    with open(out / "energetics_table5.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["animal"] for r in rows] == [str(lab["id"])]
    assert (out / "energetics_fig4.png").stat().st_size > 10_000
    assert "Table 5" in (out / "energetics_summary.md").read_text()


def test_help(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["energetics", "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for s in ("--data", "--animal", "--params", "--truth", "--out", "W/kg", "default",
              "results/energetics", "Exit codes"):
        assert s in text, s
    p = subprocess.run([sys.executable, str(SCRIPT), "--help"], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0 and "--params" in p.stdout and "W/kg" in p.stdout


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_bad_input(lab, capsys):
    k = str(lab["id"])
    base = ["energetics", "--animal", k, "--out", str(lab["dir"] / "bad")]
    # a metabolic trial without its measured power: the file check names file, trial, field
    assert cli.main(base + ["--data", str(lab["nopower"]), "--truth"]) == 1
    err = _error_line(capsys)
    assert str(lab["nopower"]) in err and KEEP[1] in err and "p_met" in err
    # an animal without blebbistatin trials
    assert cli.main(base + ["--data", str(lab["nobleb"]), "--truth"]) == 1
    err = _error_line(capsys)
    assert str(lab["nobleb"]) in err and f"animal {k}" in err and "no blebbistatin" in err
    # parameters of another animal; no parameters; an unknown animal
    assert cli.main(base + ["--data", str(lab["sub"]), "--params", str(lab["other"])]) == 1
    assert "not-me" in _error_line(capsys)
    assert cli.main(base + ["--data", str(lab["sub"])]) == 1
    assert "--truth" in _error_line(capsys)
    assert cli.main(["energetics", "--data", str(lab["sub"]), "--animal", "99", "--truth"]) == 1
    assert "no animal '99'" in _error_line(capsys)
    assert cli.main(base + ["--data", str(lab["sub"]), "--truth", "--noise-sd", "-1"]) == 1
    assert "--noise-sd" in _error_line(capsys)
    # the script: the same message and exit code
    p = subprocess.run([sys.executable, str(SCRIPT), "--data", str(lab["nobleb"]), "--animal", k,
                        "--truth", "--out", str(lab["dir"] / "bad")], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 1 and len(p.stderr.strip().splitlines()) == 1
    assert p.stderr.startswith("fit_energetics.py: error:") and "no blebbistatin" in p.stderr


def test_solver_failure_exit_code(lab, monkeypatch, capsys):
    from huxley_casadi.problems import energetics as pe

    def fail(*a, **k):
        raise SimulationError("trial 'x': Newton did not converge (status 3)")

    monkeypatch.setattr(pe, "simulate_first_cycle", fail)
    argv = ["--data", str(lab["sub"]), "--animal", str(lab["id"]), "--truth", "--out",
            str(lab["dir"] / "fail")]
    assert cli.main(["energetics"] + argv) == EXIT_SOLVER_FAILURE == 3
    assert "solver failure" in _error_line(capsys)
    # the script's entry point (scripts/fit_energetics.py): the same exit code
    from huxley_casadi.commands import energetics as cmd
    from huxley_casadi.commands.common import script_main
    assert script_main(cmd, "fit_energetics.py", argv) == EXIT_SOLVER_FAILURE
    assert "Newton did not converge" in _error_line(capsys)


# -- the tables and figures on a synthetic result (no simulation) -----------------------------------
def _row(name, phase, amp, bleb, meas, pred, **kw):
    return dict(name=name, blebbistatin=bleb, measured=meas, predicted=pred,
                condition=dict(phase=phase, amplitude=amp, frequency=2.0),
                p_cb=0.0 if bleb else pred - 5.0, p_act=5.0, activation_fraction=5.0 / pred,
                efficiency=None if bleb else (0.2 if phase == "con" else -0.1), **kw)


def _result(animal, scale=1.0):
    trials = [_row("con", "con", 2.5e-4, False, 20 * scale, 21.0),
              _row("con_r1", "con", 2.5e-4, False, 24 * scale, 21.0),
              _row("ecc", "ecc", 2.5e-4, False, 12 * scale, 11.0),
              _row("bleb_con", "con", 2.5e-4, True, 8 * scale, 5.0)]
    return {"animal": animal, "method": "sequential", "c1": 1.0, "c2": 0.0, "c3": 50.0,
            "c1_se": 0.1, "c2_se": 0.2, "c3_se": 3.0, "at_bound": {"c1": False, "c2": True},
            "unconstrained": {"c1": 1.1, "c2": -0.2, "c3": 50.0}, "rmse_pct": 10.0 * scale,
            "rmse_w_per_kg": 2.0, "force_rmse_rel_pct": 4.0, "trials": trials}


def test_condition_rows_pool_repeats_and_measured_activation_fraction():
    rows = rep.condition_rows(_result(1))
    assert [r["condition"] for r in rows] == ["con 0.25 mm 2 Hz", "ecc 0.25 mm 2 Hz",
                                              "bleb. con 0.25 mm 2 Hz"]
    con, ecc, bleb = rows
    assert con["n_trials"] == 2 and con["measured"] == 22.0
    assert con["measured_sd"] == pytest.approx(np.std([20, 24], ddof=1), rel=1e-15)
    # bleb. power of the same movement over the condition's power (Lemaire et al. 2019)
    assert con["activation_fraction_measured"] == pytest.approx(8.0 / 22.0, rel=1e-15)
    assert ecc["activation_fraction_measured"] is None      # no eccentric bleb. trial
    assert bleb["efficiency"] is None and bleb["p_cb"] == 0.0
    t5 = rep.table5([_result(2, 2.0), _result(1)])
    assert [r["animal"] for r in t5] == [1, 2, "mean", "s.d."]
    assert t5[0]["at_bound"] == "c2"
    assert t5[2]["rmse_pct"] == pytest.approx(15.0) and t5[3]["rmse_pct"] == pytest.approx(
        np.std([10.0, 20.0], ddof=1))
    md = rep.markdown_table(t5, rep.TABLE5_COLUMNS)
    assert md.count("\n") == 5 and "| mean |" in md


def test_figure4_several_animals(tmp_path):
    out = figs.figure4([_result(1), _result(2, 1.1), _result(3, 0.9)], tmp_path / "f4.png")
    assert out.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError):
        figs.figure4([], tmp_path / "none.png")


def test_across_animals_pools_repeats_first():
    """Repeats are averaged within the animal before the across-animal mean (Fig. 4)."""
    rows = {r["condition"]: r for r in rep.across_animals([_result(1), _result(2, 2.0)])}
    con = rows["con 0.25 mm 2 Hz"]
    assert con["n_animals"] == 2
    assert con["measured"] == pytest.approx(np.mean([22.0, 44.0]), rel=1e-15)
    assert con["measured_sd"] == pytest.approx(np.std([22.0, 44.0], ddof=1), rel=1e-15)
    assert con["activation_fraction_measured"] == pytest.approx(8 / 22, rel=1e-15)
    assert con["activation_fraction_measured_sd"] == pytest.approx(0.0, abs=1e-15)
    assert rows["bleb. con 0.25 mm 2 Hz"]["efficiency"] is None


def test_python_api_gives_the_cli_numbers(lab, tmp_path, script_run):
    """hc.fit_energetics from an IdentificationResult object gives the costs that the
    command line gives from the same parameters as a file, and its result reads back."""
    import huxley_casadi as hc

    ident = hc.IdentificationResult(json.loads(lab["params"].read_text()))
    res = hc.fit_energetics(lab["sub"], lab["id"], ident, out=tmp_path / "py")
    assert cli.main(["energetics", "--data", str(lab["sub"]), "--animal", str(lab["id"]),
                     "--params", str(lab["params"]), "--out", str(tmp_path / "cli"),
                     "--quiet"]) == 0
    d = json.loads((tmp_path / "cli" / f"energetics_{lab['id']}.json").read_text())
    assert res.costs == {k: d[k] for k in ("c1", "c2", "c3")}
    assert res.standard_errors == {k: d[f"{k}_se"] for k in ("c1", "c2", "c3")}
    back = hc.EnergeticsResult.load(tmp_path / "py" / f"energetics_{lab['id']}.json")
    assert back.costs == res.costs
    P = hc.Parameters.from_result(lab["params"], energetics=back)
    assert P.costs_known and (P.c1, P.c2, P.c3) == tuple(res.costs.values())
    assert P.g2 == ident.parameters.g2
