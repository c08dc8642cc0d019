"""On virtual data: whether a fit recovered the truth, and the verdict in words.

The acceptance (:func:`judge`): the fit's dynamic RMSE_rel within :data:`TOL_RMSE_PP`
percentage points of the truth parameters' on the same trials (the noise floor), every
static parameter within :data:`TOL_STATIC` and every dynamic one within
:data:`TOL_DYNAMIC` of the truth. A parameter outside its tolerance still counts as
recovered when the data cannot tell it better: it takes part (|component| ≥
:data:`WEAK_COMPONENT`) in a poorly determined direction the Fisher information reports at
the optimum (``fim.weak_directions``, standard error above 10 % in log units), and its
deviation is within :data:`WEAK_SE` of its own standard errors, |log(fit/truth)| ≤ 3 s.e.
The verdict then names that direction.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

from ..parameters import DYNAMIC, STATIC
from .formatting import fmt, num

#: the acceptance: static within 2 %, dynamic within 10 % of the truth, dynamic RMSE_rel
#: within 0.05 percentage points of the truth's on the same trials
TOL_STATIC, TOL_DYNAMIC, TOL_RMSE_PP = 0.02, 0.10, 0.05
#: a parameter belongs to a weak direction with a component of at least this (unit vector)
WEAK_COMPONENT = 0.3
#: ... and is explained by it when |log(fit/truth)| is within this many standard errors
WEAK_SE = 3.0

#: display names of the parameters in verdicts
SYMBOL = {"F_max": "F_max", "l_ce_opt": "l_CE,opt", "l_see_slack": "l_SEE,0",
          "eps_pee": "ε_PEE", "f1": "f1", "g2": "g2", "g3": "g3", "tau_act": "τ_act",
          "tau_deact": "τ_deact", "kappa": "κ"}


@dataclass
class Check:
    """One parameter against its truth."""

    name: str
    error: float | None            # fit / truth − 1
    se_log: float | None           # standard error of log(parameter), FIM
    ok: bool                       # within its tolerance
    weak: str | None = None        # the weak direction that explains it, if one does

    @property
    def recovered(self) -> bool:
        return self.ok or self.weak is not None


@dataclass
class Verdict:
    """One animal's recovery: the parameters' checks and the noise floor."""

    checks: list[Check] = field(default_factory=list)
    rmse_fit: float | None = None
    rmse_truth: float | None = None

    @property
    def floor_ok(self) -> bool:
        return (self.rmse_fit is not None and self.rmse_truth is not None
                and self.rmse_fit <= self.rmse_truth + TOL_RMSE_PP)

    @property
    def recovered(self) -> bool:
        return self.floor_ok and all(c.recovered for c in self.checks)

    def text(self) -> str:
        """``recovered``, ``recovered (g2 +14 % along the weak direction …)`` or
        ``not recovered: g2 −91 %, κ +68 %; RMSE_rel 1.13 % against the truth's 0.278 %``."""
        def dev(c: Check) -> str:
            return f"{SYMBOL.get(c.name, c.name)} {'+' if c.error >= 0 else ''}{fmt(100 * c.error, 2)} %"

        weak = [f"{dev(c)} along the weak direction {c.weak}" for c in self.checks
                if not c.ok and c.weak is not None]
        if self.recovered:
            return "recovered" + (f" ({'; '.join(weak)})" if weak else "")
        why = [dev(c) for c in self.checks if not c.recovered and c.error is not None]
        why += [f"{SYMBOL.get(c.name, c.name)} missing" for c in self.checks if c.error is None]
        if not self.floor_ok:
            why.append(f"RMSE_rel {fmt(self.rmse_fit)} % against the truth's "
                       f"{fmt(self.rmse_truth)} % (tolerance +{TOL_RMSE_PP:g} percentage "
                       f"points)" if self.rmse_truth is not None else
                       "no RMSE_rel of the truth to compare with")
        return "not recovered: " + ", ".join(why)


def _fim_maps(ident: Mapping) -> tuple[dict, list]:
    """Standard errors of the log-parameters and the weak directions of the dynamic and
    the static Fisher information of an identification result."""
    se, weak = {}, []
    for key in ("static_fim", "fim"):
        f = ident.get(key) or {}
        se.update({n: num(s) for n, s in zip(f.get("names") or [], f.get("se_log") or [])})
        weak += list(f.get("weak_directions") or [])
    return se, weak


def judge(ident: Mapping, truth: Mapping, rmse_truth) -> Verdict:
    """The recovery of one identification result ``ident`` (``animal_K.json``) against the
    truth parameters ``truth`` (SI), with the truth's RMSE_rel ``rmse_truth`` [%]."""
    se, weak = _fim_maps(ident)
    v = Verdict(rmse_fit=num(ident.get("rmse_rel")), rmse_truth=num(rmse_truth))
    for n in (*STATIC, *DYNAMIC):
        sec = "static" if n in STATIC else "dynamic"
        fit, tv = num((ident.get(sec) or {}).get(n)), num(truth.get(n))
        if fit is None or not tv:
            v.checks.append(Check(n, None, se.get(n), False))
            continue
        e = fit / tv - 1.0
        c = Check(n, e, se.get(n), abs(e) <= (TOL_STATIC if n in STATIC else TOL_DYNAMIC))
        if not c.ok and c.se_log is not None and fit > 0 and tv > 0 \
                and abs(math.log(fit / tv)) <= WEAK_SE * c.se_log:
            names = [w.get("combination") for w in weak
                     if abs(num((w.get("vector") or {}).get(n)) or 0.0) >= WEAK_COMPONENT]
            c.weak = names[0] if names else None
        v.checks.append(c)
    return v
