"""Isovelocity ramps end to end (docs/design.md): the trial kind ``ramp`` through the
protocol CSV, the virtual lab, the recording checks and the dynamic fit; and the
identification's option to fit named trials on their command lengths
(``IdentifySettings.command_lengths``, ``identify --command-lengths``)."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import huxley_casadi as hc
from huxley_casadi import protocol, virtual_lab
from huxley_casadi.cli import main
from huxley_casadi.design.candidates import candidate_trials
from huxley_casadi.errors import UserError
from huxley_casadi.estimation import fresh_simulator
from huxley_casadi.io import check_file, load_animals, write_animals
from huxley_casadi.problems import dynamic as dynamic_problem
from huxley_casadi.problems import joint as joint_problem
from huxley_casadi.workflows.identify import command_length_trials

#: the shipped file's c1/c2 factor (its provenance), so that lab need not calibrate
C12 = 15.95
#: one of animal 2's designed ramps (docs/design.md §4): fast shortening, 0.73 s
RAMP = "ramp_shorten_1.00mm_40mm_s_150Hz"
ANIMAL = 2


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A recording of virtual animal 2 from a protocol CSV holding one designed ramp (and
    the lab's one force–length trial): the protocol, the file, the animal, its truth."""
    d = tmp_path_factory.mktemp("ramp_lab")
    P = hc.Parameters.virtual_animal(ANIMAL)
    ramp = candidate_trials(P, names=[RAMP])[0].trial
    csv = d / "protocol.csv"
    protocol.write_protocol_csv(csv, [ramp], P.l_mtc_opt, P.pulse_width)
    h5 = d / "lab.h5"
    virtual_lab.generate(h5, seed=777, animals=[ANIMAL], trials=["fl_0.00mm"], c12_factor=C12,
                         force=True, progress=False, protocol_file=csv)
    return dict(dir=d, csv=csv, h5=h5, animal=load_animals(h5)[ANIMAL], truth=P, ramp=ramp)


# -- the kind ------------------------------------------------------------------------------
def test_protocol_csv_round_trip_keeps_the_ramp_kind(tmp_path):
    P = hc.Parameters.virtual_animal(ANIMAL)
    ramp = candidate_trials(P, names=[RAMP])[0].trial
    assert ramp.kind == "ramp"
    path = tmp_path / "p.csv"
    protocol.write_protocol_csv(path, [ramp], P.l_mtc_opt, P.pulse_width)
    (back,) = protocol.read_protocol_csv(path, P.l_mtc_opt)
    assert back.kind == "ramp" and back.name == RAMP
    assert np.max(np.abs(back.l_mtc - ramp.l_mtc)) < 1e-12
    assert back.meta["speed"] == pytest.approx(40e-3) and back.meta["distance"] == -1e-3
    # a file that labels the ramp 'unknown' is read as a ramp (its conditions say so) …
    text = path.read_text().replace(',ramp,', ',unknown,').replace('"kind": "ramp"',
                                                                   '"kind": "unknown"')
    assert ",ramp," not in text
    path.write_text(text)
    assert protocol.read_protocol_csv(path, P.l_mtc_opt)[0].kind == "ramp"
    # … but an isometric train labelled 'unknown' stays unknown
    iso = protocol.isometric_trial(P, "iso", "unknown", 0.0, 5, 100.0, 0.05)
    protocol.write_protocol_csv(path, [iso], P.l_mtc_opt, P.pulse_width)
    assert protocol.read_protocol_csv(path, P.l_mtc_opt)[0].kind == "unknown"


def test_the_lab_records_the_ramp_as_a_ramp_and_the_checker_accepts_it(lab):
    kinds = {tr.name: tr.kind for tr in lab["animal"].trials}
    assert kinds == {"fl_0.00mm": "force_length", RAMP: "ramp"}
    rep = check_file(lab["h5"])
    assert rep.ok and not rep.warnings, [str(p) for p in rep.problems]
    # a ramp without its speed is a warning naming the field; a negative speed an error
    a = lab["animal"]
    for meta, severity in ((lambda m: m.pop("speed"), "warning"),
                           (lambda m: m.update(speed=-0.04), "error")):
        trials = []
        for tr in a.trials:
            m = dict(tr.meta)
            if tr.kind == "ramp":
                meta(m)
            trials.append(dataclasses.replace(tr, meta=m))
        path = lab["dir"] / f"bad_{severity}.h5"
        if severity == "error":
            with pytest.raises(UserError, match="ramp speed -0.04"):
                write_animals(path, [dataclasses.replace(a, trials=trials)], force=True)
            continue
        write_animals(path, [dataclasses.replace(a, trials=trials)], force=True)
        (p,) = check_file(path).warnings
        assert (p.trial, p.field) == (RAMP, "speed") and "missing" in p.message


