"""The parameter set of the Huxley MTC model (docs/model.md §9 code names, SI units).

A :class:`Parameters` is immutable; :meth:`Parameters.replace` returns a modified copy.
The symbolic model takes every numeric parameter as an input (see
:data:`Parameters.NAMES` for the order of :meth:`Parameters.to_vector`), so a built model
is re-solved with new values without being rebuilt.

The energetic costs ``c1, c2, c3`` are None until they are known (an identification fits
the mechanics only; :func:`huxley_casadi.fit_energetics` fits the costs). They scale the
metabolic outputs alone (Eqns 11–12), so an unknown cost enters the model as 0 and the
metabolic power outputs of such a simulation leave out its term.
"""
from __future__ import annotations

import dataclasses
import difflib
import json
import math
import numbers
import os
from dataclasses import dataclass
from typing import ClassVar, Mapping

import numpy as np

from .errors import UserError
from .parameter_sets import lemaire2025

# name: (display name with unit, unit, kind of check)
#   kind: "pos" > 0, "nonneg" >= 0, "frac" in (0, 1), "any" finite
_META: dict[str, tuple[str, str, str]] = {
    "f1": ("Attachment rate f1 [s⁻¹]", "1/s", "pos"),
    "g1": ("Detachment rate g1 [s⁻¹]", "1/s", "pos"),
    "g2": ("Detachment rate g2 (x<0) [s⁻¹]", "1/s", "pos"),
    "g3": ("Detachment rate offset g3 (x>1) [s⁻¹]", "1/s", "nonneg"),
    "tau_act": ("Activation time constant τ_act [s]", "s", "pos"),
    "tau_deact": ("Deactivation time constant τ_deact [s]", "s", "pos"),
    "kappa": ("Ca²⁺ sensitivity κ [-]", "1", "pos"),
    "n_coop": ("Cooperativity n [-]", "1", "pos"),
    "F_max": ("Maximal isometric force F_max [N]", "N", "pos"),
    "l_ce_opt": ("CE optimum length l_CE,opt [m]", "m", "pos"),
    "l_see_slack": ("SEE slack length l_SEE,0 [m]", "m", "pos"),
    "eps_see": ("SEE strain at F_max ε_SEE [-]", "1", "pos"),
    "l_pee_slack": ("PEE slack length l_PEE,0 [m]", "m", "pos"),
    "eps_pee": ("PEE strain at F_max ε_PEE [-]", "1", "pos"),
    "width": ("CE force–length width w [-]", "1", "pos"),
    "s_opt": ("Optimum sarcomere length s_opt [m]", "m", "pos"),
    "h": ("Attachment range h [m]", "m", "pos"),
    "sigma": ("Rate-function smoothing σ [-]", "1", "pos"),
    "x_split": ("Energy split bond length x_split [-]", "1", "any"),
    "pulse_width": ("Stimulus pulse width [s]", "s", "pos"),
    "eps_reg": ("Regularising spring stiffness ε_reg [-]", "1", "pos"),
    "gamma_rest": ("Resting Ca²⁺ γ_rest [-]", "1", "frac"),
    "c1": ("Cross-bridge cost c1 [J kg⁻¹]", "J/kg", "nonneg"),
    "c2": ("Cross-bridge cost c2 (x>x_split) [J kg⁻¹]", "J/kg", "nonneg"),
    "c3": ("Activation cost c3 [W kg⁻¹]", "W/kg", "nonneg"),
}

#: The six parameters of the dynamic fit (docs/model.md §8 step 2).
DYNAMIC = ("f1", "g2", "g3", "tau_act", "tau_deact", "kappa")
#: The four parameters of the static fit (docs/model.md §8 step 1).
STATIC = ("F_max", "l_ce_opt", "l_see_slack", "eps_pee")
#: The energetic parameters (docs/model.md §7).
ENERGETIC = ("c1", "c2", "c3")
#: The SI unit of every parameter, by code name (the one unit table of the project).
UNITS: dict[str, str] = {name: meta[1] for name, meta in _META.items()}


