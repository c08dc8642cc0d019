#!/usr/bin/env python
"""Acceptance of the energetics fit on the virtual laboratory (docs/model.md §7).

For every animal of a virtual-lab file, the metabolic trials are fitted with the truth
dynamic and static parameters (``huxley-casadi energetics --truth``), the standard errors
from the known power noise (``/provenance/power_noise``, 1.5 W/kg). Checked:

* c1–c3 within two standard errors of the truth: ``z = (ĉ − c_true) / se`` per animal and
  cost. With 3 costs × 9 animals, 27 |z| values; if the SEs are right, each exceeds 2 with
  probability 4.55 %, so about one is expected to: the verdict is statistical — Σz² within
  the central 99 % of χ²(3N) and the number of |z| > 2 not improbably large
  (binomial upper tail ≥ 1 %) — and the literal per-animal count is reported beside;
* the prediction RMSE at the level of the injected noise: the pooled RMS of
  (predicted − measured) over all pre-blebbistatin trials, against the central 99 % of
  σ·sqrt(χ²(Σ(n_i − 2)) / Σn_i) (two costs fitted per animal);
* the first-cycle features of the fit (cut first cycle, smoothed quantised length) against
  the generator's noise-free ones (``/provenance/truth/K/first_cycle``): the RMS of the power
  difference they make with the truth costs [W/kg] — simulation error, not noise.

With ``--params-dir DIR`` the same fit is run with the identified parameters
(``DIR/animal_K.json``) and its numbers are reported beside. Prints a table per animal
and writes ``--doc`` (default results/energetics_virtual_lab.md); result JSONs, tables and
Fig. 4 go to ``--out``.

Exit codes: 0 accepted, 1 bad input, 2 solver failure, 4 acceptance criteria not met.

    python scripts/acceptance_energetics.py --data data/virtual_lab.h5 \\
        [--params-dir results/identification]
"""
from __future__ import annotations

import argparse
import datetime
import math
import shlex
import sys
import time
from pathlib import Path

import numpy as np
from scipy import stats

from huxley_casadi.reporting import energetics_tables as report
from huxley_casadi.workflows.energetics import (EnergeticsSettings, collect_energetics,
                                                fit_energetics)
from huxley_casadi.energetics import COSTS
from huxley_casadi.errors import SolverFailure, UserError
from huxley_casadi.io import file_sha256, load_animals, read_provenance

#: two-sided probability level of the statistical checks
LEVEL = 0.99


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="acceptance_energetics.py", description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/virtual_lab.h5", metavar="FILE",
                   help="virtual-lab HDF5 file (default: %(default)s)")
    p.add_argument("--animals", default=None, metavar="K,K,...",
                   help="animals to check (default: every animal of the file)")
    p.add_argument("--params-dir", default=None, metavar="DIR",
                   help="also fit with the identified parameters DIR/animal_K.json")
    p.add_argument("--out", default="results/energetics_acceptance", metavar="DIR",
                   help="directory of the result JSONs, tables and Fig. 4 (default: %(default)s)")
    p.add_argument("--doc", default="results/energetics_virtual_lab.md", metavar="MD",
                   help="Markdown report to write (default: %(default)s)")
    p.add_argument("--noise-sd", type=float, default=None, metavar="W_PER_KG",
                   help="s.d. of the power noise for the SEs [W/kg] (default: the file's "
                        "/provenance/power_noise)")
    p.add_argument("--method", choices=("sequential", "joint"), default="sequential",
                   help="fit (default: %(default)s)")
    return p.parse_args(argv)


# -- checks -----------------------------------------------------------------------------------
def z_scores(res: dict, truth: dict) -> dict:
    """(ĉ − c_true) / se per cost (NaN without a finite SE)."""
    out = {}
    for k in COSTS:
        se = res.get(f"{k}_se")
        out[k] = (res[k] - truth[k]) / se if se and se > 0 else math.nan
    return out


def feature_error(res: dict, first_cycle: dict, truth: dict) -> dict:
    """The fit's cycle features against the generator's noise-free ones: the largest
    relative difference of J̄1, J̄2, γ̄ and the RMS of the power difference they make with
    the truth costs [W/kg] (r_F of each trial; no noise)."""
    rel, dp = [], []
    for row in res["trials"]:
        fc = first_cycle.get(row["name"])
        if fc is None:
            continue
        for a, b in (("j1", "j1_mean"), ("j2", "j2_mean"), ("gamma", "gamma_mean")):
            ref = float(fc[b])
            if ref != 0:
                rel.append(abs(row[a] - ref) / abs(ref))
        r = 0.0 if row["blebbistatin"] else row["r_F"]
        p_fit = r * (truth["c1"] * row["j1"] + truth["c2"] * row["j2"]) + truth["c3"] * row["gamma"]
        dp.append(p_fit - float(fc["p_pred"]))
    return dict(max_rel=max(rel) if rel else math.nan,
                rms_w_per_kg=float(np.sqrt(np.mean(np.square(dp)))) if dp else math.nan)


