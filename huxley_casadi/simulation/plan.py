"""The steps of a sensitivity pass over several samples (Simulator option
``samples_per_step``; docs/numerics.md, "Steps over several samples"): which sampling
intervals each step spans, the steps' inputs, where a step must end, the check against
one step per sample, and the force and sensitivities on the samples from the steps'
outputs. The steppers themselves are ``collocation`` / ``collocation_loop``'s.
"""
from __future__ import annotations

import numpy as np

from ..model import HuxleyModel
from ..parameters import Parameters
from ..trial import Trial

#: a collocation step may move the material points at most this far [h]; farther and the
#: step is subdivided (the rates vary on the scale σ = 0.05; an unloaded CE behind a slack
#: SEE shortens at ~50 l_CE,opt/s, i.e. ~3 h per 0.5-ms sample)
MAX_DRIFT = 0.2
#: a step over several samples is kept only where its force (at its end and inside) is
#: within this (× F_max) of the one-step-per-sample run with the same parameters; else it
#: is split (checked after every such run; docs/numerics.md)
MERGE_FORCE_TOL = 2e-4


def group_intervals(joinable: np.ndarray, k: int, drift: np.ndarray, max_drift: float,
                    ratio: np.ndarray | None = None, safety: float = np.inf) -> np.ndarray:
    """Consecutive intervals grouped into steps of up to ``k`` intervals, from the left: an
    interval joins the step before it where the base point between them is ``joinable``,
    the material points move at most ``max_drift`` [h] over the step (``drift``: per
    interval) and, with ``ratio`` (an interval's error estimate over its tolerance), the
    step's estimate predicted from them stays below ``safety``: m³ × the largest ratio
    for m intervals (the estimate is O(dt³)). Returns, per base point, whether it lies
    inside a step (the base points are those of the intervals, ``drift.size`` + 1).

    Both multi-sample mechanisms group with it: the sensitivity passes' plan by drift
    alone (checked against one step per sample afterwards), the controlled runs' growth by
    the error estimate too (checked by the estimate of the grown steps)."""
    B = drift.size
    joined = np.zeros(B + 1, dtype=bool)
    r = np.zeros(B) if ratio is None else ratio
    count, acc, worst = 1, drift[0], r[0]
    for b in range(1, B):
        w = max(worst, r[b])
        if (joinable[b] and count < k and acc + drift[b] <= max_drift
                and (count + 1) ** 3 * w <= safety):
            joined[b] = True
            count, acc, worst = count + 1, acc + drift[b], w
        else:
            count, acc, worst = 1, drift[b], r[b]
    return joined


