"""The report's numbers for people, its like-for-like comparisons with the article, and the
verdict "recovered" / "not recovered: …" on virtual data.

References are independent: hand-computed values, and the article's own printed numbers
(its Table 4 must give the text's 11.4 % (s.d. 2.8 %) by the report's computation).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from huxley_casadi.parameters import DYNAMIC, STATIC, Parameters
from huxley_casadi.reporting import article, recovery
from huxley_casadi.reporting.formatting import fmt, pm, status_words


# -- numbers for people ------------------------------------------------------------------------
@pytest.mark.parametrize("v, digits, want", [
    (1.5e3, 3, "1500"), (6.98e4, 3, "69\u202f800"), (1.6e4, 2, "16\u202f000"),
    (1.4e5, 2, "1.4·10⁵"), (0.0251, 3, "0.0251"), (1.234e-4, 3, "1.23·10⁻⁴"),
    (2.3, 3, "2.30"), (9.996, 3, "10.0"), (-0.004, 2, "−0.0040"), (-1e-9, 3, "−1.00·10⁻⁹"),
    (0.0, 3, "0"), (None, 3, "–"), (float("nan"), 3, "–"), (True, 3, "yes"),
])
def test_fmt(v, digits, want):
    assert fmt(v, digits) == want


@pytest.mark.parametrize("m, s, want", [
    (270.4, 39.0, "270 ± 39"), (581.0, 104.0, "581 ± 104"), (11.43, 2.77, "11.4 ± 2.8"),
    (0.3002, 0.0012, "0.3002 ± 0.0012"), (35600.0, 48300.0, "36\u202f000 ± 48\u202f000"),
    (1.6e5, 4e4, "(1.60 ± 0.40)·10⁵"), (-0.0001, 0.001, "−0.0001 ± 0.0010"),
    (20.0, None, "20.0"), (None, 1.0, "–"),
])
def test_pm_shares_one_precision(m, s, want):
    assert pm(m, s) == want


def test_no_negative_zero():
    from huxley_casadi.reporting.formatting import fixed

    assert fixed(-0.0004, 2) == "0.00" and fixed(-0.006, 2) == "−0.01"
    assert fmt(-0.0) == "0"


def test_status_words_keep_unknown_codes():
    assert status_words("Solve_Succeeded") == "converged"
    assert "accepted, flagged" in status_words("Stalled_Cost")
    assert status_words("Weird_Code") == "solver status Weird_Code"
    assert status_words("Converged_Tiny_Step") == "converged (tiny step test)"


# -- like for like with the article ------------------------------------------------------------
def test_crossval_spread_is_the_articles_computation():
    """The article's 11.4 % (s.d. 2.8 %) is the mean and s.d. of the nine per-parameter-set
    means of its Table 4 (rows: parameter sets); the s.d. over all 72 entries is 5.24."""
    sp = article.crossval_spread(article.TABLE4, parameters_in_columns=False)
    assert round(sp["mean"], 1) == 11.4 and round(sp["sd"], 1) == 2.8
    assert sp["sd"] == pytest.approx(2.7731, abs=1e-4)
    assert sp["entries_sd"] == pytest.approx(5.2376, abs=1e-4)
    # the study's layout (data in rows) is the transpose: the same numbers
    sq = article.crossval_spread(article.TABLE4.T)
    assert sq["per_set"] == pytest.approx(sp["per_set"], rel=1e-15)
    # row 1 by hand: the mean over the other eight animals' data
    assert sp["per_set"][0] == pytest.approx((9.4 + 3.5 + 11.4 + 16.0 + 12.4 + 10.6 + 6.3
                                              + 6.9) / 8, rel=1e-15)


def test_each_article_number_names_its_source():
    A = article.ARTICLE
    # the metabolic RMSE and the force RMSE both come from Table 5's columns
    assert (A["met_rmse_pct"].source, A["force_rmse_metabolic"].source) == ("Table 5", "Table 5")
    assert A["met_rmse_pct"].value() == "17.4 ± 12.8"
    assert A["force_rmse_metabolic"].value() == "6.9 ± 1.9"
    assert A["met_rmse_pct_text"].text() == "20.3 ± 12.6 (text)"
    assert A["dynamic_rmse"].text() == "5.1 ± 1.6 (Table 3)"
    assert (A["repeat_con"].value(), A["repeat_bleb"].value()) == ("1.8 ± 1.7", "1.2 ± 0.7")


def _trial(measured, bleb=False, phase="con", amp=0.25e-3, freq=2.0):
    return dict(measured=measured, blebbistatin=bleb,
                condition=dict(phase=phase, amplitude=amp, frequency=freq))


def test_repeat_variation_is_the_rms_difference_from_the_repeats_mean():
    res = dict(trials=[_trial(20.0), _trial(22.0), _trial(30.0, amp=0.5e-3),
                       _trial(25.0, phase="ecc"), _trial(9.0, True), _trial(10.0, True, "ecc"),
                       _trial(14.0, True)])
    v = article.repeat_variation(res)
    assert v["con"] == pytest.approx(1.0, rel=1e-15) and v["n_con"] == 2
    assert v["bleb"] == pytest.approx(math.sqrt((4 + 1 + 9) / 3), rel=1e-15)
    one = dict(trials=[_trial(20.0), _trial(9.0, True)])
    assert article.repeat_variation(one)["con"] is None
    s = article.repeat_summary([res, one, dict(trials=[_trial(20.0), _trial(23.0)])])
    assert s["con"]["n"] == 2 and s["con"]["mean"] == pytest.approx(1.25, rel=1e-15)
    assert s["con"]["sd"] == pytest.approx(np.std([1.0, 1.5], ddof=1), rel=1e-15)


# -- recovered / not recovered -------------------------------------------------------------------
def _ident(truth: Parameters, se_g2: float, g2_factor: float, rmse: float) -> dict:
    names = list(DYNAMIC)
    return dict(static={n: getattr(truth, n) for n in STATIC},
                dynamic={**{n: getattr(truth, n) for n in DYNAMIC},
                         "g2": g2_factor * truth.g2},
                rmse_rel=rmse,
                fim=dict(names=names, se_log=[se_g2 if n == "g2" else 0.01 for n in names],
                         weak_directions=[dict(se=se_g2, combination="+0.99·log g2",
                                               vector={"g2": 0.99, "f1": 0.1})]))


def test_a_parameter_off_along_a_weak_direction_counts_as_recovered_and_is_named():
    P = Parameters.virtual_animal(1)
    truth = {n: getattr(P, n) for n in (*STATIC, *DYNAMIC)}
    v = recovery.judge(_ident(P, 0.2, 1.3, 0.30), truth, 0.30)
    assert v.recovered and v.text() == ("recovered (g2 +30 % along the weak direction "
                                        "+0.99·log g2)")
    # the same deviation with a small standard error is not explained
    v = recovery.judge(_ident(P, 0.05, 1.3, 0.30), truth, 0.30)
    assert not v.recovered and v.text() == "not recovered: g2 +30 %"
    # within tolerance everywhere, but 0.06 percentage points above the noise floor
    v = recovery.judge(_ident(P, 0.05, 1.05, 0.36), truth, 0.30)
    assert not v.recovered and v.text().startswith("not recovered: RMSE_rel 0.360 % against "
                                                   "the truth's 0.300 %")
    v = recovery.judge(_ident(P, 0.05, 1.05, 0.349), truth, 0.30)
    assert v.recovered and v.text() == "recovered"