def pre_residuals(res: dict) -> np.ndarray:
    return np.array([r["predicted"] - r["measured"] for r in res["trials"]
                     if not r["blebbistatin"]])


def verdict(runs: dict, sigma: float) -> dict:
    """The statistical checks over all animals of one parameter source."""
    z = np.array([[runs[k]["z"][c] for c in COSTS] for k in runs], dtype=float)
    zf = z[np.isfinite(z)]
    n_z = zf.size
    chi2 = float(np.sum(zf ** 2))
    lo, hi = stats.chi2.ppf([(1 - LEVEL) / 2, (1 + LEVEL) / 2], n_z) if n_z else (math.nan,) * 2
    n_out = int(np.sum(np.abs(zf) > 2))
    p_tail = float(stats.binom.sf(n_out - 1, n_z, 2 * stats.norm.sf(2))) if n_z else math.nan
    resid = np.concatenate([pre_residuals(runs[k]["result"]) for k in runs])
    n = resid.size
    dof = n - 2 * len(runs)
    rmse = float(np.sqrt(np.mean(resid ** 2)))
    rlo, rhi = (sigma * np.sqrt(stats.chi2.ppf([(1 - LEVEL) / 2, (1 + LEVEL) / 2], dof) / n)
                if dof > 0 else (math.nan, math.nan))
    ok_c = bool(n_z and lo <= chi2 <= hi and p_tail >= 1 - LEVEL)
    ok_rmse = bool(rlo <= rmse <= rhi)
    return dict(n_z=n_z, chi2=chi2, chi2_band=(float(lo), float(hi)), n_outside_2se=n_out,
                expected_outside=n_z * 2 * stats.norm.sf(2), binom_tail=p_tail,
                animals_all_within=sum(all(abs(v) <= 2 for v in runs[k]["z"].values()
                                           if math.isfinite(v)) for k in runs),
                rmse=rmse, rmse_band=(float(rlo), float(rhi)), n_pre=n, dof=dof,
                ok_costs=ok_c, ok_rmse=ok_rmse, ok=ok_c and ok_rmse)


# -- tables -------------------------------------------------------------------------------------
def _f(v, d=4):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{d}g}"


def _pm(d: dict, k: str, digits: int = 3) -> str:
    if d.get(k) is None:
        return "–"
    sd = d.get(f"{k}_sd")
    return f"{d[k]:.{digits}g}" + (f" ± {sd:.2g}" if sd is not None else "")


def animal_table(runs: dict, truths: dict) -> list[list[str]]:
    rows = []
    for k, run in runs.items():
        res, z, fe = run["result"], run["z"], run["features"]
        row = [str(k)]
        for c in COSTS:
            bound = "⁰" if res["at_bound"].get(c) else ""
            row += [_f(truths[k][c]), f"{_f(res[c])}{bound} ± {_f(res[c + '_se'], 2)}",
                    f"{z[c]:+.2f}" if math.isfinite(z[c]) else "–"]
        row += [_f(res["rmse_w_per_kg"], 3), _f(res["rmse_pct"], 3),
                _f(res.get("force_rmse_rel_pct"), 3), _f(fe["rms_w_per_kg"], 2),
                _f(fe["max_rel"], 2),
                "yes" if all(abs(v) <= 2 for v in z.values() if math.isfinite(v)) else "NO"]
        rows.append(row)
    return rows


HEADERS = (["animal"] + [h for c in COSTS for h in (f"{c} truth", f"{c} fit ± s.e.", f"z {c}")]
           + ["RMSE [W/kg]", "RMSE [%]", "force RMSE_rel [%]", "feature err [W/kg]",
              "feature max rel", "all |z| ≤ 2"])


def markdown(headers, rows) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def plain(headers, rows) -> str:
    w = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(headers)]
    out = ["  ".join(h.rjust(w[i]) for i, h in enumerate(headers))]
    out += ["  ".join(c.rjust(w[i]) for i, c in enumerate(r)) for r in rows]
    return "\n".join(out)