def step_cubic(spline, t0: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """l_MTC on steps [t0, t0 + dt] as the cubic through the spline at τ = 0, 1/3, 2/3, 1:
    its coefficients in powers of t − t0 (rows a0 … a3 of the step inputs). It stands in
    for the spline piece at the step's start on a step over several spline pieces: exact
    at the collocation points (τ = 1/3, 1), which is all the stage equations use; within
    one spline piece it is that piece."""
    tau = np.array([0.0, 1 / 3, 2 / 3, 1.0])
    L = spline(t0[:, None] + tau[None, :] * dt[:, None])
    V = np.vander(tau, 4, increasing=True)                   # in τ
    coef = np.linalg.solve(V, L.T)                           # 4 × n_steps, powers of τ
    return coef / dt[None, :] ** np.arange(4)[:, None]       # powers of t − t0


def force_rows(output_names, samples: int) -> np.ndarray:
    """Rows of a multi-sample step's output with the force at its end, then inside."""
    return np.array([output_names.index("force")]
                    + [output_names.index(f"force{j}") for j in range(1, samples)])


class MergePlan:
    """The grouping of a trial's base intervals (sampling intervals cut at stimulus
    edges) into steps of up to ``samples`` intervals.

    State: ``steps`` (the current steps: their inputs ``U``, and for every base point
    ``step_of`` / ``slot``, the step and output row of its force; ``n_steps``; ``inner``,
    the base points inside each step), ``cuts`` (base points where a step has had to end),
    and from the last one-step-per-sample run ``drift`` (of the material points over
    every base interval [h]) and ``reference`` (its parameter vector and force at every
    base point; None once checked against)."""

    def __init__(self, trial: Trial, pulse_width: float, base_grid: np.ndarray,
                 base_index: np.ndarray, samples: int):
        self.trial, self.pulse_width = trial, pulse_width
        self.base_grid, self.base_index = base_grid, base_index
        self.samples = samples
        self.steps: dict | None = None
        self.cuts: np.ndarray | None = None
        self.drift: np.ndarray | None = None
        self.reference: tuple | None = None

    def record(self, Y: np.ndarray, substeps: np.ndarray, params: Parameters,
               p: np.ndarray) -> None:
        """Take from a one-step-per-sample run (outputs ``Y`` on its grid, the base
        intervals cut in ``substeps``) what the steps are grouped by (the drift over every
        base interval) and checked against (the force at every base point)."""
        starts = np.concatenate([[0], np.cumsum(substeps)])
        z = Y[HuxleyModel.OUTPUTS.index("l_ce")] / params.l_ce_opt
        self.drift = np.add.reduceat(np.abs(np.diff(z)), starts[:-1]) * params.s_opt / (2 * params.h)
        self.reference = (p.copy(), Y[HuxleyModel.OUTPUTS.index("force"), starts])

    def build(self, substeps: np.ndarray) -> None:
        """Group the base intervals into steps of up to ``samples`` intervals.

        A step may span several intervals only where each of them is integrated in one
        step (no substeps), no stimulus edge lies between them, and the material points
        moved at most :data:`MAX_DRIFT` over all of them in the last one-step-per-sample
        run (``drift``). A point where a step once had to end stays an end (the
        discretisation only refines, as the substeps do)."""
        k = self.samples
        g, B = self.base_grid, self.base_grid.size - 1
        drift = self.drift
        Ub = self.trial.interval_inputs(g, self.pulse_width)
        is_sample = np.zeros(B + 1, dtype=bool)
        is_sample[self.base_index] = True
        joinable = np.zeros(B + 1, dtype=bool)      # may base point b lie inside a step?
        joinable[1:B] = (is_sample[1:B] & (Ub[0, 1:] == Ub[0, :-1]) & (Ub[1, 1:] == Ub[1, :-1])
                         & (substeps[1:] == 1) & (substeps[:-1] == 1))
        # the first step alone: the rate of l̃_CE it ends with is exact (the state's initial
        # rate is 0), and the steps' interpolants use it
        joinable[1] = False
        if self.cuts is not None:
            joinable &= ~self.cuts
        cuts = ~group_intervals(joinable, k, drift, MAX_DRIFT)
        cuts[B] = False
        self.cuts = cuts if self.cuts is None else (self.cuts | cuts)
        starts = np.flatnonzero(self.cuts[:B])
        ends = np.append(starts[1:], B)
        # the steps: a group of base intervals, or the substeps of one refined interval
        points, inner = [g[0]], []        # inner: base points inside each step
        end_base = []                     # base point at each step's end (−1: a substep's)
        for a, b in zip(starts, ends):
            m = int(substeps[a]) if b == a + 1 else 1
            points.extend(np.linspace(g[a], g[b], m + 1)[1:])
            inner.extend([[]] * (m - 1) + [list(range(a + 1, b))])
            end_base.extend([-1] * (m - 1) + [b])
        grid = np.array(points)
        self.steps = dict(U=self._inputs(grid, inner), n_steps=grid.size - 1, inner=inner,
                          **self._slots(end_base, inner))

    def _inputs(self, grid: np.ndarray, inner: list) -> np.ndarray:
        """The steps' inputs: (stim, xb, dt, a0…a3), then the inner samples' τ and l_MTC,
        then dl_MTC/dt at the step's end (``collocation.inner_sample_names``)."""
        g, k = self.base_grid, self.samples
        t0s, t1s = grid[:-1], grid[1:]
        spl = self.trial.length_spline
        U = self.trial.interval_inputs(grid, self.pulse_width)      # (stim, xb, t_k, a0…a3)
        dt = U[2] = np.diff(grid)
        U[3:7] = step_cubic(spl, t0s, dt)
        s = k - 1
        taus = np.ones((s, dt.size))
        lms = np.tile(spl(t1s), (s, 1))
        l_base = spl(g)
        for j, pts in enumerate(inner):
            for i, b in enumerate(pts):
                taus[i, j] = (g[b] - t0s[j]) / dt[j]
                lms[i, j] = l_base[b]
        return np.vstack([U, taus, lms, spl(t1s, 1)])

    def _slots(self, end_base: list, inner: list) -> dict:
        """For each base point: the step whose output has its force, and the row."""
        B = self.base_grid.size - 1
        slot = np.full(B + 1, -1)
        step_of = np.full(B + 1, -1)
        for j, b in enumerate(end_base):
            if b >= 0:
                step_of[b], slot[b] = j, 0
            for i, bi in enumerate(inner[j]):
                step_of[bi], slot[bi] = j, i + 1
        return dict(step_of=step_of, slot=slot)

    def split(self, bad: np.ndarray) -> bool:
        """Make the samples inside the multi-sample steps flagged ``bad`` step ends for
        good; False when no flagged step spans several samples."""
        pts = [b for j in np.flatnonzero(bad) for b in self.steps["inner"][j]]
        if not pts:
            return False
        self.cuts[pts] = True
        return True

    def off_reference(self, Y: np.ndarray, rows: np.ndarray, params: Parameters,
                      p: np.ndarray) -> np.ndarray:
        """The steps whose force (output rows ``rows``: :func:`force_rows`) is farther than
        :data:`MERGE_FORCE_TOL` from the one-step-per-sample run just made with the same
        parameters, and the few steps before each (none flagged when there is no such
        run)."""
        ref = self.reference
        bad = np.zeros(self.steps["n_steps"], dtype=bool)
        if ref is None or not np.array_equal(ref[0], p):
            return bad
        step_of, slot = self.steps["step_of"], self.steps["slot"]
        b = np.flatnonzero(step_of >= 0)
        F = Y[rows[slot[b]], step_of[b]]
        off = np.abs(F - ref[1][b]) > MERGE_FORCE_TOL * params.F_max
        # a step off may be so through the steps before it (the state it starts from)
        for j in np.unique(step_of[b[off]]):
            bad[max(0, j - 2 * self.samples): j + 1] = True
        return bad

    def outputs(self, Y: np.ndarray, n_onames: int, rows: np.ndarray, force0: float,
                dforce0: np.ndarray):
        """Force and d force/dθ on the samples from the outputs ``Y`` of the steps (force
        rows ``rows``: ``force``, then ``force1`` …; after the ``n_onames`` outputs, the
        sensitivity rows: one block of nθ per force, the step's end first); ``force0``
        and ``dforce0`` (nθ) at the trial's start."""
        nth = dforce0.size
        step_of, slot = self.steps["step_of"], self.steps["slot"]
        idx = self.base_index
        force = np.empty(idx.size)
        dforce = np.empty((idx.size, nth))
        at0 = idx == 0
        force[at0] = force0
        dforce[at0] = dforce0
        j, sl = step_of[idx[~at0]], slot[idx[~at0]]
        force[~at0] = Y[rows[sl], j]
        blocks = n_onames + sl[:, None] * nth + np.arange(nth)[None, :]
        dforce[~at0] = Y[blocks, j[:, None]]
        return force, dforce
