"""The collocation steps of a simulation, built and compiled once per grid and layout, and
their trajectories: ``mapaccum``-ed steps evaluated in place on numpy arrays, in chunks.

Every function here is cached (``lru_cache``): simulators of the same grid share their
steppers, compiled steps and trajectory buffers.
"""
from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from ..collocation import RadauStepper
from ..collocation_loop import LoopStepper
from ..grid import BondGrid
from ..jit import compiled
from ..model import HuxleyModel

#: the fast stepper's fixed Newton and chord iterations per step (docs/numerics.md): the
#: few steps still above NEWTON_TOL after two Newton iterations (74 of the benchmark
#: trial's 2000) take the refinement branch, which costs less than a chord iteration on
#: every step (measured with the steps in loops: plain runs 20–30 % faster, sensitivities
#: as fast). Plain and sensitivity steps iterate alike, so their forces agree to rounding
NEWTON_ITERATIONS, CHORD_ITERATIONS = 2, 0
#: the layouts of the fast (unrolled-Newton) steps, plain and with sensitivities: "loop"
#: (the per-point work in loops, ``collocation_loop.LoopStepper``: code that does not grow
#: with the window) or "unrolled" (``RadauStepper``'s straight-line SX). Measured by
#: ``scripts/benchmark_loop_step.py`` and ``scripts/benchmark_simulation.py``
#: (docs/numerics.md). A :class:`~huxley_casadi.simulation.Simulator` takes its layout as
#: the argument ``layout``, by default :data:`DEFAULT_STEP_LAYOUT`.
STEP_LAYOUTS = ("loop", "unrolled")
DEFAULT_STEP_LAYOUT = "loop"
#: steps per evaluation of a compiled trajectory. Its buffers hold the state (with the
#: sensitivities) after every step, so a whole trial in one ``mapaccum`` keeps gigabytes
#: per process (the joint fit: tens of trials × two sensitivity groups × two grids, each
#: buffer 10⁵ steps × a state of several hundred numbers). In chunks they are bounded and
#: shared by every trial of a stepper; the arithmetic is the same step after step.
CHUNK_STEPS = 1024


@lru_cache(maxsize=16)
def _stepper(n_points: int, dxi: float, x_lo: float, max_shift: int, newton: str,
             outputs: str = "all", iterations: int = NEWTON_ITERATIONS,
             chord: int = CHORD_ITERATIONS, samples: int = 1,
             layout: str = DEFAULT_STEP_LAYOUT) -> RadauStepper:
    """The stepper of a window of ``n_points`` points from ``x_lo`` (the robust
    ``newton="rootfinder"`` variant is always laid out unrolled)."""
    model = HuxleyModel(BondGrid(dxi=dxi, x_lo=x_lo, x_hi=x_lo + (n_points - 1) * dxi))
    loop = layout == "loop" and newton == "unrolled"
    return (LoopStepper if loop else RadauStepper)(
        model, max_shift=max_shift, newton=newton, outputs=outputs, iterations=iterations,
        chord=chord, samples=samples)


@lru_cache(maxsize=32)
def _compiled_step(stepper: RadauStepper, jit: bool) -> ca.Function:
    return compiled(stepper.step) if jit and stepper.newton == "unrolled" else stepper.step


@lru_cache(maxsize=32)
def _sens_step(stepper: RadauStepper, theta: tuple) -> ca.Function:
    return stepper.sensitivity_step(theta)


@lru_cache(maxsize=32)
def _compiled_sens_step(stepper: RadauStepper, theta: tuple, jit: bool) -> ca.Function:
    f = _sens_step(stepper, theta)
    return compiled(f) if jit else f


class _Buffered:
    """A CasADi Function evaluated in place on numpy arrays (``Function.buffer``).

    Converting a long trajectory's outputs from DM to numpy the usual way costs more than
    simulating it (16 ms of 70 ms for 1 s of trial, measured); binding numpy memory
    costs nothing. Inputs and outputs are dense; ``outputs`` selects which are returned
    (copies, so that a later call does not overwrite them).
    """

    def __init__(self, fun: ca.Function):
        self.fun = fun
        self._buf, self._eval = fun.buffer()
        # CasADi memory is column-major: a C-ordered array of the transposed shape
        self._out = [np.zeros((fun.size2_out(i), fun.size1_out(i))) for i in range(fun.n_out())]
        for i, o in enumerate(self._out):
            if not fun.sparsity_out(i).is_dense():
                raise ValueError(f"{fun.name()}: output {i} is sparse")
            self._buf.set_res(i, memoryview(o))

    def __call__(self, *args, outputs=None) -> list[np.ndarray]:
        keep = []
        for i, a in enumerate(args):
            a = np.asarray(a, dtype=float)
            n1, n2 = self.fun.size1_in(i), self.fun.size2_in(i)
            if a.ndim == 2 and a.shape == (n1, n2):
                a = a.T
            elif a.size == n1 and n2 > 1:          # the same column for every map index
                a = np.broadcast_to(a.ravel(), (n2, n1))
            elif a.size != n1 * n2:
                raise ValueError(f"{self.fun.name()}: input {i} has shape {a.shape}, "
                                 f"expected ({n1}, {n2})")
            a = np.ascontiguousarray(a).reshape(n2, n1)
            keep.append(a)                      # alive until the evaluation is done
            self._buf.set_arg(i, memoryview(a))
        self._eval()
        if self._buf.ret():
            raise RuntimeError(f"{self.fun.name()}: evaluation failed (status {self._buf.ret()})")
        idx = range(len(self._out)) if outputs is None else outputs
        return [self._out[i].T.copy() for i in idx]

    def view(self, i: int) -> np.ndarray:
        """Output ``i`` of the last call, without a copy (overwritten by the next call)."""
        return self._out[i].T


@lru_cache(maxsize=128)
def _trajectory(stepper: RadauStepper, n_steps: int, jit: bool = True) -> _Buffered:
    return _Buffered(_compiled_step(stepper, jit).mapaccum("radau_traj", n_steps, [0], [0]))


@lru_cache(maxsize=64)
def _sens_trajectory(stepper: RadauStepper, theta: tuple, n_steps: int, jit: bool = True):
    return _Buffered(_compiled_sens_step(stepper, theta, jit).mapaccum("radau_sens", n_steps,
                                                                       [0], [0]))


def _run_chunked(chunk_fun, X0: np.ndarray, U: np.ndarray, p: np.ndarray,
                 row: int) -> tuple[np.ndarray, np.ndarray]:
    """Integrate over the columns of ``U`` in chunks of :data:`CHUNK_STEPS` steps.

    ``chunk_fun(n)`` is the buffered ``mapaccum`` of ``n`` steps, (X0, U, p) → (X, Y).
    Returns the step outputs ``Y`` (n_out × n_steps) and row ``row`` of the state after
    every step (l̃_CE, for the step-size control)."""
    n = U.shape[1]
    Ys, rows = [], []
    X = np.asarray(X0, dtype=float)
    for a in range(0, n, CHUNK_STEPS):
        b = min(a + CHUNK_STEPS, n)
        traj = chunk_fun(b - a)
        Y, = traj(X, U[:, a:b], p, outputs=[1])
        Xs = traj.view(0)
        rows.append(Xs[row].copy())
        X = Xs[:, -1].copy()
        Ys.append(Y)
    return np.hstack(Ys), np.concatenate(rows)
