"""Bad command-line input ends in one line on stderr and exit code 1, never a traceback.

One parser reads every ``--params`` (simulate, energetics, export): a value is a real
number, a misspelt name is refused, and the result files the package writes are read as
they are. Output paths, option values and checkpoint files are checked before any work.
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest

import huxley_casadi as hc
from huxley_casadi import cli
from huxley_casadi.errors import UserError
from huxley_casadi.estimation import Checkpoint
from huxley_casadi.parameters import read_parameters

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "data" / "virtual_lab.h5"
TRIAL = "fl_-1.00mm"

needs_data = pytest.mark.skipif(not SHIPPED.exists(), reason="data/virtual_lab.h5 not generated")


def one_line_error(capsys, argv, *words) -> str:
    """Run ``huxley-casadi argv``: exit code 1 and one line on stderr holding ``words``."""
    rc = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err.strip()
    assert rc == 1, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for w in words:
        assert str(w) in err, (w, err)
    return err


def params_argv(command: str, path: Path, tmp_path: Path) -> list:
    return {
        "simulate": ["simulate", "--data", SHIPPED, "--animal", "1", "--trial", TRIAL,
                     "--params", path],
        "energetics": ["energetics", "--data", SHIPPED, "--animal", "1", "--params", path,
                       "--out", tmp_path / "en", "--quiet"],
        "export": ["export", "--params", path, "--dxi", "0.25", "--no-compile",
                   "--out", tmp_path / "ex"],
    }[command]


# -- one strict parser for --params ---------------------------------------------------------
BAD_PARAMS = [
    ({"F_max": True}, "'F_max'"),
    ({"F_max": "0.025"}, "'F_max'"),
    ({"F_mx": 0.025}, "'F_mx'"),
    ({"f1": 300.0, "kapa": 0.3}, "'kapa'"),
    ({"static": {"F_max": 0.02, "l_ceopt": 6e-3}}, "'static.l_ceopt'"),
    ({"animal": 1, "dynamic": {"g2": True}}, "'dynamic.g2'"),
    ({"animal": 1, "static": {"F_max": 0.02}, "Fmax": 0.03}, "'Fmax'"),
    ([0.02, 6e-3], "JSON list"),
    ("F_max", "JSON string"),
]


@needs_data
@pytest.mark.parametrize("command", ["simulate", "energetics", "export"])
@pytest.mark.parametrize("content,field", BAD_PARAMS)
def test_params_are_read_by_one_strict_parser(tmp_path, capsys, command, content, field):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(content))
    one_line_error(capsys, params_argv(command, path, tmp_path), path, field)
    assert not (tmp_path / "ex").exists() and not (tmp_path / "en").exists()


def test_the_parser_names_the_field_and_suggests_the_name(tmp_path):
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"f1": 300.0, "F_mx": 0.02}))
    with pytest.raises(UserError, match=r"'F_mx' is not a parameter name \(did you mean F_max"):
        hc.Parameters.from_result(path)
    with pytest.raises(ValueError, match="not a number"):
        hc.Parameters(F_max=True)
    with pytest.raises(ValueError, match="not a number"):
        hc.Parameters(F_max="0.025")
    with pytest.raises(UserError, match="not a list"):
        hc.Parameters.from_result([1, 2])


def test_the_result_files_of_the_package_are_read_as_they_are(tmp_path):
    """An identification result's, an energetics result's and an export's own keys are
    not parameters; an energetics result gives the mechanics its fit used (its
    provenance) with the fitted costs, and its ``sigma`` (residual s.d. per group) is not
    the rate-function smoothing."""
    P4 = hc.Parameters.virtual_animal(4)
    ident = {"animal": 4, "rmse_rel": 0.3, "static_rmse": 0.02, "starts": [], "fim": {},
             "rounds": [], "stage1": {}, "stage2": {}, "joint": None, "wall_time": 1.0,
             "provenance": {"options": {}, "units": {}, "warnings": []},
             "static": {n: getattr(P4, n) for n in hc.STATIC},
             "dynamic": {n: getattr(P4, n) for n in hc.DYNAMIC},
             "parameters": {n: v for n, v in P4.to_dict().items() if n not in hc.ENERGETIC},
             "some_future_key": {"x": 1}}
    P, defaulted = read_parameters(ident)
    assert P == P4.replace(c1=None, c2=None, c3=None) and set(defaulted) == set(hc.ENERGETIC)
    energetics = {"animal": 4, "method": "sequential", "c1": 1.5, "c2": 0.5, "c3": 90.0,
                  "c1_se": 0.1, "c2_se": 0.1, "c3_se": 2.0, "sigma": {"bleb": 1.0, "pre": 2.0},
                  "dof": {"bleb": 1, "pre": 5}, "noise_sd": None, "trials": [], "mass": 1e-6,
                  "provenance": {"parameters": P4.replace(c1=None, c2=None, c3=None).to_dict(),
                                 "parameters_source": "animal_4.json"}}
    path = tmp_path / "energetics_4.json"
    path.write_text(json.dumps(energetics))
    P, defaulted = read_parameters(path)
    assert P == P4.replace(c1=1.5, c2=0.5, c3=90.0) and defaulted == ()
    assert hc.Parameters.from_result(ident, energetics=path) == P
    exported = {"source": "x", "parameters": P4.to_dict(), "units": {}, "names": [],
                "vector": [], "defaulted": [], "anchor_at_l_ce_opt": 0, "rest_state": {}}
    assert hc.Parameters.from_result(exported) == P4
    flat = tmp_path / "flat.json"
    flat.write_text(json.dumps({"f1": 300.0, "c1": None}))
    P, defaulted = read_parameters(flat)
    assert P.f1 == 300.0 and "c1" in defaulted and "f1" not in defaulted


@needs_data
def test_export_reports_the_defaulted_names_of_the_one_parser(tmp_path, capsys):
    path = tmp_path / "flat.json"
    path.write_text(json.dumps({"f1": 400.0, "F_max": 0.03}))
    assert cli.main(["export", "--params", str(path), "--dxi", "0.25", "--no-compile",
                     "--out", str(tmp_path / "ex")]) == 0
    text = capsys.readouterr().out
    assert "kept at their defaults: g1, g2" in text and "F_max" not in text.split("defaults:")[1]


# -- bad option values ----------------------------------------------------------------------
@needs_data
def test_identify_checks_its_options_before_any_work(tmp_path, capsys):
    out = tmp_path / "ident"
    one_line_error(capsys, ["identify", "--data", SHIPPED, "--animal", "1", "--max-rounds", "0",
                            "--out", out], "--max-rounds 0")
    one_line_error(capsys, ["identify", "--data", SHIPPED, "--animal", "1", "--scheduler",
                            "not a url", "--out", out], "--scheduler", "host:port")
    assert not out.exists()
    afile = tmp_path / "afile"
    afile.write_text("x")
    one_line_error(capsys, ["identify", "--data", SHIPPED, "--animal", "1", "--out", afile],
                   "--out", afile, "not a directory")


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:8786", "scheduler.local:8786",
                                     "tls://10.0.0.1:8786", "[::1]:8786"])
def test_scheduler_addresses_of_the_documented_form_pass(address):
    assert hc.IdentifySettings(scheduler=address).validate().scheduler == address


@pytest.mark.parametrize("address", ["not a url", "tcp://host", "host:0", "host:99999", ""])
def test_other_scheduler_addresses_are_refused(address):
    with pytest.raises(UserError, match="--scheduler"):
        hc.IdentifySettings(scheduler=address).validate()


@needs_data
def test_simulate_refuses_bad_values(tmp_path, capsys):
    base = ["simulate", "--data", SHIPPED, "--animal", "1", "--trial", TRIAL]
    one_line_error(capsys, base + ["--virtual", "99"], "--virtual 99")
    one_line_error(capsys, base + ["--out", tmp_path], "--out", "is a directory")


def test_export_refuses_a_file_and_a_non_empty_directory(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    argv = ["export", "--virtual", "1", "--dxi", "0.25", "--no-compile", "--quiet", "--out"]

    def run(*more):
        return cli.main(argv + [str(m) for m in more])

    one_line_error(capsys, argv + [afile], "--out", afile, "not a directory")
    full = tmp_path / "full"
    full.mkdir()
    (full / "notes.txt").write_text("mine")
    one_line_error(capsys, argv + [full], "--out", full, "--force")
    assert sorted(p.name for p in full.iterdir()) == ["notes.txt"]
    assert run(full, "--force") == 0
    assert (full / "manifest.json").exists() and (full / "notes.txt").read_text() == "mine"
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run(empty) == 0 and (empty / "parameters.json").exists()


def test_import_refuses_a_directory_as_its_output(tmp_path, capsys):
    from huxley_casadi import protocol
    from huxley_casadi.csv_import import export_csv
    from huxley_casadi.io import Animal

    P = hc.Parameters.virtual_animal(1)
    tr = next(t for t in protocol.protocol_trials(P) if t.name.startswith("fl_"))
    trial = hc.Trial(t=tr.t, l_mtc=tr.l_mtc, pulse_times=tr.pulse_times, force=0 * tr.t,
                     name=tr.name, kind=tr.kind, meta=dict(tr.meta))
    manifest = export_csv(Animal(id=1, mass=P.mass, fibre_length_rest=6e-3, temperature=32.0,
                                 notes="", trials=[trial]), tmp_path / "csv")
    out = tmp_path / "out_dir"
    out.mkdir()
    for extra in (["--force"], []):
        one_line_error(capsys, ["import", manifest, "--out", out, *extra], "--out", out,
                       "is a directory")
    one_line_error(capsys, ["import", manifest, "--out", tmp_path / "no" / "such.h5"],
                   "does not exist")


# -- checkpoints ----------------------------------------------------------------------------
@pytest.mark.parametrize("content,what", [
    ([1, 2], "JSON list"),
    ({}, "version, problems missing"),
    ({"version": 1}, "problems missing"),
    ({"version": 1, "problems": []}, "malformed"),
    ({"version": 1, "problems": {"k": {"starts": [1]}}}, "malformed"),
])
def test_a_checkpoint_that_is_not_one_is_a_one_line_error(tmp_path, content, what):
    path = tmp_path / "animal_1.checkpoint.json"
    path.write_text(json.dumps(content))
    with pytest.raises(UserError) as e:
        Checkpoint(path)
    msg = str(e.value)
    assert str(path) in msg and what in msg and "--fresh" in msg and "\n" not in msg


def test_a_checkpoint_of_another_version_starts_afresh(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"version": 0, "problems": {"x": {}}}))
    assert Checkpoint(path).data == {"version": Checkpoint.VERSION, "problems": {}}


@needs_data
def test_identify_reports_a_bad_checkpoint_before_any_work(tmp_path, capsys):
    out = tmp_path / "ident"
    out.mkdir()
    ck = out / "animal_1.checkpoint.json"
    ck.write_text("[]")
    one_line_error(capsys, ["identify", "--data", SHIPPED, "--animal", "1", "--out", out,
                            "--quiet"], ck, "--fresh")
    assert sorted(p.name for p in out.iterdir()) == [ck.name]
