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
            self.data = self._read(self.path)

    @classmethod
    def _read(cls, path: Path) -> dict:
        """The content of the checkpoint file ``path``, checked: a JSON object with the
        keys ``version`` and ``problems`` (an object of problems whose ``starts`` are
        objects). One of another version starts afresh; anything else is a one-line
        :class:`UserError` naming the file and suggesting ``--fresh``."""
        fresh = "rerun with --fresh (or delete the file) to start afresh"
        try:
            d = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise UserError(f"{path}: unreadable checkpoint ({e}); {fresh}") from None
        if not isinstance(d, dict):
            kind = {list: "list", str: "string"}.get(type(d), type(d).__name__)
            raise UserError(f"{path}: not a checkpoint (a JSON {kind}, not an object); "
                            f"{fresh}")
        missing = [k for k in ("version", "problems") if k not in d]
        if missing:
            raise UserError(f"{path}: not a checkpoint (keys {', '.join(missing)} missing); "
                            f"{fresh}")
        if d["version"] != cls.VERSION:
            return {"version": cls.VERSION, "problems": {}}
        problems = d["problems"]
        bad = (not isinstance(problems, dict)
               or any(not isinstance(e, dict) or not isinstance(e.get("starts", {}), dict)
                      for e in problems.values())
               or not isinstance(d.get("extra", {}), dict))
        if bad:
            raise UserError(f"{path}: not a checkpoint (malformed 'problems'); {fresh}")
        return d

    def finished(self, problem: LeastSquaresProblem, starts: np.ndarray) -> dict[int, StartResult]:
        entry = self.data["problems"].get(problem.key, {})
        out = {}
        try:
            for k, d in entry.get("starts", {}).items():
                i = int(k)
                if i < len(starts) and np.allclose(problem.space.to_z(d["start"]),
                                                   np.clip(starts[i], problem.space.z_lower,
                                                           problem.space.z_upper),
                                                   rtol=0, atol=1e-12):
                    out[i] = StartResult.from_dict(d)
        except (KeyError, TypeError, ValueError) as e:
            raise UserError(f"{self.path}: not a checkpoint (a start of {problem.label} is "
                            f"malformed: {e!r}); rerun with --fresh (or delete the file) to "
                            "start afresh") from None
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