def test_the_dynamic_and_joint_problems_fit_the_ramp(lab):
    a, P = lab["animal"], lab["truth"]
    ramp = a.trial(RAMP)
    dp = dynamic_problem.prepare(a.trials, P, animal=ANIMAL)
    assert [tr.name for tr in dp.trials] == [RAMP]
    assert dp.residual.size == ramp.t.size == 1461
    jp = joint_problem.prepare(a.trials, a.fibre_length_rest, P, animal=ANIMAL)
    assert [tr.name for tr in jp.trials] == [RAMP, "fl_0.00mm"]
    # and the truth parameters fit the recorded ramp to about the noise (0.3 % F_max)
    F = fresh_simulator(ramp, "collocation", P.pulse_width).run(P).force
    rms = float(np.sqrt(np.mean((F - ramp.force) ** 2)))
    assert 0.95 < rms / (virtual_lab.FORCE_NOISE * P.F_max) < 1.4


# -- the command lengths -------------------------------------------------------------------
def test_command_lengths_replace_the_named_trials_only(lab):
    a, P, csv = lab["animal"], lab["truth"], lab["csv"]
    trials, rec = command_length_trials(a, csv)
    by = {tr.name: tr for tr in trials}
    old = {tr.name: tr for tr in a.trials}
    assert list(by) == list(old) and rec["trials"] == [RAMP]
    assert by["fl_0.00mm"] is old["fl_0.00mm"]                      # untouched
    new, rec_ramp = by[RAMP], old[RAMP]
    assert new.kind == "ramp" and not new.smooth_length and rec_ramp.smooth_length
    for f in ("t", "force", "pulse_times"):
        assert np.array_equal(getattr(new, f), getattr(rec_ramp, f)), f
    # the lengths are the command's (the candidate's exact ramp, to the CSV's 10 digits)
    # moved by the offset …
    dl = lab["ramp"].l_mtc - P.l_mtc_opt
    assert np.max(np.abs(new.l_mtc - (dl + rec["offset"]))) < 1e-12
    # … which is the least-squares one: the lab's motor zero, l_MTC,opt, to 0.1 µm
    assert rec["offset"] == pytest.approx(P.l_mtc_opt, abs=1e-7)
    sse = lambda c: float(np.sum((rec_ramp.l_mtc - dl - c) ** 2))        # noqa: E731
    assert sse(rec["offset"]) < min(sse(rec["offset"] + 1e-8), sse(rec["offset"] - 1e-8))
    assert rec["rms_difference"][RAMP] < 1e-6            # 12-bit steps of 0.98 µm
    assert rec["sha256"] and rec["file"] == str(csv)
    # on the command the truth fits the ramp to the noise, on the smoothed record not
    rms = {}
    for name, tr in (("command", new), ("recorded", rec_ramp)):
        F = fresh_simulator(tr, "collocation", P.pulse_width).run(P).force
        rms[name] = float(np.sqrt(np.mean((F - tr.force) ** 2))) / (virtual_lab.FORCE_NOISE
                                                                     * P.F_max)
    assert rms["command"] < 1.05 and rms["recorded"] > 1.15, rms
    # a different problem, so that a checkpoint of one is not taken for the other
    keys = {dynamic_problem.prepare(t, P, animal=ANIMAL).key for t in (a.trials, trials)}
    assert len(keys) == 2


def _bad_protocol(lab, name, trial):
    path = lab["dir"] / name
    protocol.write_protocol_csv(path, [trial], lab["truth"].l_mtc_opt, lab["truth"].pulse_width)
    return path


