"""The HDF5 format: round trip, atomic writing, and one broken file per checker failure."""
from __future__ import annotations

import json
import os

import h5py
import numpy as np
import pytest

from huxley_casadi import Parameters, Trial, protocol
from huxley_casadi.cli import main as cli
from huxley_casadi.io import (FORMAT_VERSION, Animal, DataError, check_file, load_animals,
                              read_provenance, write_animals)

FL = "fl_0.00mm"
SIN = "sin_0.25mm_2Hz_con"
MET = "met_0.25mm_2Hz_con"
BLEB = "met_bleb_0.25mm_2Hz_ecc"


def _with_force(tr: Trial, P: Parameters, **meta) -> Trial:
    """The protocol trial with a smooth synthetic force (no simulation: fast)."""
    t = tr.t
    force = P.F_max * (0.2 + 0.15 * np.sin(2 * np.pi * 3.0 * t)) + 0.5 * (tr.l_mtc - tr.l_mtc[0])
    return Trial(t=t, l_mtc=tr.l_mtc, pulse_times=tr.pulse_times, force=force, name=tr.name,
                 kind=tr.kind, meta={**tr.meta, **meta}, blebbistatin=tr.blebbistatin)


def make_animal(k: int = 1) -> Animal:
    P = Parameters.virtual_animal(k)
    by_name = {tr.name: tr for tr in protocol.protocol_trials(P)}
    trials = [_with_force(by_name[FL], P), _with_force(by_name["fl_-0.50mm"], P),
              _with_force(by_name["ff_050Hz"], P), _with_force(by_name[SIN], P),
              _with_force(by_name[MET], P, p_met=21.5, r_F=0.71),
              _with_force(by_name[BLEB], P, p_met=6.25, r_F=0.65)]
    return Animal(id=k, mass=P.mass, fibre_length_rest=6.0e-3, temperature=32.0,
                  notes="synthetic", trials=trials)


@pytest.fixture
def good(tmp_path):
    path = tmp_path / "good.h5"
    write_animals(path, [make_animal(1), make_animal(2)],
                  provenance={"seed": 7, "truth": {"1": {"F_max": 0.024, "units": {"F_max": "N"}}}})
    return path


# -- round trip ---------------------------------------------------------------------------
def test_round_trip(good):
    orig = {a.id: a for a in (make_animal(1), make_animal(2))}
    back = load_animals(good)
    assert list(back) == [1, 2]
    for k, a in orig.items():
        b = back[k]
        assert (b.id, b.mass, b.fibre_length_rest, b.temperature, b.notes) == \
            (a.id, a.mass, a.fibre_length_rest, a.temperature, a.notes)
        assert b.trial_names == a.trial_names
        for ta, tb in zip(a.trials, b.trials):
            for f in ("t", "l_mtc", "force", "pulse_times"):
                np.testing.assert_array_equal(getattr(tb, f), getattr(ta, f))
            assert tb.kind == ta.kind and tb.blebbistatin == ta.blebbistatin
            assert tb.meta == ta.meta
            assert tb.smooth_length            # recorded lengths are quantised
    assert back[1].trial(BLEB).blebbistatin and not back[1].trial(MET).blebbistatin
    assert back[1].trial(MET).meta["p_met"] == 21.5
    assert [t.name for t in back[2].of_kind("metabolic")] == [MET, BLEB]
    prov = read_provenance(good)
    assert prov["seed"] == 7 and prov["truth"]["1"]["F_max"] == 0.024
    assert json.loads(prov["truth"]["1"]["units"]) == {"F_max": "N"}
    report = check_file(good)
    assert report.ok and not report.warnings, str(report)


def test_every_dataset_has_units_and_the_file_a_version(good):
    with h5py.File(good) as f:
        assert f.attrs["format_version"] == FORMAT_VERSION
        for a in f["animals"].values():
            assert json.loads(a.attrs["units"])["mass"] == "kg"
            for tr in a["trials"].values():
                for name, ds in tr.items():
                    assert ds.attrs["units"] in ("s", "m", "N"), name
                    if ds.size >= 64:
                        assert ds.compression == "gzip"


def test_unknown_trial_names_the_alternatives(good):
    with pytest.raises(DataError, match=r"no trial 'nope' \(trials: fl_0.00mm, fl_-0.50mm"):
        load_animals(good)[1].trial("nope")


# -- writing: never overwrite, atomic ----------------------------------------------------
def test_no_overwrite_without_force(good):
    before = good.read_bytes()
    with pytest.raises(DataError, match="file exists; use --force"):
        write_animals(good, [make_animal(3)])
    assert good.read_bytes() == before
    write_animals(good, [make_animal(3)], force=True)
    assert list(load_animals(good)) == [3]


