"""Choosing k trials from the candidates: greedy and exchange selection on the summed
Fisher information (``M = M_existing + Σ_chosen M_i``, docs/design.md).

* :func:`greedy` adds, k times, the candidate that lowers the criterion most;
* :func:`exchange` starts from the greedy set and swaps one chosen trial for one not
  chosen while that lowers the criterion (Fedorov's exchange), so it is never worse than
  greedy; it stops when no swap helps or after ``max_sweeps`` passes.

Both are deterministic (ties go to the first candidate). A trial is chosen at most once
unless ``repeats`` (recording the same condition twice is then allowed).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .information import standard_errors

METHODS = ("greedy", "exchange")


@dataclass
class Selection:
    """The chosen candidates (indices, in the order greedy took them or exchange kept
    them), the criterion after each addition (``path``), the final information and loss."""

    chosen: list[int]
    path: list[float]
    fim: np.ndarray
    loss: float
    method: str
    swaps: int = 0

    def standard_errors(self) -> np.ndarray:
        return standard_errors(self.fim)


def total_information(M0: np.ndarray, Ms: Sequence[np.ndarray], chosen: Sequence[int]) -> np.ndarray:
    """``M0 + Σ_{i in chosen} Ms[i]`` (information of independent trials adds)."""
    M = np.array(M0, dtype=float, copy=True)
    for i in chosen:
        M = M + Ms[i]
    return M


def greedy(M0: np.ndarray, Ms: Sequence[np.ndarray], k: int, loss: Callable[[np.ndarray], float],
           *, repeats: bool = False) -> Selection:
    """Add, ``k`` times, the candidate whose information lowers ``loss`` most."""
    if not 1 <= k <= (10 ** 9 if repeats else len(Ms)):
        raise ValueError(f"k = {k}: need 1 ≤ k ≤ {len(Ms)} candidates")
    chosen: list[int] = []
    path: list[float] = []
    M = np.array(M0, dtype=float, copy=True)
    for _ in range(k):
        best, best_loss = None, np.inf
        for i, Mi in enumerate(Ms):
            if not repeats and i in chosen:
                continue
            v = loss(M + Mi)
            if v < best_loss:
                best, best_loss = i, v
        if best is None:            # every remaining candidate is singular
            best = next(i for i in range(len(Ms)) if repeats or i not in chosen)
            best_loss = loss(M + Ms[best])
        chosen.append(best)
        M = M + Ms[best]
        path.append(best_loss)
    return Selection(chosen, path, M, float(path[-1]), "greedy")


def exchange(M0: np.ndarray, Ms: Sequence[np.ndarray], k: int, loss: Callable[[np.ndarray], float],
             *, repeats: bool = False, start: Sequence[int] | None = None,
             max_sweeps: int = 20) -> Selection:
    """Fedorov exchange from ``start`` (default: the greedy choice): swap a chosen trial for
    a candidate while the loss drops by more than 1e-12 relative."""
    g = greedy(M0, Ms, k, loss, repeats=repeats) if start is None else None
    chosen = list(g.chosen if g is not None else start)
    M = total_information(M0, Ms, chosen)
    cur = loss(M)
    swaps = 0
    for _ in range(max_sweeps):
        improved = False
        for pos in range(len(chosen)):
            base = M - Ms[chosen[pos]]
            best, best_loss = None, cur
            for i, Mi in enumerate(Ms):
                if i == chosen[pos] or (not repeats and i in chosen):
                    continue
                v = loss(base + Mi)
                if v < best_loss - 1e-12 * max(1.0, abs(best_loss)):
                    best, best_loss = i, v
            if best is not None:
                chosen[pos] = best
                M = base + Ms[best]
                cur = best_loss
                swaps += 1
                improved = True
        if not improved:
            break
    # report the additions in the order of their worth (greedy order over the final set)
    order = greedy(M0, [Ms[i] for i in chosen], len(chosen), loss)
    chosen = [chosen[i] for i in order.chosen]
    return Selection(chosen, order.path, M, float(cur), "exchange", swaps)


def select(M0: np.ndarray, Ms: Sequence[np.ndarray], k: int, loss: Callable[[np.ndarray], float],
           method: str = "exchange", **kw) -> Selection:
    """:func:`greedy` or :func:`exchange` by name."""
    if method == "greedy":
        return greedy(M0, Ms, k, loss, **{n: v for n, v in kw.items() if n == "repeats"})
    if method == "exchange":
        return exchange(M0, Ms, k, loss, **kw)
    raise ValueError(f"selection method {method!r}: expected one of {', '.join(METHODS)}")
