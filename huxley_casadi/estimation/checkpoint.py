"""The finished starts of a run in one JSON file (:class:`Checkpoint`), so that a rerun
resumes where an interrupted one stopped."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import UserError
from ..records import atomic_write_text, jsonable
from .problem import LeastSquaresProblem
from .solvers import StartResult


class Checkpoint:
    """Finished starts of every problem of a run, in one JSON file (atomic writes).

    A problem is identified by :attr:`LeastSquaresProblem.key`; a start by its index and
    its starting point, so a rerun of the same command finds its finished starts.
    """

    VERSION = 1

    def __init__(self, path):
        self.path = Path(path) if path is not None else None
        self.data: dict = {"version": self.VERSION, "problems": {}}
        if self.path is not None and self.path.exists():
            try:
                d = json.loads(self.path.read_text())
            except (OSError, json.JSONDecodeError) as e:
                raise UserError(f"{self.path}: unreadable checkpoint ({e}); delete it to start afresh") from None
            if d.get("version") == self.VERSION:
                self.data = d

    def finished(self, problem: LeastSquaresProblem, starts: np.ndarray) -> dict[int, StartResult]:
        entry = self.data["problems"].get(problem.key, {})
        out = {}
        for k, d in entry.get("starts", {}).items():
            i = int(k)
            if i < len(starts) and np.allclose(problem.space.to_z(d["start"]),
                                               np.clip(starts[i], problem.space.z_lower,
                                                       problem.space.z_upper), rtol=0, atol=1e-12):
                out[i] = StartResult.from_dict(d)
        return out

    def record(self, problem: LeastSquaresProblem, result: StartResult) -> None:
        entry = self.data["problems"].setdefault(problem.key, {"label": problem.label, "starts": {}})
        entry["starts"][str(result.index)] = result.to_dict()
        self.save()

    def put(self, key: str, value) -> None:
        """Store another JSON-serialisable result of the run (e.g. a finished stage)."""
        self.data.setdefault("extra", {})[key] = jsonable(value)
        self.save()

    def get(self, key: str):
        return self.data.get("extra", {}).get(key)

    def save(self) -> None:
        if self.path is None:
            return
        atomic_write_text(self.path, json.dumps(self.data, indent=1))


