"""The quick study's reduced recording: a few trials of the first animals.

:data:`QUICK` is the reduced study of ``huxley-casadi study --quick``: the default
identification procedure with one start per fit, on ten of the 36 force trials of each of
the first two animals (and every metabolic trial);
:func:`quick_trials` picks an animal's trials for it and :func:`write_quick_data` writes
the reduced recording the quick study works on.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Sequence

import h5py

from ..io import Animal, load_animals, read_provenance, write_animals
from ..records import file_sha256

#: the file name of the quick study's recording in the study directory
QUICK_DATA = "quick_data.h5"

#: the reduced study of ``--quick``: the default procedure (problems/procedure.py) with one
#: start per fit, on a few trials. Its steps are all needed to reach the noise floor: stage
#: 1 with the literature prior of the dynamic parameters (problems.dynamic.PRIOR) puts
#: F_max off by the prior's error in the 100-Hz plateau (animal 1: +8.3 %), and a stage 2
#: held at that F_max settles at the optimum of the wrong problem (animal 1: RMSE_rel
#: 1.13 % against the truth's 0.28 %, κ +68 %, g2 −91 %), so the first stage 2 fits F_max
#: too; the second stage 1 and the joint fit then remove the static errors of up to 4 %
#: that stage 1 with the prior dynamics leaves (docs/identification.md §1). Two rounds:
#: the joint fit follows round 2's stage 1.
QUICK = dict(
    starts=1,               # dynamic starts
    static_starts=1,        # static starts
    max_rounds=2,           # static/dynamic rounds before the joint fit
    animals=2,              # the first animals of the file, unless --animals says otherwise
    # per animal: the force–length trials nearest these offsets from l_MTC,opt [m] (the
    # whole range, two of them long enough for passive force), the force–frequency trials
    # nearest these stimulation rates [Hz], the con/ecc sinusoid pairs nearest these
    # (amplitude [m], frequency [Hz]) conditions, and every metabolic trial
    force_length_offsets=(-1.0e-3, -0.25e-3, 0.25e-3, 0.75e-3),
    force_frequency_rates=(30.0, 100.0),
    sinusoids=((0.25e-3, 2.0), (0.50e-3, 3.0)),
    # the procedure's options, as IdentifySettings() has them: stage 2 over up to two
    # samples per step, the joint fit in one pass on the refined grid by trust-region
    # least squares
    samples_per_step=2, joint=True, joint_single_pass=True, refine_solver="trf",
)


def _nearest(trials, score):
    return min(trials, key=lambda tr: (score(tr), tr.name)) if trials else None


def quick_trials(trials: Sequence) -> list:
    """The trials of one animal that the quick study keeps (see :data:`QUICK`).

    Selection by kind and condition attributes (``meta``: ``offset``, ``pulse_rate``,
    ``amplitude``, ``frequency``, ``phase``), so that it works on any recording: the
    force–length trials nearest each offset of ``QUICK["force_length_offsets"]`` (all of
    them when they carry no ``offset``); every metabolic trial; the force–frequency
    trials nearest each rate of ``QUICK["force_frequency_rates"]``; per condition of
    ``QUICK["sinusoids"]`` the nearest concentric and eccentric sinusoid; every ramp (a
    designed trial, recorded for what it adds). Trials without
    an attribute count as farthest, ties go to the first name in sort order; protocol
    order is kept.
    """
    keep = set()
    fl = [tr for tr in trials if tr.kind == "force_length"]
    if fl and all("offset" in tr.meta for tr in fl):
        for off in QUICK["force_length_offsets"]:
            keep.add(_nearest(fl, lambda t: abs(float(t.meta["offset"]) - off)).name)
    else:
        keep.update(tr.name for tr in fl)
    ff = [tr for tr in trials if tr.kind == "force_frequency"]
    for rate in QUICK["force_frequency_rates"]:
        tr = _nearest(ff, lambda t: abs(float(t.meta.get("pulse_rate", math.inf)) - rate))
        if tr is not None:
            keep.add(tr.name)
    sin = [tr for tr in trials if tr.kind == "sinusoid"]
    for amp, freq in QUICK["sinusoids"]:
        for phase in ("con", "ecc"):
            cand = [t for t in sin if t.meta.get("phase") == phase] or sin
            tr = _nearest(cand, lambda t: abs(float(t.meta.get("amplitude", math.inf)) - amp) / amp
                          + abs(float(t.meta.get("frequency", math.inf)) - freq) / freq)
            if tr is not None:
                keep.add(tr.name)
    return [tr for tr in trials if tr.kind in ("metabolic", "ramp") or tr.name in keep]


def write_quick_data(data, out_path, animals) -> Path:
    """Write the quick study's recording: ``animals`` (ids) of ``data`` with
    :func:`quick_trials`, and ``data``'s provenance (the truth parameters of virtual data).

    An existing file made from the same source (its SHA-256 is stored in the root
    attribute ``source_sha256``) and with the same animals is kept as it is, so that the
    identification checkpoints (keyed by the trial data) stay valid across reruns.
    """
    out_path = Path(out_path)
    src_sha = file_sha256(data)
    ids = ",".join(map(str, animals))
    if out_path.exists():
        try:
            with h5py.File(out_path, "r") as f:
                if (f.attrs.get("source_sha256") == src_sha and f.attrs.get("source_animals") == ids):
                    return out_path
        except OSError:
            pass
    full = load_animals(data, smooth_length=False)
    reduced = []
    for k in animals:
        a = full[k]
        reduced.append(Animal(id=a.id, mass=a.mass, fibre_length_rest=a.fibre_length_rest,
                              temperature=a.temperature,
                              notes=(a.notes + " " if a.notes else "") + "(quick-study subset)",
                              trials=quick_trials(a.trials)))
    write_animals(out_path, reduced, force=True, provenance=read_provenance(data) or None,
                  attrs=dict(source=str(data), source_sha256=src_sha, source_animals=ids,
                             quick_selection=json.dumps(QUICK)))
    return out_path