@dataclass(frozen=True)
class Parameters:
    """Every parameter of docs/model.md, under its §9 code name, in SI units.

    Defaults: the fixed values of docs/model.md §9; for the animal-specific ones the values of
    virtual animal 1 (docs/experiment.md), so that ``Parameters()`` is a working muscle.
    ``l_pee_slack`` defaults to ``l_ce_opt`` (docs/model.md §9: 1.0 · l_CE,opt) when left None.
    """

    # cross-bridge rates (docs/model.md §5), s⁻¹ for the normalised bond length
    f1: float = 3.4e2
    g1: float = 100.0
    g2: float = 1.6e4
    g3: float = 5.3e2
    # activation (docs/model.md §4)
    tau_act: float = 0.036
    tau_deact: float = 0.079
    kappa: float = 0.26
    n_coop: float = 2.0
    # morphology (docs/model.md §2, §3)
    F_max: float = 24e-3
    l_ce_opt: float = 6.1e-3
    l_see_slack: float = 1.8e-3
    eps_see: float = 0.04
    l_pee_slack: float | None = None
    eps_pee: float = 0.55
    width: float = 0.56
    # sarcomere geometry (docs/model.md §5)
    s_opt: float = 2.6e-6
    h: float = 10e-9
    sigma: float = 0.05
    x_split: float = 0.8
    # stimulation, regularisation, rest state (docs/model.md §1, §6)
    pulse_width: float = 4e-3
    eps_reg: float = 1e-4
    gamma_rest: float = 1e-4
    # energetics (docs/model.md §7): c1, c2 in J kg⁻¹ per unit normalised flux, c3 in W kg⁻¹;
    # None: not known
    c1: float | None = None
    c2: float | None = None
    c3: float | None = None

    NAMES: ClassVar[tuple[str, ...]] = tuple(_META)

    def __post_init__(self) -> None:
        if self.l_pee_slack is None:
            object.__setattr__(self, "l_pee_slack", self.l_ce_opt)
        for name in self.NAMES:
            value = getattr(self, name)
            if value is None and name in ENERGETIC:
                continue
            # float() would take True as 1 and "0.025" as a number: a value is a real number
            if isinstance(value, (bool, np.bool_, str, bytes)):
                raise ValueError(f"parameter {name}: {value!r} is not a number")
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"parameter {name}: {value!r} is not a number") from None
            object.__setattr__(self, name, v)
            kind = _META[name][2]
            if not math.isfinite(v):
                raise ValueError(f"parameter {name}: {v!r} is not finite")
            if kind == "pos" and not v > 0:
                raise ValueError(f"parameter {name}: {v!r} must be > 0 [{_META[name][1]}]")
            if kind == "nonneg" and not v >= 0:
                raise ValueError(f"parameter {name}: {v!r} must be >= 0 [{_META[name][1]}]")
            if kind == "frac" and not 0 < v < 1:
                raise ValueError(f"parameter {name}: {v!r} must lie in (0, 1)")
        # lengths that cannot be SI metres (mm passed as m, or µm passed as m)
        for name in ("l_ce_opt", "l_see_slack", "l_pee_slack"):
            v = getattr(self, name)
            if not 1e-5 <= v <= 1.0:
                raise ValueError(f"parameter {name}: {v!r} m is not a plausible length in metres")
        if not 0.05 <= self.width <= 2.0:
            raise ValueError(f"parameter width: {self.width!r} must lie in [0.05, 2]")

    # -- copies and vectors ------------------------------------------------------------
    def replace(self, **changes: float) -> "Parameters":
        """A copy with some values changed (validated like the original)."""
        unknown = set(changes) - set(self.NAMES)
        if unknown:
            raise ValueError(f"unknown parameter(s): {', '.join(sorted(unknown))}")
        return dataclasses.replace(self, **changes)

    def to_vector(self) -> np.ndarray:
        """All numeric values in the order of :data:`NAMES` (the model's ``p`` input); an
        unknown energetic cost enters as 0 (see the module docstring)."""
        return np.array([0.0 if getattr(self, n) is None else getattr(self, n)
                         for n in self.NAMES], dtype=float)

    @classmethod
    def from_vector(cls, values) -> "Parameters":
        values = np.asarray(values, dtype=float).ravel()
        if values.size != len(cls.NAMES):
            raise ValueError(f"expected {len(cls.NAMES)} parameter values, got {values.size}")
        return cls(**dict(zip(cls.NAMES, values)))

    def to_dict(self, known_only: bool = False) -> dict[str, float | None]:
        """Every parameter by code name (None: an unknown cost; ``known_only``: left out)."""
        d = {n: getattr(self, n) for n in self.NAMES}
        return {n: v for n, v in d.items() if v is not None} if known_only else d

    @classmethod
    def from_dict(cls, d: dict) -> "Parameters":
        unknown = set(d) - set(cls.NAMES)
        if unknown:
            raise ValueError(f"unknown parameter(s): {', '.join(sorted(unknown))}")
        return cls(**d)

    @property
    def costs_known(self) -> bool:
        """Whether c1, c2 and c3 are all known."""
        return all(getattr(self, n) is not None for n in ENERGETIC)

    @classmethod
    def from_result(cls, result, energetics=None) -> "Parameters":
        """The parameters of a result: an identification result (``animal_K.json``: its
        ``parameters`` section, else ``static``/``dynamic``), an energetics result
        (``energetics_K.json``: ``c1, c2, c3`` over the parameters its fit used), an
        export's ``parameters.json`` or a flat mapping of code names, given as a mapping,
        a path, or an object with ``to_dict()``. ``energetics`` (same kinds) adds the
        costs of an energetics result to an identification's. Code names that none of
        them give take the defaults. The reading is strict (:func:`read_parameters` says
        the rules); bad input raises :class:`~huxley_casadi.errors.UserError` (a
        ``ValueError``) naming the file and the field."""
        return read_parameters(result, energetics)[0]

    @staticmethod
    def display_name(name: str) -> str:
        return _META[name][0]

    @staticmethod
    def unit(name: str) -> str:
        return _META[name][1]

    # -- derived quantities ------------------------------------------------------------
    @property
    def l_mtc_opt(self) -> float:
        """MTC length with the CE at optimum in a maximal isometric contraction [m]."""
        return self.l_ce_opt + self.l_see_slack * (1.0 + self.eps_see)

    @property
    def x_per_m(self) -> float:
        """Bond-length shift per metre of CE length change, s_opt/(2 h l_CE,opt) (Eqn 9)."""
        return self.s_opt / (2.0 * self.h * self.l_ce_opt)

    @property
    def mass(self) -> float:
        """Bundle mass from specific tension 150 kN m⁻² and density 1060 kg m⁻³ [kg]."""
        return self.F_max * self.l_ce_opt * 1060.0 / 150e3

    # -- the virtual animals -----------------------------------------------------------
    @classmethod
    def virtual_animal(cls, k: int) -> "Parameters":
        """Virtual animal ``k`` (1…9) of docs/experiment.md: static table, Table 3, energetics."""
        return cls(**lemaire2025.virtual_animal(k))