def test_command_lengths_mismatches_are_one_line(lab):
    P, ramp = lab["truth"], lab["ramp"]
    short = dataclasses.replace(ramp, t=ramp.t[:-1], l_mtc=ramp.l_mtc[:-1])
    path = _bad_protocol(lab, "short.csv", short)
    with pytest.raises(UserError) as e:
        command_length_trials(lab["animal"], path)
    msg = str(e.value)
    assert len(msg.splitlines()) == 1
    for part in (str(path), f"animal {ANIMAL}", repr(RAMP), "field 't'", "1460 samples in the "
                 "protocol, 1461 in the recording"):
        assert part in msg, (part, msg)
    # the same samples but another movement (a ramp 10 % longer)
    longer = dataclasses.replace(ramp, l_mtc=P.l_mtc_opt + 1.1 * (ramp.l_mtc - P.l_mtc_opt))
    with pytest.raises(UserError, match=r"field 'l_mtc': the recorded length is .* µm RMS off"):
        command_length_trials(lab["animal"], _bad_protocol(lab, "longer.csv", longer))
    other = dataclasses.replace(ramp, name="not_recorded")
    with pytest.raises(UserError, match="none of the protocol's trials"):
        command_length_trials(lab["animal"], _bad_protocol(lab, "other.csv", other))


def test_identify_cli_lists_the_flag_and_refuses_a_mismatch_in_one_line(lab, tmp_path,
                                                                        capsys):
    with pytest.raises(SystemExit) as e:
        main(["identify", "--help"])
    assert e.value.code == 0 and "--command-lengths" in capsys.readouterr().out
    ramp = lab["ramp"]
    path = _bad_protocol(lab, "short_cli.csv", dataclasses.replace(ramp, t=ramp.t[:-1],
                                                                   l_mtc=ramp.l_mtc[:-1]))
    rc = main(["identify", "--data", str(lab["h5"]), "--animal", str(ANIMAL),
               "--command-lengths", str(path), "-o", str(tmp_path / "id"), "-q"])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and len(err.splitlines()) == 1 and "field 't'" in err, err
    rc = main(["identify", "--data", str(lab["h5"]), "--animal", str(ANIMAL),
               "--command-lengths", str(tmp_path / "nothing.csv"), "-o", str(tmp_path / "id"),
               "-q"])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and "--command-lengths" in err and "no such file" in err, err


def test_settings_round_trip_and_record_the_option(lab):
    from huxley_casadi import cli
    from huxley_casadi.commands import identify as identify_cmd

    args = cli.build_parser().parse_args(["identify", "--data", str(lab["h5"]), "--animal", "2",
                                          "--command-lengths", str(lab["csv"])])
    s = identify_cmd.settings_from(args)
    assert s == hc.IdentifySettings(command_lengths=str(lab["csv"]))
    assert hc.IdentifySettings.from_dict(json.loads(json.dumps(s.to_dict()))) == s
    assert s.recorded_options({})["command_lengths"] == str(lab["csv"])
    assert "command_lengths" not in hc.IdentifySettings().recorded_options({})


def test_identify_fits_the_ramp_on_its_command_lengths(lab, capsys):
    """One cheap procedure (one round, one start) on the force–length trial and the ramp:
    stage 2 fits the ramp, and the provenance records the command lengths."""
    s = hc.IdentifySettings(starts=1, max_rounds=1, workers=1, command_lengths=str(lab["csv"]))
    r = hc.identify(lab["h5"], ANIMAL, s, progress=True, stream=None)
    d = r.data
    assert list(d["stage2"]["per_trial_rmse"]) == [RAMP]
    cl = d["provenance"]["options"]["command_lengths"]
    assert cl["trials"] == [RAMP] and cl["offset"] == pytest.approx(lab["truth"].l_mtc_opt,
                                                                     abs=1e-7)
    assert d["provenance"]["settings"]["command_lengths"] == str(lab["csv"])
    assert "command lengths: 1 trial(s)" in capsys.readouterr().err


def test_reports_name_the_ramp_and_the_energetics_ignore_it(lab):
    from huxley_casadi.problems.energetics import prepare as prepare_costs
    from huxley_casadi.reporting.energetics_figures import figure3_trials, trial_title

    a = lab["animal"]
    ramp = a.trial(RAMP)
    assert trial_title(ramp) == "shortening ramp, 1 mm, 40 mm/s"
    assert ramp not in figure3_trials(a.trials)
    with pytest.raises(UserError, match="no metabolic trials"):
        prepare_costs(lab["truth"], a.trials, animal=ANIMAL)
