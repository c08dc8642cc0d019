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
import json
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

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
        (``energetics_K.json``: ``c1, c2, c3``) or a flat mapping of code names, given as a
        mapping, a path, or an object with ``to_dict()``. ``energetics`` (same kinds)
        adds the costs of an energetics result to an identification's. Code names that
        none of them give take the defaults; bad values raise ``ValueError``."""
        flat = _flat_parameters(result)
        if energetics is not None:
            flat.update({k: v for k, v in _flat_parameters(energetics).items() if k in ENERGETIC})
        if not flat:
            raise ValueError("no parameter code names found")
        return cls(**flat)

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



def _as_mapping(source) -> dict:
    """A result as a mapping: a mapping itself, an object's ``to_dict()``, or a JSON file."""
    if isinstance(source, dict):
        return source
    if hasattr(source, "to_dict"):
        return source.to_dict()
    try:
        with open(source) as f:
            d = json.load(f)
    except (OSError, ValueError) as e:
        raise ValueError(f"{source}: cannot read parameters: {e}") from None
    if not isinstance(d, dict):
        raise ValueError(f"{source}: not a JSON object of parameters")
    return d


def _flat_parameters(source) -> dict:
    """The known code names → values of a result (see :meth:`Parameters.from_result`):
    its sections ``static``, ``dynamic``, ``energetics``, ``parameters`` in this order,
    then its top-level code names (an energetics result's fitted costs)."""
    d = _as_mapping(source)
    names = set(Parameters.NAMES)
    flat = {}
    for sec in (d.get(k) for k in ("static", "dynamic", "energetics", "parameters")):
        if isinstance(sec, dict):
            flat.update({k: v for k, v in sec.items() if k in names and v is not None})
    flat.update({k: v for k, v in d.items() if k in names and v is not None})
    return flat