# -- reading parameters from results -------------------------------------------------------
#: sections of a result that hold parameter values, merged in this order: the
#: identification's static and dynamic fits, an energetics section, the full set (an
#: identification's and an export's ``parameters``)
SECTIONS = ("static", "dynamic", "energetics", "parameters")
#: top-level keys of the results this package writes that are not parameter values
#: (identification ``animal_K.json``, energetics ``energetics_K.json``, export
#: ``parameters.json``); any of them, or a section, makes a mapping a result
RESULT_KEYS = frozenset({
    "animal", "provenance", "rmse_rel", "static_rmse", "starts", "fim", "static_fim",
    "rounds", "stage1", "stage2", "joint", "wall_time", "method", "c1_se", "c2_se", "c3_se",
    "at_bound", "unconstrained", "rmse_pct", "rmse_w_per_kg", "rmse_bleb_pct",
    "rmse_bleb_w_per_kg", "force_rmse_rel_pct", "predicted", "measured", "trials", "dof",
    "noise_sd", "units", "mass", "reference", "parameters_source", "figure3", "source",
    "names", "vector", "defaulted", "anchor_at_l_ce_opt", "rest_state"})


def read_parameters(source, energetics=None) -> tuple[Parameters, tuple[str, ...]]:
    """The one parser of parameter files and results: ``(parameters, defaulted)``, where
    ``defaulted`` are the code names that ``source`` does not give (they keep the
    defaults of :class:`Parameters`). ``source`` and ``energetics`` as in
    :meth:`Parameters.from_result`.

    The rules, so that a typo or a wrong type is an error rather than a silent default:

    * the source is a JSON object (a list, a string, a number is refused);
    * a value is a real number (``true`` and ``"0.025"`` are refused) or null (not given);
    * a *flat* mapping (no section, no result key) holds parameter code names only;
    * in a *result* (one with a section of :data:`SECTIONS` or a key of
      :data:`RESULT_KEYS`) every key of a section is a code name; of its other
      top-level keys the code names are values (an energetics result's ``c1, c2, c3``;
      an object under a code name is the result's own field, such as an energetics
      result's ``sigma``), known result keys are skipped, and a key that looks like a
      misspelt code name is refused; other keys are the result's own and are skipped;
    * a result's ``provenance.parameters`` (the parameters an energetics fit used) is
      the base that its sections and top-level values override.

    Errors raise :class:`~huxley_casadi.errors.UserError` (a ``ValueError``), prefixed
    with the path when the source is a file.
    """
    flat: dict[str, float] = {}
    for src, costs_only in ((source, False), (energetics, True)):
        if src is None:
            continue
        try:
            values = _flat_parameters(src)
        except ValueError as e:
            raise UserError(f"{src}: {e}" if isinstance(src, (str, os.PathLike)) else str(e)) \
                from None
        flat.update({k: v for k, v in values.items() if k in ENERGETIC or not costs_only})
    if not flat:
        label = f"{source}: " if isinstance(source, (str, os.PathLike)) else ""
        raise UserError(f"{label}no parameter values found (docs/model.md §9 code names, "
                        "e.g. f1, F_max, l_ce_opt)")
    try:
        params = Parameters(**flat)
    except ValueError as e:
        label = f"{source}: " if isinstance(source, (str, os.PathLike)) else ""
        raise UserError(f"{label}{e}") from None
    return params, tuple(n for n in Parameters.NAMES if n not in flat)


