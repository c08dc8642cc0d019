"""Result objects of the workflows: what a fit found, with its statuses, and its files.

An :class:`IdentificationResult` holds the content of ``animal_K.json``
(docs/identification.md lists its keys) and reads it back; an :class:`EnergeticsResult`
that of ``energetics_K.json``. Both give the fitted :class:`~huxley_casadi.Parameters`;
what a workflow did not fit is None there (an identification leaves the energetic costs
unknown).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from ..errors import UserError
from ..parameters import Parameters
from ..records import write_json


def _read(path, what: str) -> dict:
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise UserError(f"{path}: cannot read the {what}: {e}") from None
    if not isinstance(d, dict):
        raise UserError(f"{path}: not a {what} (a JSON object expected)")
    return d


@dataclass(frozen=True)
class _Result:
    """A result file's content as ``data``: its animal, provenance, and the file."""

    data: dict
    #: what the result is (in error messages) and the keys its file must have
    WHAT: ClassVar[str] = "result"
    KEYS: ClassVar[tuple[str, ...]] = ()

    @property
    def animal(self) -> str:
        return str(self.data["animal"])

    @property
    def provenance(self) -> dict:
        return self.data.get("provenance") or {}

    def to_dict(self) -> dict:
        return self.data

    def save(self, path) -> Path:
        """Write the result as JSON (atomically); returns the path."""
        return write_json(Path(path), self.data)

    @classmethod
    def load(cls, path):
        d = _read(path, cls.WHAT)
        missing = [k for k in cls.KEYS if k not in d]
        if missing:
            raise UserError(f"{path}: not an {cls.WHAT} (keys {', '.join(missing)} missing)")
        return cls(d)


@dataclass(frozen=True)
class IdentificationResult(_Result):
    """One animal's identification (the content of ``animal_K.json`` as ``data``)."""

    WHAT: ClassVar[str] = "identification result"
    KEYS: ClassVar[tuple[str, ...]] = ("static", "dynamic")

    @property
    def parameters(self) -> Parameters:
        """The identified parameters (static, dynamic, the fixed values; costs None)."""
        return Parameters.from_result(self.data)

    @property
    def static(self) -> dict[str, float]:
        return dict(self.data["static"])

    @property
    def dynamic(self) -> dict[str, float]:
        return dict(self.data["dynamic"])

    @property
    def rmse_rel(self) -> float:
        """RMSE_rel (docs/model.md Eqn 14) of the dynamic trials at the result [% F_max]."""
        return self.data["rmse_rel"]

    @property
    def static_rmse(self) -> float:
        """RMSE of the force–length plateaus at the result [% F_max]."""
        return self.data["static_rmse"]

    @property
    def fim(self) -> dict | None:
        """The identifiability analysis at the result (Fisher information, standard errors
        of the log-parameters, weak eigen-directions), or None."""
        return self.data.get("fim")

    @property
    def per_trial_rmse(self) -> dict[str, float]:
        """RMSE of each trial at the result (of the last fit: the joint fit's, else the
        dynamic and static stages')."""
        if self.data.get("joint"):
            return dict(self.data["joint"]["per_trial_rmse"])
        return {**self.data["stage1"]["per_trial_rmse"], **self.data["stage2"]["per_trial_rmse"]}

    @property
    def statuses(self) -> list[dict]:
        """Every start of every fit: fit label, start index, solver status, whether it was
        accepted (converged, or stopped at an acceptable level: then flagged), iterations."""
        rows = []
        for stage in ("stage1", "stage2", "joint"):
            f = self.data.get(stage)
            for s in (f or {}).get("starts", []):
                rows.append(dict(fit=f["label"], start=s["index"], status=s["status"],
                                 accepted=s["accepted"], flagged=s["flagged"],
                                 iterations=s["iterations"]))
        return rows



@dataclass(frozen=True)
class EnergeticsResult(_Result):
    """One animal's energetic costs (the content of ``energetics_K.json`` as ``data``)."""

    WHAT: ClassVar[str] = "energetics result"
    KEYS: ClassVar[tuple[str, ...]] = ("c1", "trials")

    @property
    def costs(self) -> dict[str, float]:
        """c1, c2 [J kg⁻¹ per unit normalised flux], c3 [W kg⁻¹] (docs/model.md §7)."""
        return {k: self.data[k] for k in ("c1", "c2", "c3")}

    @property
    def standard_errors(self) -> dict[str, Any]:
        return {k: self.data.get(f"{k}_se") for k in ("c1", "c2", "c3")}

    @property
    def parameters(self) -> Parameters:
        """The parameters the fit used, with the fitted costs."""
        return Parameters.from_result(self.data)

