"""Animals in memory: the validated :class:`Animal` and the neutral, unchecked form
(:class:`RawAnimal`, :class:`RawTrial`) that the checks work on, and the conversion
from the one to the other."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..trial import Trial
from .format import ANIMAL_ATTRS, FIBRE_RANGE, MASS_RANGE, id_problem
from .report import DataError


# ---------------------------------------------------------------------------------------
# animals (the in-memory, validated form)
# ---------------------------------------------------------------------------------------
@dataclass
class Animal:
    """One animal (fibre bundle): metadata in SI and its trials.

    Parameters
    ----------
    id : int or str, the animal's identifier (the HDF5 group name is ``str(id)``).
    mass : bundle mass [kg].
    fibre_length_rest : fibre length at rest [m] (bounds l_CE,opt in the static fit).
    temperature : bath temperature [°C], or None when not recorded.
    notes : free text.
    trials : the recordings, in protocol order.
    """

    id: int | str
    mass: float
    fibre_length_rest: float
    temperature: float | None = None
    notes: str = ""
    trials: list[Trial] = field(default_factory=list)

    def __post_init__(self):
        if isinstance(self.id, np.integer):
            self.id = int(self.id)
        msg = id_problem(self.id)
        if msg:
            raise ValueError(f"animal {self.id!r}: {msg}")
        where = f"animal {self.id}"
        for name, (lo, hi) in (("mass", MASS_RANGE), ("fibre_length_rest", FIBRE_RANGE)):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{where}: {name} = {v!r} {ANIMAL_ATTRS[name]} is not plausible "
                                 f"(expected {lo:g} … {hi:g} {ANIMAL_ATTRS[name]})")
            setattr(self, name, v)
        names = [tr.name for tr in self.trials]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"{where}: duplicate trial name(s) {', '.join(dup)}")

    def trial(self, name: str) -> Trial:
        """The trial called ``name`` (a :class:`DataError` listing the names otherwise).

        The message does not name the animal: the caller, which knows the file too, puts
        the location in front (as the commands do), and a second one would repeat it.
        """
        for tr in self.trials:
            if tr.name == name:
                return tr
        raise DataError(f"no trial {name!r} (trials: "
                        f"{', '.join(tr.name for tr in self.trials)})")

    def of_kind(self, kind: str) -> list[Trial]:
        return [tr for tr in self.trials if tr.kind == kind]

    @property
    def trial_names(self) -> list[str]:
        return [tr.name for tr in self.trials]


# ---------------------------------------------------------------------------------------
# the neutral form that the checks work on
# ---------------------------------------------------------------------------------------
@dataclass
class RawTrial:
    """A trial as found in a file, before any check: arrays may be missing or malformed.

    ``data`` maps dataset name → array (absent: missing); ``units`` maps dataset name →
    its ``units`` attribute (None: missing); ``attrs`` are the trial attributes and
    ``attr_units`` the units declared for them (None: the ``units`` attribute is missing).
    ``source`` is the file named in messages. ``unreadable`` marks a trial whose source
    could not be read at all (already reported): it counts for its kind but is not checked.
    """

    name: str
    source: str
    attrs: dict[str, Any] = field(default_factory=dict)
    attr_units: dict[str, str] | None = None
    data: dict[str, np.ndarray] = field(default_factory=dict)
    units: dict[str, str | None] = field(default_factory=dict)
    unreadable: bool = False


@dataclass
class RawAnimal:
    """An animal as found in a file (see :class:`RawTrial`)."""

    key: str
    source: str
    attrs: dict[str, Any] = field(default_factory=dict)
    attr_units: dict[str, str] | None = None
    trials: list[RawTrial] = field(default_factory=list)



def to_trial(raw: RawTrial, smooth_length: bool = False) -> Trial:
    """Build the :class:`Trial` of a checked :class:`RawTrial`."""
    meta = {k: v for k, v in raw.attrs.items() if k not in ("kind", "blebbistatin")}
    return Trial(t=np.asarray(raw.data["t"], float), l_mtc=np.asarray(raw.data["l_mtc"], float),
                 pulse_times=np.asarray(raw.data["pulse_times"], float),
                 force=np.asarray(raw.data["force"], float), name=raw.name,
                 kind=str(raw.attrs.get("kind", "unknown")), meta=meta,
                 blebbistatin=bool(raw.attrs.get("blebbistatin", False)),
                 smooth_length=smooth_length)


def animal_id(raw: RawAnimal):
    """The id of ``raw`` as :class:`Animal` holds it: its ``id`` attribute (else the group
    name), an integer when it is one or spells one in ASCII digits. Any other type is
    returned as found, for the check to report."""
    v = raw.attrs.get("id", raw.key)
    if isinstance(v, (np.integer, int)) and not isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, (str, np.str_)):
        v = str(v)
        return int(v) if v.isascii() and v.isdigit() else v
    return v


def to_animal(raw: RawAnimal, smooth_length: bool = False) -> Animal:
    """Build the :class:`Animal` of a checked :class:`RawAnimal`."""
    temp = raw.attrs.get("temperature")
    return Animal(id=animal_id(raw), mass=float(raw.attrs["mass"]),
                  fibre_length_rest=float(raw.attrs["fibre_length_rest"]),
                  temperature=None if temp is None else float(temp),
                  notes=str(raw.attrs.get("notes", "")),
                  trials=[to_trial(tr, smooth_length) for tr in raw.trials])