def test_interrupted_write_leaves_nothing(tmp_path, monkeypatch):
    from huxley_casadi.io import writing

    calls = []

    def boom(g, a):
        calls.append(a.id)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(g, a)

    real = writing._write_animal
    monkeypatch.setattr(writing, "_write_animal", boom)
    target = tmp_path / "lab.h5"
    with pytest.raises(KeyboardInterrupt):
        write_animals(target, [make_animal(1), make_animal(2)])
    assert calls == [1, 2]
    assert os.listdir(tmp_path) == []          # neither the target nor a temporary file

    # an existing file survives an interrupted overwrite unchanged
    monkeypatch.setattr(writing, "_write_animal", real)
    write_animals(target, [make_animal(4)])
    before = target.read_bytes()
    calls.clear()
    monkeypatch.setattr(writing, "_write_animal", boom)
    with pytest.raises(KeyboardInterrupt):
        write_animals(target, [make_animal(1), make_animal(2)], force=True)
    assert target.read_bytes() == before and os.listdir(tmp_path) == ["lab.h5"]


def test_a_file_with_errors_is_never_written(tmp_path):
    a = make_animal(1)
    a.trials = [tr for tr in a.trials if tr.kind != "force_length"]
    with pytest.raises(DataError, match="no force_length trials"):
        write_animals(tmp_path / "x.h5", [a])
    assert os.listdir(tmp_path) == []


# -- the checker: one deliberately broken file per failure -------------------------------
def _tr(name, animal=1):
    return f"animals/{animal}/trials/{name}"


def _set(path, value):
    def edit(f):
        attrs = dict(f[path].attrs)
        del f[path]
        ds = f.create_dataset(path, data=value)
        ds.attrs.update(attrs)
    return edit


def _scale(path, factor):
    return lambda f: _set(path, f[path][()] * factor)(f)


def _attr(path, key, value):
    def edit(f):
        if value is None:
            del f[path].attrs[key]
        else:
            f[path].attrs[key] = value
    return edit


def _t_swapped(f):
    t = f[_tr(SIN) + "/t"][()]
    t[100], t[101] = t[101], t[100]
    _set(_tr(SIN) + "/t", t)(f)


def _t_dropped(f):
    # a dropped sample: every dataset loses sample 500
    for name in ("t", "l_mtc", "force"):
        _set(_tr(SIN) + f"/{name}", np.delete(f[_tr(SIN) + f"/{name}"][()], 500))(f)


def _nan(name, field, i=10, value=np.nan):
    def edit(f):
        v = f[_tr(name) + f"/{field}"][()]
        v[i] = value
        _set(_tr(name) + f"/{field}", v)(f)
    return edit


def _no_fl(f):
    for n in (FL, "fl_-0.50mm"):
        f[_tr(n)].attrs["kind"] = "force_frequency"


#: (what is broken, edit, trial, field, severity)
CASES = [
    ("missing dataset", lambda f: f.__delitem__(_tr(SIN) + "/force"), SIN, "force", "error"),
    ("missing pulse_times", lambda f: f.__delitem__(_tr(FL) + "/pulse_times"), FL,
     "pulse_times", "error"),
    ("wrong shape (2-D)", lambda f: _set(_tr(SIN) + "/l_mtc",
                                         np.tile(f[_tr(SIN) + "/l_mtc"][()], (2, 1)))(f),
     SIN, "l_mtc", "error"),
    ("wrong length", lambda f: _set(_tr(MET) + "/force", f[_tr(MET) + "/force"][()][:-3])(f),
     MET, "force", "error"),
    ("non-monotonic time", _t_swapped, SIN, "t", "error"),
    ("irregular time", _t_dropped, SIN, "t", "warning"),
    ("NaN", _nan(MET, "force"), MET, "force", "error"),
    ("inf", _nan(FL, "l_mtc", value=np.inf), FL, "l_mtc", "error"),
    ("missing units", _attr(_tr(SIN) + "/force", "units", None), SIN, "force", "error"),
    ("non-SI units", _attr(_tr(SIN) + "/l_mtc", "units", "mm"), SIN, "l_mtc", "error"),
    ("mm passed as m", _scale(_tr(SIN) + "/l_mtc", 1e3), SIN, "l_mtc", "error"),
    ("mN passed as N", _scale(_tr(FL) + "/force", 1e3), FL, "force", "error"),
    ("ms passed as s", lambda f: (_scale(_tr(SIN) + "/t", 1e3)(f),
                                  _scale(_tr(SIN) + "/pulse_times", 1e3)(f)), SIN, "t", "error"),
    ("pulses outside the trial", lambda f: _set(_tr(FL) + "/pulse_times",
                                                np.array([0.2, 0.5, 5.0]))(f),
     FL, "pulse_times", "error"),
    ("unknown kind", _attr(_tr(SIN), "kind", "sinusoidal"), SIN, "kind", "error"),
    ("missing kind", _attr(_tr(SIN), "kind", None), SIN, "kind", "error"),
    ("bad phase", _attr(_tr(SIN), "phase", "concentric"), SIN, "phase", "error"),
    ("metabolic without measured power", _attr(_tr(MET), "p_met", None), MET, "p_met", "error"),
    ("metabolic without r_F", _attr(_tr(BLEB), "r_F", None), BLEB, "r_F", "error"),
    ("metabolic without frequency", _attr(_tr(MET), "frequency", None), MET, "frequency",
     "error"),
    ("attribute without its unit", lambda f: f[_tr(SIN)].attrs.__setitem__(
        "units", json.dumps({"frequency": "Hz"})), SIN, "amplitude", "error"),
    ("amplitude in mm as m", _attr(_tr(SIN), "amplitude", 0.25), SIN, "amplitude", "error"),
    ("animal without force-length trials", _no_fl, None, "kind", "error"),
    ("missing mass", _attr("animals/1", "mass", None), None, "mass", "error"),
    ("mass in mg as kg", _attr("animals/1", "mass", 1.03), None, "mass", "error"),
    ("fibre length in mm as m", _attr("animals/1", "fibre_length_rest", 6.0), None,
     "fibre_length_rest", "error"),
    ("temperature in kelvin", _attr("animals/1", "temperature", 305.15), None, "temperature",
     "error"),
    ("missing temperature", _attr("animals/1", "temperature", None), None, "temperature",
     "warning"),
    ("no pulses in a tetanus", _set(_tr(FL) + "/pulse_times", np.zeros(0)), FL, "pulse_times",
     "warning"),
]


