"""Bad recordings and manifests: one line naming file, animal, trial and field, never a
traceback, and nothing written when an import fails."""
from __future__ import annotations

import json
import re

import h5py
import numpy as np
import pytest

from huxley_casadi.cli import main as cli
from huxley_casadi.csv_import import export_csv, import_csv, read_manifests
from huxley_casadi.io import DataError, check_file, load_animals, write_animals

from test_csv_import import FL, _animal, _edit
from test_io import MET, SIN, _tr, make_animal


@pytest.fixture
def good(tmp_path):
    path = tmp_path / "good.h5"
    write_animals(path, [make_animal(1), make_animal(2)])
    return path


@pytest.fixture
def exported(tmp_path):
    return export_csv(_animal(), tmp_path / "csv", units={"time": "ms", "length": "mm",
                                                          "force": "mN", "mass": "mg"})


def _edit_h5(path, fn):
    with h5py.File(path, "a") as f:
        fn(f)


def _one_line_error(path) -> str:
    """The DataError of loading ``path``, checked to be one line per error, no traceback."""
    with pytest.raises(DataError) as e:
        load_animals(path)
    msg = str(e.value)
    lines = msg.splitlines()
    assert all(ln.startswith("error: ") for ln in (lines if len(lines) == 1 else lines[1:])), msg
    return msg


def _errors(report, fld=None, trial=None):
    return [p for p in report.errors if (fld is None or p.field == fld)
            and (trial is None or p.trial == trial)]


def _no_output_left(folder, out):
    assert not out.exists()
    assert not [p for p in folder.iterdir() if p.name.endswith(".tmp")]


# -- animal ids ---------------------------------------------------------------------------
@pytest.mark.parametrize("bad", ["../x", "a/b", "a\\b", "..", ".", "", "x" * 100, "a b",
                                 "é1"])
def test_an_id_that_is_not_a_safe_file_name_is_refused(good, bad):
    _edit_h5(good, lambda f: f["animals/1"].attrs.__setitem__("id", bad))
    report = check_file(good)
    errs = _errors(report, "id")
    assert len(errs) == 1 and errs[0].animal == "1", str(report)
    assert str(good) in str(errs[0])
    _one_line_error(good)


@pytest.mark.parametrize("bad", ["a\x00b", "../../etc", "/abs", "..", ""])
def test_a_manifest_id_that_leaves_the_output_folder_is_refused(exported, tmp_path, bad):
    _edit(exported, lambda m: m["animal"].__setitem__("id", bad))
    out = tmp_path / "out.h5"
    with pytest.raises(DataError, match="field 'id'"):
        import_csv([exported], out)
    _no_output_left(tmp_path, out)


def test_two_groups_with_the_same_id_are_an_error_naming_both(good):
    _edit_h5(good, lambda f: f["animals/2"].attrs.__setitem__("id", 1))
    report = check_file(good)
    (err,) = _errors(report, "id")
    assert "/animals/1" in err.message and "/animals/2" in err.message
    assert str(good) in str(err)
    _one_line_error(good)


def test_an_id_too_large_for_the_file_is_refused(good):
    _edit_h5(good, lambda f: f["animals/1"].attrs.__setitem__("id", str(10 ** 30)))
    assert _errors(check_file(good), "id")


# -- a damaged file -----------------------------------------------------------------------
def _overwrite(signature: bytes):
    """Overwrite the first HDF5 structure with ``signature`` (a B-tree, a heap, an object
    header) with other bytes, as a bad disk or an interrupted copy would."""
    def damage(path):
        data = bytearray(path.read_bytes())
        i = data.find(signature, 64)
        if i < 0:
            pytest.skip(f"no {signature!r} structure in this file")
        data[i:i + 16] = b"\xa5" * 16
        path.write_bytes(bytes(data))
    return damage


def _truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])


def _middle(path):
    data = bytearray(path.read_bytes())
    n = len(data) // 2
    data[n:n + 4096] = b"\xff" * 4096
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("damage", [_overwrite(s) for s in (b"OHDR", b"OCHK", b"BTHD", b"BTLF",
                                                            b"FRHP", b"FHDB", b"TREE", b"GCOL")]
                         + [_truncate, _middle],
                         ids=["OHDR", "OCHK", "BTHD", "BTLF", "FRHP", "FHDB", "TREE", "GCOL",
                              "truncated", "middle"])
