"""Design criteria on the Fisher information ``M`` of the log-parameters: each is a loss,
smaller is better, of the covariance ``M⁻¹`` a design would give.

* ``D`` — D-optimal: ``−log det M`` (the volume of the confidence ellipsoid);
* ``A`` — A-optimal: ``trace M⁻¹`` (the sum of the variances of the log-parameters);
* ``target:NAME`` — the variance ``(M⁻¹)_ii`` of one log-parameter (e.g. ``target:g2``);
* ``weakest`` — the variance ``vᵀ M⁻¹ v`` of the combination ``v`` that the existing data
  determine worst (the eigenvector of the smallest eigenvalue of the existing FIM,
  docs/identification.md §3).

A singular ``M`` has loss +inf.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import UserError

KINDS = ("D", "A", "target", "weakest")


@dataclass(frozen=True)
class Criterion:
    """A parsed criterion: ``kind`` (of :data:`KINDS`), the parameter of a target, and the
    direction ``v`` (unit vector over the names) of a target or of the weakest one."""

    spec: str
    kind: str
    names: tuple[str, ...]
    direction: np.ndarray | None = None

    @classmethod
    def parse(cls, spec: str, names: Sequence[str], existing: np.ndarray | None = None
              ) -> "Criterion":
        """``"D"``, ``"A"``, ``"target:NAME"`` or ``"weakest"`` (which needs the existing FIM);
        anything else is a one-line :class:`UserError`."""
        names = tuple(names)
        s = str(spec).strip()
        if s in ("D", "A"):
            return cls(s, s, names)
        if s.startswith("target:"):
            n = s.split(":", 1)[1].strip()
            if n not in names:
                raise UserError(f"criterion {spec!r}: {n!r} is not one of the design's "
                                f"parameters ({', '.join(names)})")
            v = np.zeros(len(names))
            v[names.index(n)] = 1.0
            return cls(s, "target", names, v)
        if s == "weakest":
            if existing is None:
                raise UserError("criterion 'weakest' needs the existing Fisher information")
            lam, V = np.linalg.eigh(np.asarray(existing, dtype=float))
            v = V[:, 0] * np.sign(V[np.argmax(np.abs(V[:, 0])), 0])
            return cls(s, "weakest", names, v)
        raise UserError(f"criterion {spec!r}: expected D, A, target:NAME (e.g. target:g2) "
                        "or weakest")

    def loss(self, M: np.ndarray) -> float:
        """The criterion's value at the information ``M`` (smaller is better)."""
        return loss(M, self.kind, self.direction)

    def describe(self) -> str:
        if self.kind == "D":
            return "D-optimal (−log det of the Fisher information)"
        if self.kind == "A":
            return "A-optimal (sum of the variances of the log-parameters)"
        terms = " ".join(f"{c:+.2f}·log {n}" for c, n in zip(self.direction, self.names)
                         if abs(c) >= 0.15)
        what = "variance of" if self.kind == "target" else "variance of the weakest direction"
        return f"{what} {terms}"


def loss(M: np.ndarray, kind: str, direction: np.ndarray | None = None) -> float:
    """``−log det M`` (D), ``trace M⁻¹`` (A) or ``vᵀ M⁻¹ v`` (target, weakest)."""
    M = np.asarray(M, dtype=float)
    if kind == "D":
        sign, logdet = np.linalg.slogdet(M)
        return float(-logdet) if sign > 0 else np.inf
    try:
        L = np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        return np.inf
    if kind == "A":
        Linv = np.linalg.solve(L, np.eye(M.shape[0]))
        return float(np.sum(Linv * Linv))
    if kind in ("target", "weakest"):
        y = np.linalg.solve(L, np.asarray(direction, dtype=float))
        return float(y @ y)
    raise ValueError(f"criterion kind {kind!r}: expected one of {', '.join(KINDS)}")
