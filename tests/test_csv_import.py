"""CSV import: documented layout, unit conversion, pulse detection, the same checks."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from huxley_casadi import Parameters, Trial, protocol
from huxley_casadi.cli import main as cli
from huxley_casadi.csv_import import detect_pulses, export_csv, import_csv, read_manifests
from huxley_casadi.io import Animal, DataError, load_animals

FL, FF, SIN, MET = "fl_-0.50mm", "ff_150Hz", "sin_0.25mm_2Hz_ecc", "met_0.25mm_2Hz_con"


def _animal(k: int = 3) -> Animal:
    """Protocol trials of virtual animal k with a synthetic, quantised-looking force."""
    P = Parameters.virtual_animal(k)
    by = {t.name: t for t in protocol.protocol_trials(P)}
    out = []
    for name, extra in ((FL, {}), (FF, {}), (SIN, {}), (MET, {"p_met": 19.5, "r_F": 0.66})):
        tr = by[name]
        f = P.F_max * 0.3 * (1 + np.sin(2 * np.pi * 1.5 * tr.t)) + 1e-4 * np.cos(40 * tr.t)
        out.append(Trial(t=tr.t, l_mtc=tr.l_mtc, pulse_times=tr.pulse_times, force=f,
                         name=name, kind=tr.kind, meta={**tr.meta, **extra},
                         blebbistatin=tr.blebbistatin))
    return Animal(id=k, mass=P.mass, fibre_length_rest=6.0e-3, temperature=32.0,
                  notes="csv test", trials=out)


@pytest.fixture
def exported(tmp_path):
    a = _animal()
    manifest = export_csv(a, tmp_path / "csv",
                          units={"time": "ms", "length": "mm", "force": "mN", "mass": "mg"})
    return a, manifest


def _edit(manifest, fn):
    m = json.loads(manifest.read_text())
    fn(m)
    manifest.write_text(json.dumps(m))


# -- the round trip through CSV in lab units ------------------------------------------------
def test_import_converts_units_and_detects_pulses(exported, tmp_path):
    a, manifest = exported
    text = (manifest.parent / f"{SIN}.csv").read_text().splitlines()
    assert text[1] == "t,l_mtc,force,stim"
    t1, l1 = (float(v) for v in text[3].split(",")[:2])
    assert t1 == 0.5 and 7 < l1 < 9                       # ms and mm in the file
    out = tmp_path / "imported.h5"
    report = import_csv([manifest], out)
    assert report.ok and not report.warnings, str(report)
    b = load_animals(out)[3]
    assert b.mass == pytest.approx(a.mass, rel=1e-12)
    assert b.fibre_length_rest == pytest.approx(6e-3, rel=1e-12) and b.temperature == 32.0
    assert b.trial_names == a.trial_names
    for ta, tb in zip(a.trials, b.trials):
        for f in ("t", "l_mtc", "force"):
            np.testing.assert_allclose(getattr(tb, f), getattr(ta, f), rtol=1e-12, atol=1e-18)
        assert tb.kind == ta.kind and tb.blebbistatin == ta.blebbistatin
        for k, v in ta.meta.items():
            assert tb.meta[k] == (pytest.approx(v, rel=1e-12) if isinstance(v, float) else v), k
        # pulses on sample times come back exactly; others at the next sample
        dt = 5e-4
        assert tb.pulse_times.size == ta.pulse_times.size
        d = tb.pulse_times - ta.pulse_times
        assert np.all(d > -1e-12) and np.all(d < dt + 1e-12)
        if ta.name != FF:                         # 100 Hz trains sit on the 2-kHz samples
            np.testing.assert_allclose(tb.pulse_times, ta.pulse_times, rtol=0, atol=1e-12)
    assert np.any(np.abs(b.trial(FF).pulse_times - a.trial(FF).pulse_times) > 1e-4)  # 150 Hz


def test_detect_pulses():
    t = np.arange(20) * 1e-3
    s = np.zeros(20)
    s[[0, 1, 5, 6, 7, 12]] = 3.3
    np.testing.assert_array_equal(detect_pulses(t, s), t[[0, 5, 12]])
    np.testing.assert_array_equal(detect_pulses(t, s, threshold=4.0), [])
    assert detect_pulses(t, np.full(20, 2.0)).size == 0           # flat channel
    s2 = s + 0.2 * np.sin(np.arange(20))                          # noise below mid-range
    np.testing.assert_array_equal(detect_pulses(t, s2), t[[0, 5, 12]])


# -- problems: each named by file, trial and field -----------------------------------------
def _one(report, trial, fld, severity="error"):
    hits = [p for p in report.problems if p.trial == trial and p.field == fld
            and p.severity == severity]
    assert hits, f"expected a {severity} for trial {trial!r}, field {fld!r}:\n{report}"
    return hits[0]


def test_undeclared_mm_is_caught(exported):
    _, manifest = exported
    _edit(manifest, lambda m: m["units"].pop("length"))     # values stay in mm
    raws, report = read_manifests([manifest])
    p = _one(report, SIN, "l_mtc")
    assert "mm passed as m" in p.message and p.file.endswith(f"{SIN}.csv")
    assert "fibre_length_rest" in {q.field for q in report.errors}


def test_amplitude_must_match_the_length_change(exported):
    _, manifest = exported

    def edit(m):
        next(e for e in m["trials"] if e["name"] == SIN)["amplitude"] = 0.5
    _edit(manifest, edit)
    _, report = read_manifests([manifest])
    assert "does not match the recorded length change" in \
        _one(report, SIN, "amplitude", "warning").message
    assert report.ok


def test_undeclared_mN_is_caught(exported):
    _, manifest = exported
    _edit(manifest, lambda m: m["units"].pop("force"))
    _, report = read_manifests([manifest])
    assert {p.trial for p in report.errors if p.field == "force"} == {FL, FF, SIN, MET}
    assert "mN passed as N" in _one(report, FL, "force").message


def test_csv_problems_are_all_collected(exported, tmp_path):
    _, manifest = exported
    d = manifest.parent
    # a missing column, a bad cell, a missing file, a metabolic trial without p_met
    (d / f"{FL}.csv").write_text((d / f"{FL}.csv").read_text().replace("t,l_mtc,force,stim",
                                                                       "t,l_mtc,F,stim"))
    lines = (d / f"{SIN}.csv").read_text().splitlines()
    lines[10] = lines[10].replace(lines[10].split(",")[2], "n/a", 1)
    (d / f"{SIN}.csv").write_text("\n".join(lines) + "\n")
    os.remove(d / f"{FF}.csv")

    def edit(m):
        next(e for e in m["trials"] if e["name"] == MET).pop("p_met")
    _edit(manifest, edit)
    out = tmp_path / "x.h5"
    with pytest.raises(DataError) as e:
        import_csv([manifest], out)
    report = e.value.report
    assert "column(s) force missing" in _one(report, FL, "force").message
    p = _one(report, SIN, "force")
    assert "line 11: 'n/a' is not a number" in p.message and p.file.endswith(f"{SIN}.csv")
    assert "not found" in _one(report, FF, "file").message
    assert "p_met" in _one(report, MET, "p_met").message
    assert len(report.errors) == 4, str(report)
    assert not out.exists() and sorted(os.listdir(tmp_path)) == ["csv"]


def test_manifest_problems(exported):
    _, manifest = exported
    _edit(manifest, lambda m: m["units"].update(length="inch"))
    _, report = read_manifests([manifest])
    assert "unit 'inch' for length is not accepted" in _one(report, None, "units").message
    manifest.write_text("{not json")
    _, report = read_manifests([manifest])
    assert "not valid JSON" in report.errors[0].message


def test_unknown_kind_and_no_force_length(exported):
    _, manifest = exported

    def edit(m):
        m["trials"][0]["kind"] = "isometric"
    _edit(manifest, edit)
    _, report = read_manifests([manifest])
    assert "unknown kind 'isometric'" in _one(report, FL, "kind").message
    assert "no force_length trials" in _one(report, None, "kind").message


def test_duplicate_ids_across_manifests(exported, tmp_path):
    _, manifest = exported
    other = export_csv(_animal(3), tmp_path / "other")
    _, report = read_manifests([manifest, other])
    assert "the same animal id" in _one(report, None, "id").message


def test_cli_import(exported, tmp_path, capsys):
    _, manifest = exported
    other = export_csv(_animal(5), tmp_path / "csv5")
    out = tmp_path / "two.h5"
    assert cli(["import", str(manifest), str(other), "--out", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    assert sorted(load_animals(out)) == [3, 5]
    before = out.read_bytes()
    assert cli(["import", str(manifest), "--out", str(out)]) == 1       # no --force
    assert "file exists" in capsys.readouterr().err and out.read_bytes() == before
    assert cli(["import", str(manifest), "--out", str(out), "--force"]) == 0
    assert sorted(load_animals(out)) == [3]
    _edit(manifest, lambda m: m["units"].pop("time"))                   # ms read as s
    assert cli(["import", str(manifest), "--out", str(out), "--force"]) == 1
    err = capsys.readouterr().err
    assert "ms passed as s" in err and "nothing written" in err
    assert sorted(load_animals(out)) == [3]                              # the old file stays
