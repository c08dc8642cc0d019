"""The public Python API: the workflows from Python give what the command line gives."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

import huxley_casadi as hc
from huxley_casadi import cli
from huxley_casadi.commands import identify as identify_cmd
from huxley_casadi.commands import study as study_cmd
from huxley_casadi.io import Animal, load_animals, write_animals
from huxley_casadi.workflows.quick import quick_trials

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "data" / "virtual_lab.h5"


@pytest.fixture(scope="module")
def subset(tmp_path_factory):
    """Animal 1 of the shipped recording with two force–length and two sinusoid trials."""
    a = load_animals(SHIPPED, smooth_length=False)[1]
    keep = [tr for tr in quick_trials(a.trials) if tr.kind in ("force_length", "sinusoid")]
    fl = [tr for tr in keep if tr.kind == "force_length"][:2]
    sin = [tr for tr in keep if tr.kind == "sinusoid"][:2]
    path = tmp_path_factory.mktemp("api") / "subset.h5"
    write_animals(path, [Animal(id=a.id, mass=a.mass, fibre_length_rest=a.fibre_length_rest,
                                trials=fl + sin)])
    return path


def test_identify_defaults_are_the_command_lines():
    """`identify`'s and `study`'s argparse defaults are IdentifySettings()' fields (the
    command line reads them from the settings)."""
    p = cli.build_parser()
    args = p.parse_args(["identify", "--data", "x.h5", "--animal", "1"])
    assert identify_cmd.settings_from(args) == hc.IdentifySettings()
    args = p.parse_args(["study", "--data", "x.h5"])
    o = study_cmd.settings_from(args)
    assert o == hc.StudySettings(data="x.h5")
    full = o.resolved().identify_settings(workers=hc.IdentifySettings().workers)
    assert full == hc.IdentifySettings()


def test_settings_round_trip_and_check():
    s = hc.IdentifySettings(starts=3, joint=False, joint_dxi=None)
    assert hc.IdentifySettings.from_dict(json.loads(json.dumps(s.to_dict()))) == s
    with pytest.raises(hc.errors.UserError, match="unknown key"):
        hc.IdentifySettings.from_dict({"n_starts": 2})
    with pytest.raises(hc.errors.UserError, match="--starts 0"):
        hc.IdentifySettings(starts=0).validate()
    a = hc.IdentifySettings(max_rounds=1).applied()
    assert (a.joint, a.joint_dxi, a.joint_single_pass, a.refine_solver) == (False, None, False, "ipopt")
    st = hc.StudySettings(data="x.h5", quick=True, animals=("1", "2"))
    assert hc.StudySettings.from_dict(json.loads(json.dumps(st.to_dict()))) == st


def test_python_identify_gives_the_cli_numbers(subset, tmp_path):
    """hc.identify with some settings writes the same numbers as `huxley-casadi identify`
    with the same options (one cheap procedure; the defaults are the same by the test
    above)."""
    opts = dict(starts=1, static_starts=1, max_rounds=1, workers=1, samples_per_step=1)
    argv = ["identify", "--data", str(subset), "--animal", "1", "--out", str(tmp_path / "cli"),
            "--quiet", "--starts", "1", "--static-starts", "1", "--max-rounds", "1",
            "--workers", "1", "--samples-per-step", "1"]
    assert cli.main(argv) == 0
    fit = hc.identify(subset, 1, hc.IdentifySettings(**opts), out=tmp_path / "py",
                      progress=False)
    d_cli = json.loads((tmp_path / "cli" / "animal_1.json").read_text())
    d_py = json.loads((tmp_path / "py" / "animal_1.json").read_text())
    assert d_py["static"] == d_cli["static"] and d_py["dynamic"] == d_cli["dynamic"]
    assert d_py["rmse_rel"] == d_cli["rmse_rel"] and d_py["fim"] == d_cli["fim"]
    assert d_py["provenance"]["options"] == {**d_cli["provenance"]["options"]}
    assert fit.data["static"] == d_cli["static"]
    # the result object
    P = fit.parameters
    assert P.F_max == d_cli["static"]["F_max"] and P.g2 == d_cli["dynamic"]["g2"]
    assert P.c1 is None and P.c2 is None and P.c3 is None            # not identified
    assert "c1" not in d_cli["parameters"]
    assert set(fit.per_trial_rmse) == {tr.name for tr in load_animals(subset)[1].trials}
    assert all(s["status"] for s in fit.statuses) and fit.fim is not None
    back = hc.IdentificationResult.load(fit.save(tmp_path / "again.json"))
    assert back.data == fit.data
    assert hc.Parameters.from_result(tmp_path / "cli" / "animal_1.json") == P


def test_parameters_from_results(tmp_path):
    ident = {"animal": 3, "static": {"F_max": 0.02}, "dynamic": {"g2": 1.1e4},
             "parameters": {"F_max": 0.02, "g2": 1.1e4, "kappa": 0.3}}
    en = {"animal": 3, "c1": 1.5, "c2": 2.5, "c3": 0.5, "trials": [],
          "parameters": {"c1": None}}
    P = hc.Parameters.from_result(ident, energetics=en)
    assert (P.F_max, P.g2, P.kappa, P.c1, P.c2, P.c3) == (0.02, 1.1e4, 0.3, 1.5, 2.5, 0.5)
    assert P.costs_known and not hc.Parameters.from_result(ident).costs_known
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"f1": 300.0}))
    assert hc.Parameters.from_result(path).f1 == 300.0
    with pytest.raises(ValueError, match="cannot read"):
        hc.Parameters.from_result(tmp_path / "missing.json")
    # an unknown cost enters the model as 0 (forces unchanged), and stays unknown
    v = hc.Parameters().to_vector()
    assert np.all(v[[hc.Parameters.NAMES.index(n) for n in hc.ENERGETIC]] == 0.0)
    assert hc.Parameters().to_dict(known_only=True).keys().isdisjoint(hc.ENERGETIC)


def test_every_workflow_is_in_the_package_namespace():
    for name in ("identify", "fit_energetics", "cross_validate", "run_study", "write_report",
                 "IdentifySettings", "EnergeticsSettings", "StudySettings",
                 "IdentificationResult", "EnergeticsResult"):
        assert name in hc.__all__ and getattr(hc, name) is not None
    for cls in (hc.IdentifySettings, hc.EnergeticsSettings, hc.StudySettings):
        assert dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen
