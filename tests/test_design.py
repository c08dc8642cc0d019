"""Optimal experiment design (docs/design.md): the information of a set of trials, the
criteria, the selection, and the ``design`` command with its protocol CSV read back by
``lab``."""
from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

import huxley_casadi as hc
from huxley_casadi import protocol
from huxley_casadi.cli import main
from huxley_casadi.cost import Eqn14Residual
from huxley_casadi.design.candidates import CandidateSettings, candidate_trials
from huxley_casadi.design.criteria import Criterion, loss
from huxley_casadi.design.information import NAMES, information, log_sensitivities
from huxley_casadi.design.selection import exchange, greedy, total_information
from huxley_casadi.errors import UserError
from huxley_casadi.estimation import DYNAMIC_BOUNDS, Evaluator, LeastSquaresProblem, ParameterSpace
from huxley_casadi.io import load_animals
from huxley_casadi.parameters import DYNAMIC
from huxley_casadi.workflows.results import IdentificationResult

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data" / "virtual_lab.h5"
#: the shipped file's c1/c2 factor (its provenance), so that lab need not calibrate
C12 = 15.95


def _short_trials(P):
    """Two short isometric trains (a candidate family's) at different lengths and rates."""
    return [protocol.isometric_trial(P, "iso_a", "force_frequency", 0.0, 5, 100.0, 0.05),
            protocol.isometric_trial(P, "iso_b", "force_length", 0.25e-3, 3, 50.0, 0.06)]


# -- information ------------------------------------------------------------------------
def test_fim_of_a_set_is_the_sum_of_the_trials_fims():
    """The set's FIM from the estimation's residual Jacobian (Eqn 14 rows over both trials,
    in z = log θ, divided by the rows' weights) equals the sum of the design's per-trial
    FIMs, computed separately."""
    P = hc.Parameters.virtual_animal(2)
    trs = _short_trials(P)
    sigma = 0.003 * P.F_max
    infos = information(trs, P, sigma, DYNAMIC)
    total = infos[0].fim + infos[1].fim
    res = Eqn14Residual([tr.t for tr in trs], [np.zeros_like(tr.t) for tr in trs], P.F_max)
    space = ParameterSpace.from_bounds(DYNAMIC_BOUNDS)
    pb = LeastSquaresProblem(label="design test", trials=trs, residual=res, base=P,
                             space=space, sens_names=DYNAMIC)
    ev = Evaluator(pb)(space.to_z({n: getattr(P, n) for n in DYNAMIC}))
    assert ev.ok, ev.message
    JF = ev.J / res.row_scale()[:, None]
    fim_set = JF.T @ JF / sigma ** 2
    err = np.abs(total - fim_set).max() / np.abs(fim_set).max()
    assert err < 1e-8, err
    # and not trivially: each trial alone is far from the sum
    assert not np.allclose(infos[0].fim, fim_set, rtol=0.1)


def test_tied_column_matches_central_differences():
    """∂F/∂log l_CE,opt includes l_PEE,0 = ratio · l_CE,opt (docs/model.md §9)."""
    P = hc.Parameters.virtual_animal(2)
    tr = _short_trials(P)[0]
    F, S = log_sensitivities(tr, P, ("l_ce_opt", "g2"))
    h = 1e-3        # (the force's Newton-tolerance noise, ~1e-8 F_max, over 2h stays small)
    up = P.replace(l_ce_opt=P.l_ce_opt * np.exp(h), l_pee_slack=P.l_pee_slack * np.exp(h))
    dn = P.replace(l_ce_opt=P.l_ce_opt * np.exp(-h), l_pee_slack=P.l_pee_slack * np.exp(-h))

    def force(q):
        # the steps of the sensitivity pass (a Simulator without time-step control): a
        # difference quotient of simulate(), whose steps adapt to each parameter set, is
        # not that of the same discretisation
        return hc.Simulator(tr, pulse_width=q.pulse_width).run(q).force

    fd = (force(up) - force(dn)) / (2 * h)
    err = np.abs(S[:, 0] - fd) / np.max(np.abs(fd))
    # (the largest differences, ~0.3 %, sit at the train's end, where the differences
    # straddle a kink; elsewhere they are ~1e-6)
    assert err.max() < 1e-2 and np.median(err) < 1e-4, (err.max(), np.median(err))
    # without the tie the column would be a different one: l_PEE,0 carries most of it
    up1 = P.replace(l_ce_opt=P.l_ce_opt * np.exp(h))
    dn1 = P.replace(l_ce_opt=P.l_ce_opt * np.exp(-h))
    untied = (force(up1) - force(dn1)) / (2 * h)
    assert np.max(np.abs(untied - fd)) > 0.5 * np.max(np.abs(fd))


# -- criteria ---------------------------------------------------------------------------
def test_criteria_on_a_known_matrix():
    R = np.linalg.qr(np.array([[1.0, 2.0, 0.0], [0.5, -1.0, 1.0], [2.0, 0.0, -1.0]]))[0]
    lam = np.array([4.0, 1.0, 0.25])
    M = R @ np.diag(lam) @ R.T
    names = ("a", "b", "c")
    assert Criterion.parse("D", names).loss(M) == pytest.approx(-np.log(1.0), abs=1e-12)
    assert Criterion.parse("A", names).loss(M) == pytest.approx(0.25 + 1.0 + 4.0)
    C = np.linalg.inv(M)
    assert Criterion.parse("target:b", names).loss(M) == pytest.approx(C[1, 1])
    # the weakest direction of M itself has variance 1/λ_min, and M + 3·vvᵀ cuts it to 1/3.25
    w = Criterion.parse("weakest", names, M)
    assert np.allclose(np.abs(w.direction), np.abs(R[:, 2]))
    assert w.loss(M) == pytest.approx(4.0)
    v = R[:, 2]
    assert w.loss(M + 3.0 * np.outer(v, v)) == pytest.approx(1.0 / 3.25)
    assert loss(np.diag([1.0, 0.0, 1.0]), "A") == np.inf
    with pytest.raises(UserError, match="target:NAME"):
        Criterion.parse("E", names)
    with pytest.raises(UserError, match="'zz' is not one"):
        Criterion.parse("target:zz", names)


# -- selection --------------------------------------------------------------------------
def test_greedy_d_optimal_on_a_toy_problem():
    """M0 = I; rank-one candidates a aᵀ. det(I + a aᵀ) = 1 + |a|², so the first pick is
    the longest a; then diag(10, 1) + (0,2)(0,2)ᵀ has det 50 against 21 for (1,1)."""
    a = [np.array([1.0, 1.0]), np.array([3.0, 0.0]), np.array([0.0, 2.0])]
    Ms = [np.outer(x, x) for x in a]
    d = lambda M: loss(M, "D")   # noqa: E731
    g = greedy(np.eye(2), Ms, 2, d)
    assert g.chosen == [1, 2]
    assert g.path == pytest.approx([-np.log(10.0), -np.log(50.0)])
    assert np.allclose(g.fim, np.eye(2) + Ms[1] + Ms[2])


def test_exchange_is_no_worse_than_greedy_and_finds_the_optimum():
    rng = np.random.default_rng(3)
    p, n, k = 4, 12, 3
    Ms = []
    for _ in range(n):
        A = rng.normal(size=(2, p)) * rng.uniform(0.2, 2.0, size=p)
        Ms.append(A.T @ A)
    M0 = 0.05 * np.eye(p)
    for kind in ("D", "A"):
        f = lambda M: loss(M, kind)   # noqa: E731
        g = greedy(M0, Ms, k, f)
        e = exchange(M0, Ms, k, f)
        best = min(f(total_information(M0, Ms, c)) for c in itertools.combinations(range(n), k))
        assert e.loss <= g.loss + 1e-12
        assert e.loss == pytest.approx(best, rel=1e-12)
        assert e.loss == pytest.approx(f(total_information(M0, Ms, e.chosen)))


# -- candidates -------------------------------------------------------------------------
def test_candidates_respect_the_limits():
    P = hc.Parameters.virtual_animal(8)
    cs = candidate_trials(P)
    assert {c.family for c in cs} == {"sinusoid", "isometric", "ramp"}
    for c in cs:
        fs = 1.0 / np.median(np.diff(c.trial.t))
        assert np.allclose(c.trial.pulse_times * fs, np.round(c.trial.pulse_times * fs))
        assert np.max(np.abs(c.trial.l_mtc - P.l_mtc_opt)) <= 1.0e-3 + 1e-12
        if c.family == "sinusoid":
            assert c.condition["amplitude_mm"] <= 0.5 and c.condition["rate_hz"] <= 150
            assert 0.5 <= c.condition["frequency_hz"] <= 5
    ramp = next(c for c in cs if c.family == "ramp")
    v = np.gradient(ramp.trial.l_mtc, ramp.trial.t)
    assert np.max(np.abs(v)) == pytest.approx(ramp.condition["speed_mm_s"] * 1e-3, rel=1e-3)
    with pytest.raises(UserError, match="amplitudes_mm value 0.8"):
        candidate_trials(P, CandidateSettings(amplitudes_mm=(0.8,)))


# -- the command, and its protocol read back by lab -----------------------------------------
def _fit_file(tmp_path) -> Path:
    """An identification result of virtual animal 2: its truth, and a FIM whose standard
    errors are the size of the shipped study's (g2 loose)."""
    P = hc.Parameters.virtual_animal(2)
    se = np.array([0.004, 0.3, 0.006, 0.002, 0.0003, 0.002, 0.00013, 0.0023, 0.0068, 0.0031])
    d = dict(animal=2, static={n: getattr(P, n) for n in hc.STATIC},
             dynamic={n: getattr(P, n) for n in hc.DYNAMIC},
             fim=dict(names=list(NAMES), fim=np.diag(1 / se ** 2).tolist(), sigma=6.3e-5,
                      se_log=se.tolist()))
    path = tmp_path / "animal_2.json"
    IdentificationResult(d).save(path)
    return path


def test_design_cli_writes_its_files_and_lab_simulates_the_protocol(tmp_path, capsys):
    names = ["ramp_shorten_1.00mm_20mm_s_150Hz", "iso_+0.00mm_100Hz_0.1s",
             "ramp_shorten_0.50mm_10mm_s_100Hz"]
    out = tmp_path / "design"
    rc = main(["design", "--data", str(DATA), "--animal", "2", "--params",
               str(_fit_file(tmp_path)), "-k", "2", "--criterion", "target:g2",
               "--candidates", *names, "--workers", "1", "-o", str(out), "-q"])
    assert rc == 0, capsys.readouterr().err
    for f in ("design_2.csv", "design_2.md", "design_2.png", "design_2.json",
              "design_2_candidates.csv", "protocol_2.csv"):
        assert (out / f).stat().st_size > 0, f
    d = json.loads((out / "design_2.json").read_text())
    assert len(d["recommended"]) == 2 and set(d["recommended"]) <= set(names)
    se_g2 = [row[NAMES.index("g2")] for row in d["se_path"]]
    assert se_g2[0] == pytest.approx(0.3, rel=1e-6) and se_g2[2] < se_g2[1] < se_g2[0]
    rows = (out / "design_2.csv").read_text().splitlines()
    assert rows[0].startswith("rank,trial") and len(rows) == 4
    # the protocol, simulated by the lab for virtual animal 2
    h5 = tmp_path / "lab.h5"
    rc = main(["lab", "--protocol", str(out / "protocol_2.csv"), "--animals", "2",
               "--c12-factor", str(C12), "-o", str(h5), "-q"])
    assert rc == 0, capsys.readouterr().err
    trials = {tr.name: tr for tr in load_animals(h5)[2].trials}
    assert set(trials) == {"fl_0.00mm", *d["recommended"]}
    P = hc.Parameters.virtual_animal(2)
    by_name = {c.name: c for c in candidate_trials(P, names=d["recommended"])}
    for name in d["recommended"]:
        rec, cand = trials[name], by_name[name].trial
        assert np.array_equal(rec.pulse_times, cand.pulse_times)
        assert rec.kind == cand.kind == ("ramp" if name.startswith("ramp") else
                                         "force_frequency")
        assert np.max(np.abs(rec.l_mtc - cand.l_mtc)) < 1e-6      # 12-bit over ±2 mm
        assert rec.force.max() > 0.3 * P.F_max


def test_design_cli_bad_criterion_is_one_line(tmp_path, capsys):
    rc = main(["design", "--data", str(DATA), "--animal", "2", "--params",
               str(_fit_file(tmp_path)), "--criterion", "E", "--candidates",
               "iso_+0.00mm_100Hz_0.1s", "-o", str(tmp_path / "d"), "-q"])
    err = capsys.readouterr().err
    assert rc == 1 and "criterion 'E'" in err and len(err.strip().splitlines()) == 1