def test_a_damaged_file_is_one_error_naming_it(good, damage, capsys):
    damage(good)
    report = check_file(good)
    assert report.errors, str(report)
    assert all(p.file == str(good) for p in report.errors)
    _one_line_error(good)
    assert cli(["check", "--data", str(good)]) == 1
    captured = capsys.readouterr()
    assert "Traceback" not in captured.out + captured.err


# -- a trial without samples, attributes of the wrong type --------------------------------
def _replace(f, path, data):
    attrs = dict(f[path].attrs)
    del f[path]
    f.create_dataset(path, data=data).attrs.update(attrs)


def test_a_zero_length_trial_names_file_animal_trial_and_field(good):
    _edit_h5(good, lambda f: [_replace(f, _tr(SIN) + f"/{n}", np.zeros(0))
                              for n in ("t", "l_mtc", "force")])
    report = check_file(good)
    assert {p.field for p in _errors(report, trial=SIN)} == {"t", "l_mtc", "force"}
    assert all(p.animal == "1" and p.file == str(good) for p in report.errors)
    assert "empty" in _one_line_error(good)


@pytest.mark.parametrize("where, key, value", [
    (_tr(SIN), "kind", np.array([b"sinusoid", b"metabolic"])),
    (_tr(SIN), "kind", np.array([b"sinusoid"])),
    (_tr(SIN), "kind", 3),
    (_tr(SIN), "phase", np.array([1.0, 2.0])),
    ("animals/1", "notes", np.array([1.0, 2.0])),
    ("animals/1", "id", np.array([1, 2])),
])
def test_a_string_attribute_of_the_wrong_type_is_named(good, where, key, value):
    _edit_h5(good, lambda f: f[where].attrs.__setitem__(key, value))
    report = check_file(good)
    errs = _errors(report, key)
    assert errs and errs[0].animal == "1", str(report)
    assert f"field {key!r}" in _one_line_error(good)


def test_a_root_attribute_of_the_wrong_type_is_named(good):
    _edit_h5(good, lambda f: f.attrs.__setitem__("format", np.array([1, 2])))
    assert _errors(check_file(good), "format")


def test_complex_samples_are_refused_not_cast_to_real(good):
    def edit(f):
        force = f[_tr(SIN) + "/force"][()]
        _replace(f, _tr(SIN) + "/force", force + 1e-3j)
    _edit_h5(good, edit)
    (err,) = _errors(check_file(good), "force", SIN)
    assert "complex" in err.message


# -- plausibility of the cycle attributes ---------------------------------------------------
def test_a_movement_start_after_the_trial_is_an_error(good):
    _edit_h5(good, lambda f: f[_tr(MET)].attrs.__setitem__("movement_start", 100.0))
    (err,) = _errors(check_file(good), "movement_start", MET)
    assert "outside the trial" in err.message


@pytest.mark.parametrize("trial, severity", [(MET, "error"), (SIN, "warning")])
def test_a_cycle_longer_than_the_trial_is_reported(good, trial, severity):
    _edit_h5(good, lambda f: f[_tr(trial)].attrs.__setitem__("frequency", 1e-3))
    found = check_file(good).find(trial=trial, fld="frequency")
    assert [p.severity for p in found] == [severity], found


def test_shipped_style_cycles_pass(good):
    assert not check_file(good).find(fld="frequency")


# -- the manifest -----------------------------------------------------------------------------
def test_a_unit_given_as_a_list_is_an_error(exported, tmp_path):
    _edit(exported, lambda m: m["units"].__setitem__("length", ["mm"]))
    _, report = read_manifests([exported])
    (err,) = _errors(report, "units")
    assert "must be a string" in err.message and str(exported) in str(err)


@pytest.mark.parametrize("key, value", [("repeat", 10 ** 30), ("n_pulses", 10 ** 30),
                                        ("repeat", 2.5), ("pulse_rate", 1e30),
                                        ("weird", 10 ** 30)])
def test_absurd_numbers_are_errors_and_nothing_is_written(exported, tmp_path, key, value):
    _edit(exported, lambda m: m["trials"][0].__setitem__(key, value))
    out = tmp_path / "out.h5"
    with pytest.raises(DataError) as e:
        import_csv([exported], out)
    assert f"field {key!r}" in str(e.value) and "\n" not in str(e.value)
    _no_output_left(tmp_path, out)


def test_a_manifest_with_a_byte_order_mark_is_read(exported, tmp_path):
    exported.write_bytes(b"\xef\xbb\xbf" + exported.read_bytes())
    report = import_csv([exported], tmp_path / "out.h5")
    assert report.ok, str(report)


def _csv(exported, trial=FL):
    return exported.parent / f"{trial}.csv"


