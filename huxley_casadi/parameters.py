"""The parameter set of the Huxley MTC model (MODEL.md §9 code names, SI units).

A :class:`Parameters` is immutable; :meth:`Parameters.replace` returns a modified copy.
The symbolic model takes every numeric parameter as an input (see
:data:`Parameters.NAMES` for the order of :meth:`Parameters.to_vector`), so a built model
is re-solved with new values without being rebuilt.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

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

#: The six parameters of the dynamic fit (MODEL.md §8 step 2).
DYNAMIC = ("f1", "g2", "g3", "tau_act", "tau_deact", "kappa")
#: The four parameters of the static fit (MODEL.md §8 step 1).
STATIC = ("F_max", "l_ce_opt", "l_see_slack", "eps_pee")
#: The energetic parameters (MODEL.md §7).
ENERGETIC = ("c1", "c2", "c3")


@dataclass(frozen=True)
class Parameters:
    """Every parameter of MODEL.md, under its §9 code name, in SI units.

    Defaults: the fixed values of MODEL.md §9; for the animal-specific ones the values of
    virtual animal 1 (EXPERIMENT.md), so that ``Parameters()`` is a working muscle.
    ``l_pee_slack`` defaults to ``l_ce_opt`` (MODEL.md §9: 1.0 · l_CE,opt) when left None.
    """

    # cross-bridge rates (MODEL.md §5), s⁻¹ for the normalised bond length
    f1: float = 3.4e2
    g1: float = 100.0
    g2: float = 1.6e4
    g3: float = 5.3e2
    # activation (MODEL.md §4)
    tau_act: float = 0.036
    tau_deact: float = 0.079
    kappa: float = 0.26
    n_coop: float = 2.0
    # morphology (MODEL.md §2, §3)
    F_max: float = 24e-3
    l_ce_opt: float = 6.1e-3
    l_see_slack: float = 1.8e-3
    eps_see: float = 0.04
    l_pee_slack: float | None = None
    eps_pee: float = 0.55
    width: float = 0.56
    # sarcomere geometry (MODEL.md §5)
    s_opt: float = 2.6e-6
    h: float = 10e-9
    sigma: float = 0.05
    x_split: float = 0.8
    # stimulation, regularisation, rest state (MODEL.md §1, §6)
    pulse_width: float = 4e-3
    eps_reg: float = 1e-4
    gamma_rest: float = 1e-4
    # energetics (MODEL.md §7): c1, c2 in J kg⁻¹ per unit normalised flux, c3 in W kg⁻¹
    c1: float = 0.0
    c2: float = 0.0
    c3: float = 0.0

    NAMES: ClassVar[tuple[str, ...]] = tuple(_META)

    def __post_init__(self) -> None:
        if self.l_pee_slack is None:
            object.__setattr__(self, "l_pee_slack", self.l_ce_opt)
        for name in self.NAMES:
            value = getattr(self, name)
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
        """All numeric values in the order of :data:`NAMES` (the model's ``p`` input)."""
        return np.array([getattr(self, n) for n in self.NAMES], dtype=float)

    @classmethod
    def from_vector(cls, values) -> "Parameters":
        values = np.asarray(values, dtype=float).ravel()
        if values.size != len(cls.NAMES):
            raise ValueError(f"expected {len(cls.NAMES)} parameter values, got {values.size}")
        return cls(**dict(zip(cls.NAMES, values)))

    def to_dict(self) -> dict[str, float]:
        return {n: getattr(self, n) for n in self.NAMES}

    @classmethod
    def from_dict(cls, d: dict) -> "Parameters":
        unknown = set(d) - set(cls.NAMES)
        if unknown:
            raise ValueError(f"unknown parameter(s): {', '.join(sorted(unknown))}")
        return cls(**d)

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
        """Virtual animal ``k`` (1…9) of EXPERIMENT.md: static table, Table 3, energetics."""
        from .parameter_sets import lemaire2025

        return cls(**lemaire2025.virtual_animal(k))

