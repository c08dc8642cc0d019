"""The HDF5 recording format: writing, the checker, and checked loading.

The layout is documented in ``docs/data_format.md``. :func:`check_file` collects every
problem of a file into a :class:`Report`; :func:`load_animals` runs it and returns
:class:`Animal` objects or raises :class:`DataError` listing the errors;
:func:`write_animals` writes atomically and checks what it wrote. The checks work on a
neutral in-memory form (:class:`RawAnimal`, :class:`RawTrial`) so that the CSV import
(:mod:`huxley_casadi.csv_import`) reports the same problems in the same words.

Modules: :mod:`.format` (names, units, limits), :mod:`.report`, :mod:`.animal`,
:mod:`.checks`, :mod:`.reading`, :mod:`.writing`, :mod:`.provenance`.
"""
from __future__ import annotations

from .animal import Animal, RawAnimal, RawTrial, animal_id, to_animal, to_trial
from .checks import (DEFAULT_MISSING, check_animal, check_animals, check_trial,
                     estimated_f_max)
from .format import (ANIMAL_ATTRS, DATASETS, DENSITY, DT_IRREGULAR, DT_MAX, FIBRE_RANGE,
                     FORCE_FACTOR_MAX, FORMAT_NAME, FORMAT_VERSION, MASS_RANGE, NON_SI, PHASES,
                     SI_ALIASES, SPECIFIC_TENSION, TEMPERATURE_RANGE, TRIAL_ATTRS, id_problem)
from .provenance import file_sha256, read_provenance
from .reading import check_file, load_animals
from .report import DataError, Problem, Report
from .writing import atomic_path, write_animals

__all__ = [
    "ANIMAL_ATTRS", "DATASETS", "DEFAULT_MISSING", "DENSITY", "DT_IRREGULAR", "DT_MAX",
    "FIBRE_RANGE", "FORCE_FACTOR_MAX", "FORMAT_NAME", "FORMAT_VERSION", "MASS_RANGE", "NON_SI",
    "PHASES", "SI_ALIASES", "SPECIFIC_TENSION", "TEMPERATURE_RANGE", "TRIAL_ATTRS",
    "Animal", "DataError", "Problem", "RawAnimal", "RawTrial", "Report", "animal_id",
    "atomic_path", "check_animal", "check_animals", "check_file", "check_trial",
    "estimated_f_max", "file_sha256", "id_problem", "load_animals", "read_provenance",
    "to_animal", "to_trial", "write_animals",
]
