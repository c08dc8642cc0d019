"""The workflows of the toolbox, as a Python API; the command line is a shell over them.

Each workflow takes one frozen settings dataclass whose defaults are the command line's:

* :func:`identify` (:class:`IdentifySettings`) — one animal's static and dynamic
  parameters, as ``huxley-casadi identify``; returns an :class:`IdentificationResult`;
* :func:`fit_energetics` (:class:`EnergeticsSettings`) — its costs c1, c2, c3, as
  ``huxley-casadi energetics``; returns an :class:`EnergeticsResult`;
* :func:`cross_validate` — the cross-validation matrix, as ``huxley-casadi crossval``;
* :func:`run_study` (:class:`StudySettings`) — all of it for every animal, with the
  report, as ``huxley-casadi study``; :func:`write_report` rewrites the report;
* :func:`design_experiments` (:class:`DesignSettings`) — the trials to record next for an
  identified animal, as ``huxley-casadi design``; returns a :class:`DesignResult`.
"""
from ..problems.settings import IdentifySettings
from ..reporting import write_report
from .crossval import cross_validate
from .design import DesignResult, DesignSettings, design_experiments
from .energetics import EnergeticsSettings, collect_energetics, fit_energetics
from .identify import identify
from .results import EnergeticsResult, IdentificationResult
from .study import StudySettings, StudySummary, run_study

__all__ = ["IdentifySettings", "EnergeticsSettings", "StudySettings", "identify",
           "fit_energetics", "collect_energetics", "cross_validate", "run_study",
           "write_report", "IdentificationResult", "EnergeticsResult", "StudySummary",
           "design_experiments", "DesignSettings", "DesignResult"]