def verdict_text(v: dict, sigma: float) -> str:
    lo, hi = v["chi2_band"]
    rlo, rhi = v["rmse_band"]
    return "\n".join([
        f"- costs: Σz² = {v['chi2']:.1f} over {v['n_z']} costs (central {LEVEL:.0%} of "
        f"χ²({v['n_z']}): {lo:.1f}–{hi:.1f}); |z| > 2 for {v['n_outside_2se']} of {v['n_z']} "
        f"(expected {v['expected_outside']:.1f}; P(≥ {v['n_outside_2se']}) = {v['binom_tail']:.3f}); "
        f"animals with all three within 2 s.e.: {v['animals_all_within']} — "
        f"**{'pass' if v['ok_costs'] else 'FAIL'}**",
        f"- prediction RMSE over the {v['n_pre']} pre-blebbistatin trials: {v['rmse']:.3f} W/kg "
        f"(injected noise σ = {sigma:g} W/kg; central {LEVEL:.0%} for {v['dof']} residual "
        f"degrees of freedom: {rlo:.3f}–{rhi:.3f} W/kg) — **{'pass' if v['ok_rmse'] else 'FAIL'}**",
    ])


# -- main ------------------------------------------------------------------------------------------
def run_source(data, animals, truths, first_cycles, *, out, sigma, method, params_dir=None,
               log=print) -> dict:
    runs = {}
    for k in animals:
        t0 = time.perf_counter()
        if params_dir is None:
            res = fit_energetics(data, k, None, EnergeticsSettings(method=method, noise_sd=sigma),
                                 truth=True, out=out).data
        else:
            pj = Path(params_dir) / f"animal_{k}.json"
            if not pj.exists():
                log(f"animal {k}: {pj} missing; skipped")
                continue
            res = fit_energetics(data, k, str(pj), EnergeticsSettings(method=method, noise_sd=sigma),
                                 out=out).data
        runs[k] = dict(result=res, z=z_scores(res, truths[k]),
                       features=feature_error(res, first_cycles.get(k, {}), truths[k]),
                       wall=time.perf_counter() - t0)
        log(f"animal {k}: fitted in {runs[k]['wall']:.1f} s")
    if runs:
        collect_energetics(out)
    return runs


