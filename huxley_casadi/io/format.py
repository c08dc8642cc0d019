"""The names, units and plausibility limits of the HDF5 recording format.

The layout is documented in ``docs/data_format.md``. In short::

    /                                   format, format_version, created_by
    /animals/<id>/                      id, mass [kg], fibre_length_rest [m],
                                        temperature [°C], notes, units (JSON)
    /animals/<id>/trials/<name>/        kind, blebbistatin, condition attributes,
                                        units (JSON: unit of each attribute)
        t [s], l_mtc [m], force [N], pulse_times [s]      each with a ``units`` attribute
    /provenance/                        (virtual-lab files) seed, versions, truth parameters

The checks (:mod:`.checks`) compare a file against these tables.
"""
from __future__ import annotations

import re

FORMAT_NAME = "huxley_casadi recording"
#: version of the layout written by this package; files of a newer version are refused
FORMAT_VERSION = 1

#: datasets of a trial and their SI units
DATASETS: dict[str, str] = {"t": "s", "l_mtc": "m", "force": "N", "pulse_times": "s"}
#: animal attributes with units (``id`` and ``notes`` have none)
ANIMAL_ATTRS: dict[str, str] = {"mass": "kg", "fibre_length_rest": "m", "temperature": "degC"}
#: trial attributes with units; other attributes are stored as given, without a unit
TRIAL_ATTRS: dict[str, str] = {
    "amplitude": "m", "frequency": "Hz", "pulse_rate": "Hz", "n_pulses": "1", "offset": "m",
    "movement_start": "s", "train_duration": "s", "p_met": "W/kg", "r_F": "1", "repeat": "1",
}
PHASES = ("con", "ecc")
#: accepted spellings of each SI unit
SI_ALIASES: dict[str, set[str]] = {
    "s": {"s"}, "m": {"m"}, "N": {"N"}, "kg": {"kg"}, "Hz": {"Hz", "1/s", "s-1", "s^-1"},
    "W/kg": {"W/kg", "W kg-1", "W kg^-1", "W·kg⁻¹", "W kg⁻¹"}, "1": {"1", "", "-"},
    "degC": {"degC", "°C", "C", "celsius"},
}
#: known non-SI units and the factor to SI, for the hint in a message
NON_SI: dict[str, tuple[str, float]] = {
    "ms": ("s", 1e-3), "us": ("s", 1e-6), "µs": ("s", 1e-6), "min": ("s", 60.0),
    "mm": ("m", 1e-3), "cm": ("m", 1e-2), "um": ("m", 1e-6), "µm": ("m", 1e-6),
    "mN": ("N", 1e-3), "uN": ("N", 1e-6), "µN": ("N", 1e-6), "kN": ("N", 1e3),
    "g": ("kg", 1e-3), "mg": ("kg", 1e-6), "K": ("degC", float("nan")),
    "mW/g": ("W/kg", 1.0), "mW/kg": ("W/kg", 1e-3), "kHz": ("Hz", 1e3),
}

#: sampling intervals above this cannot be SI seconds of a 2-kHz-like recording [s]
DT_MAX = 0.02
#: relative deviation of a sampling interval from the median that counts as irregular
DT_IRREGULAR = 0.01
#: specific tension [Pa] and density [kg m⁻³] for the force estimate from the mass
SPECIFIC_TENSION, DENSITY = 150e3, 1060.0
#: |force| above this multiple of the estimated F_max cannot be SI newtons
FORCE_FACTOR_MAX = 20.0
#: plausible ranges of the animal metadata in SI
MASS_RANGE = (1e-8, 0.1)           # kg
FIBRE_RANGE = (1e-4, 0.5)          # m
TEMPERATURE_RANGE = (0.0, 50.0)    # °C

#: the integers an HDF5 attribute holds
INT_MIN, INT_MAX = -2 ** 63, 2 ** 63 - 1
#: whole-number attributes (counts) and their plausible maximum
COUNT_ATTRS: dict[str, int] = {"n_pulses": 10 ** 5, "repeat": 10 ** 3}
#: rates [Hz] above this are not plausible for a stimulus or a movement
RATE_MAX = 1e3

#: an animal id as it appears in file names (``animal_<id>.json``): ASCII letters, digits,
#: ``_``, ``-`` and ``.``, at most ``ID_MAX_LENGTH`` characters, not only dots
ID_PATTERN = re.compile(r"[A-Za-z0-9_.\-]+")
ID_MAX_LENGTH = 64


def id_problem(animal_id) -> str | None:
    """None when ``animal_id`` is a safe file-name component; else what is wrong with it.

    Results are written to ``animal_<id>.json`` inside the output folder, so an id with a
    path separator, ``..``, a NUL byte or nothing in it would put them elsewhere.
    """
    if isinstance(animal_id, bool) or not isinstance(animal_id, (int, str)):
        return f"id must be an integer or a string, not {type(animal_id).__name__}"
    if isinstance(animal_id, int) and not INT_MIN <= animal_id <= INT_MAX:
        return f"id {animal_id} does not fit in a 64-bit integer"
    s = str(animal_id)
    if not s:
        return "id is empty"
    if len(s) > ID_MAX_LENGTH:
        return f"id {s[:20]!r}… is longer than {ID_MAX_LENGTH} characters"
    if not ID_PATTERN.fullmatch(s) or set(s) == {"."}:
        return (f"id {s!r} is not a safe file-name component (use ASCII letters, digits, "
                f"'_', '-' and '.', not only dots)")
    return None