@pytest.mark.parametrize("what, edit, trial, fld, severity", CASES, ids=[c[0] for c in CASES])
def test_checker_names_trial_and_field(good, what, edit, trial, fld, severity):
    with h5py.File(good, "a") as f:
        edit(f)
    report = check_file(good)
    hits = [p for p in report.problems if p.animal == "1" and p.trial == trial and p.field == fld
            and p.severity == severity]
    assert hits, f"{what}: expected a {severity} for trial {trial!r}, field {fld!r}; got\n{report}"
    line = str(hits[0])
    assert str(good) in line and "animal 1" in line and f"field {fld!r}" in line
    if trial is not None:
        assert f"trial {trial!r}" in line
    # the other animal is untouched, so only animal 1 has problems
    assert all(p.animal == "1" for p in report.problems), str(report)
    assert report.ok == (severity == "warning")
    if severity == "error":
        with pytest.raises(DataError) as e:
            load_animals(good)
        assert line in str(e.value)
    else:
        assert 1 in load_animals(good)


def test_checker_collects_every_problem(good):
    with h5py.File(good, "a") as f:
        _nan(MET, "force")(f)
        _attr(_tr(SIN) + "/l_mtc", "units", "mm")(f)
        _attr(_tr(SIN, 2), "kind", "bogus")(f)
        _scale(_tr(FL, 2) + "/force", 1e3)(f)
    report = check_file(good)
    found = {(p.animal, p.trial, p.field) for p in report.errors}
    assert found == {("1", MET, "force"), ("1", SIN, "l_mtc"), ("2", SIN, "kind"),
                     ("2", FL, "force")}, str(report)
    with pytest.raises(DataError, match="^4 errors:") as e:
        load_animals(good)
    assert e.value.report is not None and len(e.value.report.errors) == 4


@pytest.mark.parametrize("edit, fld", [
    (lambda f: f.attrs.__delitem__("format_version"), "format_version"),
    (lambda f: f.attrs.__setitem__("format_version", FORMAT_VERSION + 1), "format_version"),
    (lambda f: f.attrs.__setitem__("format", "something else"), "format"),
    (lambda f: f.__delitem__("animals"), "animals"),
])
def test_file_level_problems(good, edit, fld):
    with h5py.File(good, "a") as f:
        edit(f)
    report = check_file(good)
    assert any(p.field == fld and p.animal is None for p in report.errors), str(report)


def test_not_hdf5_and_missing_file(tmp_path):
    bad = tmp_path / "x.h5"
    bad.write_text("t,l_mtc\n")
    assert "cannot be read as HDF5" in str(check_file(bad).errors[0])
    assert "no such file" in str(check_file(tmp_path / "none.h5").errors[0])


# -- command line ---------------------------------------------------------------------------
def test_cli_check_exit_codes(good, capsys):
    assert cli(["check", "--data", str(good)]) == 0
    assert "0 error(s), 0 warning(s)" in capsys.readouterr().out
    with h5py.File(good, "a") as f:
        _attr(_tr(MET), "p_met", None)(f)
        _attr("animals/2/trials/" + FL + "/force", "units", "mN")(f)
    assert cli(["check", "--data", str(good)]) == 1
    out = capsys.readouterr().out
    assert f"animal 1: trial {MET!r}: field 'p_met'" in out
    assert f"animal 2: trial {FL!r}: field 'force'" in out and "2 error(s)" in out


def test_cli_plot(good, tmp_path, capsys):
    png = tmp_path / "sin.png"
    assert cli(["plot", "--data", str(good), "--animal", "2", "--trial", SIN,
                "--out", str(png)]) == 0
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert cli(["plot", "--data", str(good), "--animal", "2", "--trial", "nope",
                "--out", str(tmp_path / "n.png")]) == 1
    assert "no trial 'nope'" in capsys.readouterr().err
    assert cli(["plot", "--data", str(good), "--animal", "7", "--trial", SIN]) == 1
    assert not (tmp_path / "n.png").exists()