def main(argv=None) -> int:
    args = parse_args(argv)
    t_start = time.perf_counter()
    try:
        prov = read_provenance(args.data)
    except OSError as e:
        raise UserError(f"{args.data}: cannot read: {e}") from None
    if not prov.get("truth"):
        raise UserError(f"{args.data}: no /provenance/truth: not a virtual-lab file")
    all_ids = [str(k) for k in load_animals(args.data)]
    ids = all_ids if not args.animals else [s.strip() for s in args.animals.split(",")]
    for k in ids:
        if k not in all_ids or k not in prov["truth"]:
            raise UserError(f"{args.data}: no animal {k!r} with truth parameters")
    sigma = float(args.noise_sd if args.noise_sd is not None else prov.get("power_noise", math.nan))
    if not (math.isfinite(sigma) and sigma > 0):
        raise UserError(f"{args.data}: no /provenance/power_noise; give --noise-sd")
    truths = {k: {c: float(prov["truth"][k][c]) for c in COSTS} for k in ids}
    fcs = {k: prov["truth"][k].get("first_cycle", {}) for k in ids}
    out = Path(args.out)
    log = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731

    sources = {"truth": run_source(args.data, ids, truths, fcs, out=out / "truth", sigma=sigma,
                                   method=args.method, log=log)}
    if args.params_dir:
        sources["identified"] = run_source(args.data, ids, truths, fcs, out=out / "identified",
                                           sigma=sigma, method=args.method,
                                           params_dir=args.params_dir, log=log)
    verdicts = {s: verdict(r, sigma) for s, r in sources.items() if r}

    doc = ["# Energetics on the virtual laboratory\n",
           f"Generated by `scripts/acceptance_energetics.py` on "
           f"{datetime.date.today().isoformat()} in {time.perf_counter() - t_start:.0f} s. "
           f"Rerun with\n\n```\npython scripts/acceptance_energetics.py "
           + shlex.join(sys.argv[1:] if argv is None else list(argv)) + "\n```\n",
           f"Data: `{args.data}` (sha256 `{file_sha256(args.data)[:16]}…`), generator "
           f"{prov.get('generator')} {prov.get('generator_version')}, package "
           f"{prov.get('package_version')}, seed {prov.get('seed')}, c1/c2 factor "
           f"{prov.get('c12_factor')} (truth c1, c2 = published × factor; c3 published), "
           f"power noise σ = {prov.get('power_noise')} W/kg, r_F ~ U({prov.get('r_F_low')}, "
           f"{prov.get('r_F_high')}).\n",
           f"Fit: {args.method} (c3 from the blebbistatin trials, then c1, c2 ≥ 0 from the "
           f"others), standard errors from the known noise σ = {sigma:g} W/kg. "
           f"z = (fit − truth) / s.e.; ⁰ marks a cost at its bound 0 (its s.e. is the one it "
           f"would have if free). RMSE over the pre-blebbistatin trials (Table 5); force "
           f"RMSE_rel (Eqn 14) over their simulated first cycles. \"feature err\" is the RMS "
           f"power difference [W/kg] that the fit's first-cycle features make against the "
           f"generator's noise-free ones, both with the truth costs (simulation differences: "
           f"cut first cycle and smoothed 12-bit length here, full trial and exact length "
           f"there); \"feature max rel\" the largest relative difference of J̄1, J̄2, γ̄.\n"]
    ok = True
    for s, runs in sources.items():
        if not runs:
            continue
        rows = animal_table(runs, truths)
        print(f"\n== {s} parameters ==")
        print(plain(HEADERS, rows))
        v = verdicts[s]
        print(verdict_text(v, sigma).replace("**", ""))
        across = report.across_animals([r["result"] for r in runs.values()])
        doc += [f"## With the {s} parameters\n", markdown(HEADERS, rows) + "\n",
                verdict_text(v, sigma) + "\n",
                "Per condition, across animals (mean ± s.d. of the within-animal means; "
                "model efficiency = net work / metabolic energy of the first cycle; "
                "measured activation fraction = blebbistatin power / power of the same "
                "movement). For comparison: the article predicts efficiencies 0.15 "
                "(concentric) and −0.13 (eccentric); Lemaire et al. (2019) measured "
                "activation fractions 0.37 ± 0.07 (concentric) and 0.56 ± 0.17 (eccentric).\n",
                markdown(["condition", "measured [W/kg]", "predicted [W/kg]",
                          "activation fraction (model)", "activation fraction (measured)",
                          "efficiency (model)"],
                         [[c["condition"], _pm(c, "measured"), _pm(c, "predicted"),
                           _pm(c, "activation_fraction", 2),
                           _pm(c, "activation_fraction_measured", 2), _pm(c, "efficiency", 2)]
                          for c in across]) + "\n",
                f"Tables and Fig. 4 of all animals: `{out / s}/energetics_summary.md`, "
                f"`{out / s}/energetics_fig4.png`.\n"]
        if s == "truth":
            ok = ok and v["ok"]
    if "identified" in sources and sources["identified"]:
        side = []
        for k in ids:
            a, b = sources["truth"].get(k), sources["identified"].get(k)
            if a is None or b is None:
                continue
            side.append([k] + [f"{_f(x['result'][c])} ({x['z'][c]:+.1f})" for c in COSTS
                               for x in (a, b)]
                        + [_f(a["result"]["rmse_w_per_kg"], 3), _f(b["result"]["rmse_w_per_kg"], 3),
                           _f(a["result"]["rmse_pct"], 3), _f(b["result"]["rmse_pct"], 3)])
        hdr = ["animal"] + [f"{c} {s}" for c in COSTS for s in ("truth", "identified")] + \
            ["RMSE truth [W/kg]", "RMSE identified [W/kg]", "RMSE truth [%]", "RMSE identified [%]"]
        print("\n== side by side: fit (z) ==")
        print(plain(hdr, side))
        doc += ["## Truth and identified parameters side by side (fit, z)\n", markdown(hdr, side) + "\n"]
    Path(args.doc).parent.mkdir(parents=True, exist_ok=True)
    Path(args.doc).write_text("\n".join(doc).rstrip("\n") + "\n")
    print(f"\nwritten {args.doc}; acceptance (truth parameters): {'PASS' if ok else 'FAIL'}")
    return 0 if ok else 4


if __name__ == "__main__":
    try:
        sys.exit(main())
    except UserError as e:
        print(f"acceptance_energetics.py: error: {e}", file=sys.stderr)
        sys.exit(1)
    except SolverFailure as e:
        print(f"acceptance_energetics.py: solver failure: {e}", file=sys.stderr)
        sys.exit(2)
