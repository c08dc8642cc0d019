"""The free parameters of a fit: their bounds, scaling (:class:`ParameterSpace`) and the
quasi-random starting points drawn in them (:func:`sample_starts`)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..parameters import Parameters

#: Bounds of the dynamic parameters (docs/model.md §8 step 2), about a decade beyond the
#: article's Table 3 envelope on either side for the rates, wide for the time constants
#: (which the 4-ms block stimulus makes meaningful from a few ms up) and κ.
DYNAMIC_BOUNDS: dict[str, tuple[float, float]] = {
    "f1": (30.0, 2e4),          # s⁻¹ (Table 3: 3.4e2 … 1.4e3)
    "g2": (1e2, 2e6),           # s⁻¹ (1.6e3 … 1.4e5)
    "g3": (5.0, 5e4),           # s⁻¹ (1.3e2 … 3.9e3)
    "tau_act": (3e-3, 0.3),     # s (0.022 … 0.090)
    "tau_deact": (5e-3, 0.3),   # s (0.053 … 0.083)
    "kappa": (0.02, 2.0),       # - (0.15 … 0.79)
}
#: Starts are drawn (log-uniformly) from the article's Table 3 envelope widened by a
#: factor 1.5 either side: a start in a far corner of the bounds (f1 = 2e4 s⁻¹ with
#: τ_act = 0.3 s) costs many iterations and often a failed simulation, and tells nothing
#: a start inside the published range does not.
DYNAMIC_START_BOX: dict[str, tuple[float, float]] = {
    "f1": (3.4e2 / 1.5, 1.4e3 * 1.5),
    "g2": (1.6e3 / 1.5, 1.4e5 * 1.5),
    "g3": (1.3e2 / 1.5, 3.9e3 * 1.5),
    "tau_act": (0.022 / 1.5, 0.090 * 1.5),
    "tau_deact": (0.053 / 1.5, 0.083 * 1.5),
    "kappa": (0.15 / 1.5, 0.79 * 1.5),
}



@dataclass(frozen=True)
class ParameterSpace:
    """Free parameters, their scaling and bounds.

    ``z = log θ`` for a "log" parameter (rates, time constants, κ, and the positive static
    parameters: what matters for all of them is the relative change, and IPOPT then sees
    steps of comparable size), ``z = θ / ref`` for a "lin" one. Bounds are in SI.
    """

    names: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    transforms: tuple[str, ...]
    refs: tuple[float, ...] = ()

    def __post_init__(self):
        n = len(self.names)
        refs = self.refs or tuple(math.sqrt(abs(lo * hi)) or 1.0 for lo, hi in zip(self.lower, self.upper))
        object.__setattr__(self, "refs", tuple(float(r) for r in refs))
        if not (len(self.lower) == len(self.upper) == len(self.transforms) == len(self.refs) == n):
            raise ValueError("ParameterSpace: names, bounds, transforms and refs differ in length")
        for name, lo, hi, tr in zip(self.names, self.lower, self.upper, self.transforms):
            if name not in Parameters.NAMES:
                raise ValueError(f"ParameterSpace: unknown parameter {name!r}")
            if tr not in ("log", "lin"):
                raise ValueError(f"ParameterSpace: parameter {name}: transform {tr!r} must be 'log' or 'lin'")
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"ParameterSpace: parameter {name}: bounds [{lo!r}, {hi!r}] are not ordered")
            if tr == "log" and lo <= 0:
                raise ValueError(f"ParameterSpace: parameter {name}: log scaling needs a lower bound > 0")

    @classmethod
    def from_bounds(cls, bounds: Mapping[str, tuple[float, float]], transforms: Mapping[str, str] | None = None):
        names = tuple(bounds)
        tr = tuple((transforms or {}).get(n, "log") for n in names)
        return cls(names, tuple(float(bounds[n][0]) for n in names),
                   tuple(float(bounds[n][1]) for n in names), tr)

    @property
    def size(self) -> int:
        return len(self.names)

    def to_z(self, values: Mapping[str, float]) -> np.ndarray:
        out = []
        for n, tr, ref in zip(self.names, self.transforms, self.refs):
            v = float(values[n])
            out.append(math.log(v) if tr == "log" else v / ref)
        return np.array(out)

    def from_z(self, z) -> dict[str, float]:
        z = np.asarray(z, dtype=float).ravel()
        return {n: (math.exp(zi) if tr == "log" else zi * ref)
                for n, zi, tr, ref in zip(self.names, z, self.transforms, self.refs)}

    def dtheta_dz(self, z) -> np.ndarray:
        """dθ_j/dz_j (the scaling is diagonal)."""
        z = np.asarray(z, dtype=float).ravel()
        return np.array([math.exp(zi) if tr == "log" else ref
                         for zi, tr, ref in zip(z, self.transforms, self.refs)])

    @property
    def z_lower(self) -> np.ndarray:
        return self.to_z(dict(zip(self.names, self.lower)))

    @property
    def z_upper(self) -> np.ndarray:
        return self.to_z(dict(zip(self.names, self.upper)))

    def clip(self, values: Mapping[str, float]) -> dict[str, float]:
        return {n: min(max(float(values[n]), lo), hi) for n, lo, hi in zip(self.names, self.lower, self.upper)}

    def at_bound(self, values: Mapping[str, float], rtol: float = 1e-3) -> list[str]:
        """Names whose value lies within ``rtol`` (in z) of a bound."""
        z = self.to_z(values)
        lo, hi = self.z_lower, self.z_upper
        span = hi - lo
        return [n for n, zi, l, h, s in zip(self.names, z, lo, hi, span)
                if zi - l < rtol * s or h - zi < rtol * s]


def sample_starts(space: ParameterSpace, n: int, seed: int, *, method: str = "sobol",
                  box: Mapping[str, tuple[float, float]] | None = None) -> np.ndarray:
    """``n`` starting points in z (rows), quasi-random in ``box`` (default: the bounds).

    ``method`` "sobol": the first ``n`` points of a scrambled Sobol sequence of 2^m ≥ n
    points (``scipy.stats.qmc.Sobol``, seeded); "lhs": a Latin hypercube (seeded). The
    box is clipped to the bounds and sampled uniformly in z (log-uniformly for "log").
    """
    from scipy.stats import qmc     # (lazily: SciPy is slow to import and only needed here)

    if n < 1:
        raise ValueError(f"number of starts {n!r} must be >= 1")
    d = space.size
    if method == "sobol":
        m = max(0, int(math.ceil(math.log2(n))))
        u = qmc.Sobol(d, scramble=True, seed=seed).random_base2(m)[:n]
    elif method == "lhs":
        u = qmc.LatinHypercube(d, seed=seed).random(n)
    else:
        raise ValueError(f"start method {method!r}: expected 'sobol' or 'lhs'")
    lo, hi = space.z_lower, space.z_upper
    if box is not None:
        blo = space.to_z(space.clip({k: box[k][0] for k in space.names}))
        bhi = space.to_z(space.clip({k: box[k][1] for k in space.names}))
        lo, hi = np.maximum(lo, blo), np.minimum(hi, bhi)
    return lo + u * (hi - lo)


