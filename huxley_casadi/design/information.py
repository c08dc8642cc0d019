"""The Fisher information of a trial about the log-parameters, from exact sensitivities.

For a trial of samples ``F_k`` with iid Gaussian force noise of SD σ (docs/experiment.md's
measurement model; σ is the animal's, estimated from its fit's residuals), the Fisher
information about ``z = log θ`` is

    M = Sᵀ S / σ²,    S_kj = ∂F_k/∂z_j = θ_j ∂F_k/∂θ_j

with ``∂F/∂θ`` from the simulator's forward sensitivities (docs/identification.md §2: exact
for the discretised model) at the identified parameters. Information of independent
trials adds: the FIM of a set is the sum of its trials' (and of the existing data's,
:func:`existing_information`), so each candidate is simulated once and a design is linear
algebra on the matrices.

``l_pee_slack`` is tied to ``l_ce_opt`` (docs/model.md §9), as in the identification: its
sensitivity enters the ``l_ce_opt`` column.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import UserError
from ..grid import DEFAULT_DXI
from ..parameters import DYNAMIC, STATIC, Parameters
from ..processes import run_in_processes
from ..simulation import SimulationError, Simulator
from ..trial import Trial

#: the log-parameters of the joint identification (its FIM's order)
NAMES = DYNAMIC + STATIC
#: the sensitivity passes (the compiled steps of the identification's two groups)
PASSES = (DYNAMIC, STATIC + ("l_pee_slack",))
#: parameters that follow another: name → the parameter it follows
TIES = {"l_pee_slack": "l_ce_opt"}


@dataclass
class TrialInformation:
    """One trial's information: ``fim`` (p × p, about ``names``), the model force [N] and
    its sensitivities ``S = ∂F/∂z`` [N] on the samples, and the wall and CPU times [s]
    (on a shared machine the CPU time is the one that says what the work costs)."""

    name: str
    names: tuple[str, ...]
    fim: np.ndarray
    force: np.ndarray
    S: np.ndarray
    sigma: float
    wall_time: float
    cpu_time: float = 0.0
    status: str = "ok"


def log_sensitivities(trial: Trial, params: Parameters, names: Sequence[str] = NAMES, *,
                      dxi: float = DEFAULT_DXI, sim: Simulator | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Model force [N] and ``S = ∂F/∂log θ`` (n_samples × len(names)) of ``trial``.

    One sensitivity pass per group of :data:`PASSES` that holds a wanted name; a tied
    parameter's column is added to the one it follows (``∂F/∂log l_CE,opt`` includes
    ``l_PEE,0 = ratio · l_CE,opt``)."""
    names = tuple(names)
    sim = sim or Simulator(trial, pulse_width=params.pulse_width, dxi=dxi)
    cols: dict[str, np.ndarray] = {}
    F = None
    for group in PASSES:
        want = [n for n in group if n in names or TIES.get(n) in names]
        if not want:
            continue
        F, dF = sim.sensitivities(params, group)
        for j, n in enumerate(group):
            cols[n] = dF[:, j] * getattr(params, n)
    S = np.column_stack([cols[n] + sum(cols[t] for t, src in TIES.items()
                                       if src == n and t in cols) for n in names])
    return F, S


def trial_information(trial: Trial, params: Parameters, sigma: float,
                      names: Sequence[str] = NAMES, dxi: float = DEFAULT_DXI) -> TrialInformation:
    """:class:`TrialInformation` of one trial (a failed simulation has status "failed" and
    a zero FIM, so a design never picks it)."""
    t0, c0 = time.perf_counter(), time.process_time()
    names = tuple(names)
    try:
        F, S = log_sensitivities(trial, params, names, dxi=dxi)
    except SimulationError as e:
        p = len(names)
        return TrialInformation(trial.name, names, np.zeros((p, p)), np.zeros(trial.t.size),
                                np.zeros((trial.t.size, p)), sigma, time.perf_counter() - t0,
                                time.process_time() - c0, status=f"failed: {e}")
    return TrialInformation(trial.name, names, S.T @ S / sigma ** 2, F, S, sigma,
                            time.perf_counter() - t0, time.process_time() - c0)


def _batch(trials, params, sigma, names, dxi):
    return [trial_information(tr, params, sigma, names, dxi) for tr in trials]


def information(trials: Sequence[Trial], params: Parameters, sigma: float,
                names: Sequence[str] = NAMES, *, dxi: float = DEFAULT_DXI, workers: int = 1,
                progress: bool = False, stream=None) -> list[TrialInformation]:
    """:func:`trial_information` of every trial, in order, in up to ``workers`` processes
    (each takes every ``workers``-th trial of the list sorted by duration, so that the
    processes get similar loads)."""
    if not sigma > 0:
        raise UserError(f"force-noise σ = {sigma!r} N must be > 0")
    trials = list(trials)
    order = sorted(range(len(trials)), key=lambda i: -trials[i].duration)
    w = max(1, min(int(workers), len(trials)))
    chunks = [[order[j] for j in range(i, len(order), w)] for i in range(w)]
    # smaller tasks, so that progress shows (a worker loads its compiled steps once)
    tasks = [c[i:i + 8] for c in chunks for i in range(0, len(c), 8)]
    out: dict[int, TrialInformation] = {}
    t0 = time.perf_counter()
    idx_of = {}
    for task in tasks:
        idx_of[tuple(trials[i].name for i in task)] = task

    def done(batch):
        for i, info in zip(idx_of[tuple(b.name for b in batch)], batch):
            out[i] = info
        if progress:
            print(f"[design] sensitivities of {len(out)}/{len(trials)} candidates, "
                  f"{time.perf_counter() - t0:.0f} s", file=stream or sys.stderr, flush=True)

    run_in_processes(_batch, [([trials[i] for i in task], params, sigma, tuple(names), dxi)
                              for task in tasks], w, done)
    return [out[i] for i in range(len(trials))]


def existing_information(fim: dict, names: Sequence[str] = NAMES) -> tuple[np.ndarray, float]:
    """The existing trials' FIM about ``names`` and the force-noise σ [N], from an
    identification result's ``fim`` section (docs/identification.md §3; the joint fit's,
    over every trial). Parameters the fit did not free are refused."""
    if not fim or "fim" not in fim:
        raise UserError("the identification result has no Fisher information ('fim'); "
                        "identify the animal with the default procedure first")
    have = list(fim["names"])
    missing = [n for n in names if n not in have]
    if missing:
        raise UserError(f"the identification's Fisher information lacks {', '.join(missing)} "
                        f"(it has {', '.join(have)})")
    idx = [have.index(n) for n in names]
    M = np.asarray(fim["fim"], dtype=float)[np.ix_(idx, idx)]
    return M, float(fim["sigma"])


def standard_errors(M: np.ndarray) -> np.ndarray:
    """Predicted standard errors ``sqrt(diag(M⁻¹))`` of the log-parameters (inf where M
    is singular)."""
    try:
        C = np.linalg.inv(M)
    except np.linalg.LinAlgError:
        return np.full(M.shape[0], np.inf)
    return np.sqrt(np.maximum(np.diag(C), 0.0))