def result_mapping(source) -> Mapping:
    """A result as a mapping: a mapping itself, an object's ``to_dict()``, or a JSON file
    (a path) that holds an object."""
    if isinstance(source, Mapping):
        d = source
    elif hasattr(source, "to_dict"):
        d = source.to_dict()
    elif isinstance(source, (str, os.PathLike)):
        try:
            with open(source, encoding="utf-8") as f:
                d = json.load(f)
        except FileNotFoundError:
            raise ValueError("cannot read parameters: no such file") from None
        except IsADirectoryError:
            raise ValueError("cannot read parameters: a directory, not a JSON file") from None
        except (OSError, ValueError) as e:
            raise ValueError(f"cannot read parameters: not readable JSON ({e})") from None
    else:
        raise ValueError(f"expected parameters as a mapping or a JSON file, not a "
                         f"{type(source).__name__}")
    if not isinstance(d, Mapping):
        raise ValueError(f"expected a JSON object of parameter names, not a JSON "
                         f"{_json_kind(d)}")
    return d


def _json_kind(v) -> str:
    return {list: "list", str: "string", bool: "boolean", type(None): "null"}.get(
        type(v), "number" if isinstance(v, (int, float)) else type(v).__name__)


def _value(where: str, v) -> float | None:
    """A parameter value: a real number, or None (not given); anything else is refused."""
    if v is None:
        return None
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
        raise ValueError(f"field '{where}' = {v!r} is not a number")
    return float(v)


def _not_a_name(where: str, key) -> ValueError:
    close = _close_name(key)
    hint = (f"did you mean {close}?" if close
            else "docs/model.md §9 code names, e.g. f1, F_max, l_ce_opt")
    return ValueError(f"field '{where}' is not a parameter name ({hint})")


def _close_name(key) -> str | None:
    """The code name that ``key`` looks like a misspelling of (case ignored), or None."""
    lower = {n.lower(): n for n in Parameters.NAMES}
    match = difflib.get_close_matches(str(key).lower(), list(lower), n=1, cutoff=0.7)
    return lower[match[0]] if match else None


def _flat_parameters(source) -> dict[str, float]:
    """The given code names → values of a result, by the rules of :func:`read_parameters`;
    bad input raises ``ValueError`` naming the field."""
    d = result_mapping(source)
    names = set(Parameters.NAMES)
    is_result = any(k in SECTIONS or k in RESULT_KEYS for k in d)
    sections: list[tuple[str, Mapping]] = []
    prov = d.get("provenance") if is_result else None
    if isinstance(prov, Mapping) and isinstance(prov.get("parameters"), Mapping):
        sections.append(("provenance.parameters", prov["parameters"]))
    for s in SECTIONS:
        if s in d:
            if not isinstance(d[s], Mapping):
                raise ValueError(f"field '{s}' must be an object of parameter names → values")
            sections.append((s, d[s]))
    flat: dict[str, float] = {}

    def take(where: str, name: str, v) -> None:
        value = _value(where, v)
        if value is not None:
            flat[name] = value

    for s, sec in sections:
        for k, v in sec.items():
            if k not in names:
                raise _not_a_name(f"{s}.{k}", k)
            take(f"{s}.{k}", k, v)
    for k, v in d.items():
        if k in SECTIONS:
            continue
        if k in names:
            if not (is_result and isinstance(v, Mapping)):
                take(k, k, v)
        elif not is_result or (k not in RESULT_KEYS and _close_name(k)):
            raise _not_a_name(k, k)
    return flat
