"""Model checks of an identified animal: the Fig. 2 data and the truth's RMSE_rel.

:func:`model_checks` compares the force–length data with the fitted model (Fig. 2) and,
on virtual data, gives the RMSE_rel of the truth parameters on the same dynamic trials
(the noise floor a fit is held against).
"""
from __future__ import annotations

import numpy as np

from ..cost import Eqn14Residual, WindowResidual
from ..estimation import fresh_simulator
from ..parameters import Parameters
from ..problems import static
from ..problems.dynamic import dynamic_trials


def force_length_points(params, trials) -> list[dict]:
    """Measured and modelled passive and active forces of the force–length trials [N].

    The windows are the static fit's (:func:`problems.static.windows`: the mean before the
    first pulse, the mean over the end of the tetanus); the model is the full simulation
    with ``params``. ``offset`` is the trial's MTC length relative to ``params.l_mtc_opt`` [m].
    """
    fl = static.force_length_trials(trials)
    pw = params.pulse_width
    res = WindowResidual([tr.t for tr in fl], [tr.force for tr in fl],
                         [static.windows(tr, pw) for tr in fl], params.F_max)
    out = []
    for i, tr in enumerate(fl):
        model = fresh_simulator(tr, "collocation", pw).run(params).force
        (pm, am), (pd, ad) = res.means(i, model), res.targets[i]
        out.append(dict(trial=tr.name, l_mtc=float(np.median(tr.l_mtc)),
                        offset=float(np.median(tr.l_mtc)) - params.l_mtc_opt,
                        passive_measured=float(pd), active_measured=float(ad),
                        passive_model=float(pm), active_model=float(am)))
    return out


def dynamic_rmse(params, trials, F_norm: float) -> dict:
    """RMSE_rel (Eqn 14) of ``params`` over the dynamic trials, normalised by ``F_norm``
    [N]: overall and per trial [%]."""
    dyn = dynamic_trials(trials)
    res = Eqn14Residual([tr.t for tr in dyn], [tr.force for tr in dyn], F_norm)
    models = [fresh_simulator(tr, "collocation", params.pulse_width).run(params).force
              for tr in dyn]
    return dict(rmse_rel=res.rmse(models),
                per_trial=dict(zip([tr.name for tr in dyn], res.per_trial_rmse(models))))


def model_checks(animal, ident: dict, truth=None) -> dict:
    """The checks of one identified animal: Fig. 2 points with the identified parameters;
    with ``truth`` (Parameters, virtual data) also with the truth ones, and the RMSE_rel of
    the truth on the dynamic trials normalised by the identified F_max (the noise floor)."""
    P = Parameters.from_dict(ident["parameters"])
    d = dict(animal=str(animal.id), force_length=force_length_points(P, animal.trials))
    if truth is not None:
        d["force_length_truth"] = force_length_points(truth, animal.trials)
        d["truth_dynamic"] = dynamic_rmse(truth, animal.trials, P.F_max)
    return d