def test_a_semicolon_decimal_comma_csv_hints_at_it(exported, tmp_path):
    p = _csv(exported)
    p.write_text(p.read_text().replace(",", ";").replace(".", ","))
    _, report = read_manifests([exported])
    assert any("decimal-comma" in e.message for e in _errors(report, trial=FL)), str(report)


def test_a_comma_separated_decimal_comma_csv_hints_at_it(exported, tmp_path):
    p = _csv(exported)
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:2] + [ln.replace(".", ",") for ln in lines[2:]]) + "\n")
    _, report = read_manifests([exported])
    assert any("decimal comma?" in e.message for e in _errors(report, trial=FL)), str(report)


def test_a_quoted_decimal_comma_cell_hints_at_it(exported):
    p = _csv(exported)
    lines = p.read_text().splitlines()
    cells = lines[2].split(",")
    cells[1] = '"' + cells[1].replace(".", ",") + '"'
    lines[2] = ",".join(cells)
    p.write_text("\n".join(lines) + "\n")
    _, report = read_manifests([exported])
    (err,) = _errors(report, trial=FL)
    assert err.field == "l_mtc" and "decimal comma?" in err.message


def test_a_complex_force_cell_is_refused_as_complex(exported):
    p = _csv(exported)
    lines = p.read_text().splitlines()
    cells = lines[2].split(",")
    cells[2] = cells[2] + "+1j"
    lines[2] = ",".join(cells)
    p.write_text("\n".join(lines) + "\n")
    _, report = read_manifests([exported])
    (err,) = _errors(report, "force", FL)
    assert "complex" in err.message


def test_a_csv_outside_the_manifest_folder_is_refused_unless_allowed(exported, tmp_path):
    secret = tmp_path / "secret.csv"
    secret.write_text("first line: do not show\n1,2,3\n")
    _edit(exported, lambda m: m["trials"][0].__setitem__("file", "../secret.csv"))
    out = tmp_path / "out.h5"
    with pytest.raises(DataError) as e:
        import_csv([exported], out)
    assert "outside the manifest's folder" in str(e.value)
    assert "do not show" not in str(e.value)
    _no_output_left(tmp_path, out)
    # allowed explicitly, the file is read (and its problems reported as usual)
    _, report = read_manifests([exported], allow_outside=True)
    assert not any("outside" in p.message for p in report.errors)
    assert any(p.field == "t" and "missing from the header" in p.message for p in report.errors)


def test_an_absolute_csv_path_is_refused(exported, tmp_path):
    target = _csv(exported).resolve()
    moved = tmp_path / "elsewhere.csv"
    moved.write_bytes(target.read_bytes())
    _edit(exported, lambda m: m["trials"][0].__setitem__("file", str(moved)))
    _, report = read_manifests([exported])
    assert any("outside" in p.message for p in _errors(report, "file"))
    assert read_manifests([exported], allow_outside=True)[1].ok
    # the command line: refused, then imported with --allow-outside
    from huxley_casadi import cli

    out = tmp_path / "moved.h5"
    assert cli.main(["import", str(exported), "--out", str(out), "--quiet"]) == 1
    assert not out.exists()
    assert cli.main(["import", str(exported), "--out", str(out), "--allow-outside",
                     "--quiet"]) == 0 and out.exists()


# -- the location once -------------------------------------------------------------------------
def test_the_location_is_named_once(good, tmp_path, capsys):
    assert cli(["plot", "--data", str(good), "--animal", "1", "--trial", "nope",
                "--out", str(tmp_path / "n.png")]) == 1
    err = capsys.readouterr().err
    assert "no trial 'nope'" in err and len(re.findall(r"animal 1\b", err)) == 1, err


def test_a_refusal_of_the_trial_itself_names_the_trial_once(good, monkeypatch):
    import huxley_casadi.io.checks as checks

    def refuse(raw, smooth_length=False):
        raise ValueError(f"trial {raw.name!r}: refused")
    monkeypatch.setattr(checks, "to_trial", refuse)
    errs = check_file(good).errors
    assert errs and all(str(p).count(f"trial {p.trial!r}") == 1 for p in errs), errs


def test_manifest_json_holds_no_traceback(exported, tmp_path, capsys):
    exported.write_text(json.dumps({"animal": {"id": 3}, "units": {"length": ["mm"]},
                                    "trials": []}))
    assert cli(["import", str(exported), "--out", str(tmp_path / "o.h5")]) == 1
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err and "field 'units'" in captured.err
    assert not (tmp_path / "o.h5").exists()
