"""The settings of one animal's identification (docs/model.md §8 steps 1–2).

:class:`IdentifySettings` is the one place where the identification's options and their
defaults live: :func:`huxley_casadi.identify`, ``huxley-casadi identify`` (whose argparse
defaults are read from it), the study and the report all take it from here. Its defaults
are the procedure that passes the acceptance on every virtual animal
(docs/identification.md): one stage-1 start, stage 2 over up to two samples per step,
and after round 2's stage 1 the joint fit of all parameters in one pass on the grid of
half the default spacing, by trust-region least squares.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from huxley_casadi.errors import UserError
from huxley_casadi.grid import DEFAULT_DXI
from huxley_casadi.records import Settings

#: grid spacing [h] of the joint fit's refinement pass (problems/joint.py says why)
JOINT_REFINED_DXI = DEFAULT_DXI / 2
#: solvers of the joint fit's refinement pass
REFINE_SOLVERS = ("ipopt", "trf")
#: the form of a dask.distributed scheduler address: ``[tcp|tls://]host:port``
SCHEDULER_ADDRESS = re.compile(r"(?:(?:tcp|tls)://)?(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+)"
                               r":(\d{1,5})")


@dataclass(frozen=True)
class Applied:
    """What the procedure applies of ``joint``, ``joint_dxi`` and ``joint_single_pass``:
    the joint fit follows round 2's stage 1, so it needs more than one round; its second
    pass needs the joint fit and a spacing other than 0 (``joint_dxi`` None: no second
    pass); a single pass needs that second pass's grid. ``refine_solver`` is the solver of
    that pass ("ipopt" when there is none)."""

    free_F_max: bool
    joint: bool
    joint_dxi: float | None
    joint_single_pass: bool
    refine_solver: str


@dataclass(frozen=True)
class IdentifySettings(Settings):
    """The options of one animal's identification; every default is the command line's.

    Attributes
    ----------
    starts : seeded Sobol starts of the first dynamic fit (stage 2).
    static_starts : starts of the first static fit (stage 1).
    seed : seed of the starts (stage 1 uses ``seed``, stage 2 ``seed + 1``).
    max_rounds : largest number of static/dynamic rounds.
    static_rtol : the rounds stop when no static parameter differs by more than this
        relative amount [-] from the values the last dynamic fit assumed.
    max_iter : IPOPT iteration limit per start (None: IPOPT's default of the fits, 100).
    free_F_max : the first dynamic fit also fits F_max (only with more than one round;
        ``identify --fixed-fmax`` turns it off).
    joint : after round 2's stage 1, fit all parameters together to every trial
        (problems/joint.py; needs two rounds or more).
    joint_dxi : grid spacing [h] of the joint fit's refinement pass (None or 0 skips it).
    refine_solver : solver of that pass, one of :data:`REFINE_SOLVERS`.
    joint_single_pass : the joint fit in one pass on the ``joint_dxi`` grid with the
        ``refine_solver`` (no first pass on the default grid).
    samples_per_step : stage 2's collocation steps span up to this many samples where the
        force stays within the merge tolerance (docs/numerics.md).
    workers : local worker processes for the starts (1: in this process).
    scheduler : address of a dask.distributed scheduler for the starts,
        ``tcp://host:port`` or ``host:port`` (None: local).
    command_lengths : a protocol CSV (``huxley-casadi design``'s ``protocol_K.csv``): the
        trials it names are fitted on its command lengths instead of the recorded ones
        (:func:`huxley_casadi.protocol.with_command_lengths`; docs/design.md §4 says why
        designed ramps need it). None: the recorded lengths.
    """

    WHAT = "identification settings"

    starts: int = 4
    static_starts: int = 1
    seed: int = 0
    max_rounds: int = 4
    static_rtol: float = 1e-3
    max_iter: int | None = None
    free_F_max: bool = True
    joint: bool = True
    joint_dxi: float | None = JOINT_REFINED_DXI
    refine_solver: str = "trf"
    joint_single_pass: bool = True
    samples_per_step: int = 2
    workers: int = 2
    scheduler: str | None = None
    command_lengths: str | None = None

    # -- checks --------------------------------------------------------------------------
    def validate(self) -> "IdentifySettings":
        """The settings themselves, checked; bad values raise :class:`UserError` naming the
        command-line option."""
        for name in ("starts", "static_starts", "max_rounds", "workers", "samples_per_step"):
            if not getattr(self, name) >= 1:
                raise UserError(f"--{name.replace('_', '-')} {getattr(self, name)}: need at least 1")
        if self.max_iter is not None and not self.max_iter >= 1:
            raise UserError(f"--max-iter {self.max_iter}: need at least 1")
        if not (self.static_rtol >= 0 and math.isfinite(self.static_rtol)):
            raise UserError(f"--static-rtol {self.static_rtol}: need a relative change ≥ 0")
        if self.joint_dxi is not None and not (0 <= self.joint_dxi < math.inf):
            raise UserError(f"--joint-dxi {self.joint_dxi}: need a grid spacing ≥ 0 [h] "
                            "(0 skips the pass)")
        if self.scheduler is not None:
            m = SCHEDULER_ADDRESS.fullmatch(str(self.scheduler).strip())
            if not m or not 0 < int(m.group(1)) < 65536:
                raise UserError(f"--scheduler {self.scheduler!r}: not a scheduler address "
                                "(tcp://host:port or host:port, e.g. tcp://127.0.0.1:8786)")
        if self.refine_solver not in REFINE_SOLVERS:
            raise UserError(f"--refine-solver {self.refine_solver}: expected "
                            f"{' or '.join(REFINE_SOLVERS)}")
        if self.command_lengths is not None and not Path(self.command_lengths).is_file():
            raise UserError(f"--command-lengths {self.command_lengths}: no such file (a "
                            "protocol CSV, e.g. huxley-casadi design's protocol_K.csv)")
        return self

    # -- what the procedure applies ------------------------------------------------------
    def applied(self) -> Applied:
        """The options as :func:`problems.procedure.identify_animal` applies them."""
        joint = bool(self.joint and self.max_rounds > 1)
        dxi = float(self.joint_dxi) if joint and self.joint_dxi else None
        return Applied(free_F_max=bool(self.free_F_max and self.max_rounds > 1), joint=joint,
                       joint_dxi=dxi,
                       joint_single_pass=bool(self.joint_single_pass and dxi is not None),
                       refine_solver=self.refine_solver if dxi is not None else "ipopt")

    @property
    def ipopt(self) -> dict:
        """The IPOPT options every fit takes from these settings."""
        return {"max_iter": int(self.max_iter)} if self.max_iter else {}

    def recorded_options(self, prior: Mapping[str, float]) -> dict:
        """The ``options`` an identification result records (and a resumed study compares):
        keys that only a non-default procedure sets are left out otherwise."""
        a = self.applied()
        opts = dict(n_starts=self.starts, n_static_starts=self.static_starts, seed=self.seed,
                    max_rounds=self.max_rounds, static_rtol=self.static_rtol, prior=dict(prior),
                    free_F_max=a.free_F_max, joint=a.joint, ipopt=self.ipopt)
        if a.joint_dxi is not None:
            opts["joint_dxi"] = a.joint_dxi
        if self.samples_per_step != 1:
            opts["samples_per_step"] = int(self.samples_per_step)
        if a.refine_solver != "ipopt":
            opts["refine_solver"] = a.refine_solver
        if a.joint_single_pass:
            opts["joint_single_pass"] = True
        if self.command_lengths is not None:
            opts["command_lengths"] = str(self.command_lengths)
        return opts
