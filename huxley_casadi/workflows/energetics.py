"""Fit one animal's energetic costs: :func:`fit_energetics` (docs/model.md §7, §8 step 3).

Simulates the first cycle of each metabolic trial with the animal's parameters (an
identification result, or on virtual data the truth), fits ``c1, c2, c3 ≥ 0`` by
constrained least squares (:mod:`huxley_casadi.problems.energetics`) and, given an
output directory, writes there:

* ``energetics_K.json`` — ``c1, c2, c3``, ``c1_se, c2_se, c3_se``, ``rmse_pct``,
  ``rmse_w_per_kg``, per-trial ``predicted`` and ``measured`` power, ``trials``,
  ``unconstrained``, ``force_rmse_rel_pct``, ``reference`` (the truth costs when the file
  has them), ``provenance``;
* ``energetics_K_table5.csv``, ``energetics_K_conditions.csv``, ``energetics_K_trials.csv``
  and ``energetics_K.md``;
* with ``figures``: ``energetics_K_fig3.png``, ``energetics_K_fig4.png``,
  ``energetics_K_workloops.png``.

:func:`collect_energetics` gathers a directory's ``energetics_*.json`` into the
across-animal Table 5 and Fig. 4.

The progress display (:mod:`huxley_casadi.progress`) counts :func:`fit_energetics`'s steps
(the first cycles and the fit; with figures, Fig. 3 and then Fig. 4 with the work loops;
the files), naming the one running.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

from .. import progress
from .._version import __version__
from ..errors import UserError
from ..io import load_animals, read_provenance
from ..parameters import ENERGETIC, Parameters, result_mapping
from ..problems import energetics as problem
from ..records import Settings, file_sha256, jsonable, write_json
from ..reporting import energetics_figures as figs
from ..reporting import energetics_tables as tables
from .identify import find_animal
from .results import EnergeticsResult

#: what :func:`fit_energetics` may take the parameters from
SOURCES = ("identification result", "truth")


@dataclass(frozen=True)
class EnergeticsSettings(Settings):
    """The options of an energetics fit; every default is the command line's.

    Attributes
    ----------
    method : "sequential" (c3 from the blebbistatin trials, then c1, c2 from the others:
        the article's) or "joint" (all three at once); both with c ≥ 0.
    noise_sd : known s.d. of the measured metabolic powers [W kg⁻¹] for the standard
        errors (None: estimated from the residuals).
    figures : also draw Fig. 3 (simulates four trials), Fig. 4 and the work loops.
    sim_method : integrator of the first-cycle simulations, "collocation" or "idas".
    """

    method: str = "sequential"
    noise_sd: float | None = None
    figures: bool = False
    sim_method: str = "collocation"

    WHAT = "energetics settings"

    def validate(self) -> "EnergeticsSettings":
        """The settings themselves, checked (:class:`UserError` naming the option)."""
        if self.method not in ("sequential", "joint"):
            raise UserError(f"--fit {self.method}: expected sequential or joint")
        if self.noise_sd is not None and not self.noise_sd > 0:
            raise UserError(f"--noise-sd {self.noise_sd!r}: must be > 0 W/kg")
        if self.sim_method not in ("collocation", "idas"):
            raise UserError(f"--method {self.sim_method}: expected collocation or idas")
        return self


def truth_parameters(data, animal_id) -> Parameters:
    """The truth Parameters of an animal from a virtual-lab file's /provenance/truth."""
    t = (read_provenance(data).get("truth") or {}).get(str(animal_id))
    if not isinstance(t, dict):
        raise UserError(f"{data}: animal {animal_id}: no truth parameters in /provenance/truth "
                        f"(not a virtual-lab file?); use --params")
    try:
        return Parameters(**{k: v for k, v in t.items() if k in Parameters.NAMES})
    except ValueError as e:
        raise UserError(f"{data}: animal {animal_id}: truth parameters: {e}") from None


def reference_costs(data, animal_id) -> dict | None:
    """The truth c1, c2, c3 of an animal when the file records them, else None."""
    t = (read_provenance(data).get("truth") or {}).get(str(animal_id))
    if not isinstance(t, dict) or not all(k in t for k in ENERGETIC):
        return None
    return {k: float(t[k]) for k in ENERGETIC}


def parameters_of(source, animal_id) -> Parameters:
    """Parameters from an identification result (path, dict or result object) or a flat
    JSON of code names, checked to be of animal ``animal_id`` when it says whose they are."""
    try:
        d = result_mapping(source)          # (read once, by the one parameter parser)
    except ValueError as e:
        raise UserError(f"{source}: {e}") from None
    if isinstance(d, dict) and d.get("animal") is not None and str(d["animal"]) != str(animal_id):
        raise UserError(f"{source}: parameters of animal {d['animal']}, not of animal {animal_id}")
    try:
        return Parameters.from_result(d)
    except ValueError as e:
        raise UserError(f"{source}: {e}") from None


def fit_energetics(data, animal, params=None, settings: EnergeticsSettings | None = None, *,
                   truth: bool = False, out=None, argv=None) -> EnergeticsResult:
    """Fit c1, c2, c3 of animal ``animal`` of the recording ``data``.

    ``params``: the animal's mechanics, an identification result (``animal_K.json`` path,
    its dict, or an :class:`~huxley_casadi.workflows.results.IdentificationResult`) or a
    flat JSON of code names; with ``truth`` the file's truth parameters instead. With
    ``out`` the files of the module docstring are written there. Bad input raises
    :class:`~huxley_casadi.errors.UserError`.
    """
    t_start = time.perf_counter()
    s = (settings or EnergeticsSettings()).validate()
    if (params is None) == (not truth):
        raise UserError("give the parameters: --params animal_K.json or --truth")
    a = find_animal(load_animals(data), animal, data)
    P = truth_parameters(data, a.id) if truth else parameters_of(params, a.id)
    drawn = s.figures and out is not None
    with progress.current().counter(f"energetics, animal {a.id}", 4 if drawn else 2) as steps:
        return _fit(data, a, P, s, params, truth, out, argv, t_start, drawn, steps)


def _fit(data, a, P: Parameters, s: EnergeticsSettings, params, truth: bool, out, argv,
         t_start: float, drawn: bool, steps) -> EnergeticsResult:
    """:func:`fit_energetics` of animal ``a`` with the parameters ``P``, counting its
    ``steps`` (a :class:`~huxley_casadi.progress.Counter`)."""
    n_met = sum(tr.kind == "metabolic" for tr in a.trials)
    steps.advance(0, f"first cycles of {n_met} metabolic trials, fit of c1, c2, c3")
    try:
        prob = problem.prepare(P, a.trials, animal=a.id, method=s.method, noise_sd=s.noise_sd,
                               sim_method=s.sim_method, mass=a.mass)
        res = prob.solve()
    except UserError as e:
        raise UserError(f"{data}: {e}") from None
    steps.advance(1, "Fig. 3 (simulates four trials)" if drawn else "the files")
    res["reference"] = reference_costs(data, a.id)
    res["parameters_source"] = "truth" if truth else _source_name(params)
    res["provenance"].update(
        command="huxley-casadi energetics", argv=list(argv) if argv is not None else None,
        data=str(data), data_sha256=file_sha256(data), animal=str(a.id),
        parameters_source=res["parameters_source"],
        parameters_sha256=_source_sha(params) if not truth else None,
        noise_sd=s.noise_sd, package=__version__, settings=s.to_dict())
    stem = f"energetics_{a.id}"
    outdir = None if out is None else Path(out)
    if outdir is not None:
        outdir.mkdir(parents=True, exist_ok=True)
    if drawn:
        fitted = P.replace(**{k: res[k] for k in ENERGETIC})
        res["figure3"] = figs.figure3(fitted, figs.figure3_trials(a.trials),
                                      outdir / f"{stem}_fig3.png", mass=a.mass,
                                      method=s.sim_method,
                                      title=f"Animal {a.id}: force and metabolic power")
        steps.advance(1, "Fig. 4, work loops")
        figs.figure4([res], outdir / f"{stem}_fig4.png", title=f"Animal {a.id}")
        figs.work_loops(res, prob.traces(), P.l_mtc_opt, outdir / f"{stem}_workloops.png")
        steps.advance(1, "the files")
    res["provenance"]["wall_time_s"] = time.perf_counter() - t_start
    d = json.loads(json.dumps(jsonable(res), allow_nan=False))
    if outdir is not None:
        write_json(outdir / f"{stem}.json", d)
        tables.write_animal_report(d, outdir, stem)
    steps.advance(1, "done")
    return EnergeticsResult(d)


def _source_name(params) -> str:
    return str(params) if isinstance(params, (str, Path)) else f"{type(params).__name__} object"


def _source_sha(params) -> str | None:
    return file_sha256(params) if isinstance(params, (str, Path)) else None


def collect_energetics(directory) -> list[dict]:
    """Gather ``energetics_*.json`` of ``directory`` into the across-animal tables
    (``energetics_table5.csv``, ``energetics_conditions.csv``, ``energetics_summary.md``)
    and Fig. 4 (``energetics_fig4.png``); returns the results, ordered by animal."""
    d = Path(directory)
    paths = sorted(d.glob("energetics_*.json"))
    if not paths:
        raise UserError(f"{d}: no energetics_*.json files to collect")
    results = [EnergeticsResult.load(p).data for p in paths]
    results.sort(key=lambda r: tables.animal_key(r.get("animal")))
    tables.write_summary(results, d)
    figs.figure4(results, d / "energetics_fig4.png")
    return results


def summary(d: dict) -> str:
    """A few lines on an energetics result (its dict)."""
    def pm(k):
        return f"{k} = {d[k]:.4g} ± {d[f'{k}_se']:.2g}" if d.get(f"{k}_se") is not None \
            else f"{k} = {d[k]:.4g}"

    lines = [f"animal {d['animal']} ({d['method']}): " + ", ".join(pm(k) for k in ENERGETIC)
             + " (c1, c2 [J/kg], c3 [W/kg])"]
    bound = [k for k, v in d["at_bound"].items() if v]
    if bound:
        lines.append(f"  at bound 0: {', '.join(bound)}; unconstrained: " + ", ".join(
            f"{k} = {d['unconstrained'][k]:.4g}" for k in ENERGETIC))
    f = d.get("force_rmse_rel_pct")
    lines.append(f"  P_met RMSE {d['rmse_pct']:.2f} % ({d['rmse_w_per_kg']:.3f} W/kg) pre-"
                 f"blebbistatin; post-blebbistatin {d['rmse_bleb_pct']:.2f} % "
                 f"({d['rmse_bleb_w_per_kg']:.3f} W/kg); force RMSE_rel "
                 + (f"{f:.2f} % F_max" if f is not None else "–"))
    ref = d.get("reference")
    if ref:
        lines.append("  truth: " + ", ".join(f"{k} = {ref[k]:.4g}" for k in ENERGETIC))
    return "\n".join(lines)
