"""The outputs at the samples inside a step that spans several sample intervals (a grown
step of a controlled run: :mod:`.control`; docs/numerics.md, "Time step"): interpolated
from the outputs at the step ends around them, and the cumulative integrals from the
step's own integrals and the rates at its ends.

Only steps whose end-point error estimate allows them to grow are grown, so the solution
is smooth on their scale and a polynomial through the step ends resolves it. Stimulus
edges end steps; the interpolants never reach across one (γ's derivative jumps there).
"""
from __future__ import annotations

import numpy as np

#: nodes of the interpolant of the ordinary outputs at a sample inside a step: the two
#: ends of its step and the nearest step ends beyond them (cubic)
NODES = 4


def segments(U: np.ndarray) -> np.ndarray:
    """Per step, the index of its stretch of constant stimulus: it changes where the
    stimulus or the blebbistatin flag of consecutive steps (rows 0, 1 of ``U``) differ."""
    change = np.any(U[:2, 1:] != U[:2, :-1], axis=0)
    return np.concatenate([[0], np.cumsum(change)])


def stencils(step: np.ndarray, seg: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
    """The first node and the number of nodes (≤ ``order``) of the interpolant of a sample
    inside step ``step`` (nodes: the step ends, node k the start of step k): consecutive
    nodes of the step's own stretch ``seg``, centred on the step where the stretch allows."""
    first_step = np.searchsorted(seg, seg, side="left")      # first step of each stretch
    last_step = np.searchsorted(seg, seg, side="right") - 1
    lo, hi = first_step[step], last_step[step] + 1           # the stretch's nodes: lo … hi
    count = np.minimum(order, hi - lo + 1)
    start = np.clip(step - (order - 2) // 2, lo, hi - count + 1)
    return start, count


def lagrange(t_nodes: np.ndarray, Y_nodes: np.ndarray, t: np.ndarray, start: np.ndarray,
             count: np.ndarray) -> np.ndarray:
    """Rows of ``Y_nodes`` (columns at ``t_nodes``) at the times ``t`` by the Lagrange
    polynomial through nodes ``start`` … ``start + count − 1`` of each time."""
    out = np.zeros((Y_nodes.shape[0], t.size))
    for c in np.unique(count):
        sel = np.flatnonzero(count == c)
        idx = start[sel, None] + np.arange(c)[None, :]               # (m, c)
        tn = t_nodes[idx]
        w = np.ones((sel.size, c))
        for i in range(c):
            for j in range(c):
                if i != j:
                    w[:, i] *= (t[sel] - tn[:, j]) / (tn[:, i] - tn[:, j])
        out[:, sel] = np.einsum("rmc,mc->rm", Y_nodes[:, idx], w)
    return out


def hermite(t0, t1, y0, y1, d0, d1, t):
    """The cubic Hermite interpolant on [t0, t1] of values y0, y1 and slopes d0, d1, at t
    (arrays broadcast)."""
    h = t1 - t0
    s = (t - t0) / h
    s2, s3 = s * s, s * s * s
    return ((2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * h * d0
            + (3 * s2 - 2 * s3) * y1 + (s3 - s2) * h * d1)


def inner_outputs(t_nodes: np.ndarray, Y_nodes: np.ndarray, t: np.ndarray, step: np.ndarray,
                  seg: np.ndarray) -> np.ndarray:
    """The outputs (rows of ``Y_nodes``, one column per step end, the trial's start first)
    at the times ``t`` inside steps ``step``: the cubic (:data:`NODES`) of each stretch
    ``seg``."""
    start, count = stencils(step, seg, NODES)
    return lagrange(t_nodes, Y_nodes, t, start, count)


def lower_order(t_nodes: np.ndarray, Y_nodes: np.ndarray, t: np.ndarray, step: np.ndarray,
                seg: np.ndarray) -> np.ndarray:
    """:func:`inner_outputs` by the quadratic through three of the same nodes: the cubic's
    distance from it is the interpolation's error indicator (NaN where the stretch has
    fewer than three nodes, so that no indicator passes there)."""
    start, count = stencils(step, seg, NODES - 1)
    Y = lagrange(t_nodes, Y_nodes, t, start, count)
    Y[:, count < NODES - 1] = np.nan
    return Y


def inner_cumulative(t_nodes: np.ndarray, C_nodes: np.ndarray, D_nodes: np.ndarray,
                     t: np.ndarray, step: np.ndarray) -> np.ndarray:
    """Cumulative integrals (rows of ``C_nodes`` at the step ends) at the times ``t``
    inside steps ``step``: the cubic Hermite interpolant on each step of the integrals at
    its ends and of their integrands there (rows of ``D_nodes``), so that a step's share
    between its ends is still the step's own integral."""
    a, b = step, step + 1
    return hermite(t_nodes[a], t_nodes[b], C_nodes[:, a], C_nodes[:, b], D_nodes[:, a],
                   D_nodes[:, b], t)
