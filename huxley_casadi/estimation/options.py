"""The solvers' options and statuses: IPOPT's defaults, our convergence and stall tests,
TRF's stop.

They are part of what defines a fit (:attr:`~huxley_casadi.estimation.LeastSquaresProblem.key`
digests them), hence their own module at the bottom of the subpackage.
"""
from __future__ import annotations

from typing import Any

#: Our convergence test of an IPOPT start (in its iteration callback): the Gauss–Newton
#: step from the iterate, δ = −(JᵀJ)⁻¹Jᵀr, is shorter than GN_STEP_SE standard errors of the
#: estimate, ‖Jδ‖ ≤ GN_STEP_SE · σ with σ² = ‖r‖²/(m − p) — the distance to the optimum of
#: the local linear model in the metric of the covariance σ²(JᵀJ)⁻¹ (docs/identification.md
#: §2–3). Why: IPOPT's ``tol`` is not met on these costs (the simulated forces carry a
#: discretisation ripple), and Gauss–Newton converges only linearly along the weakly
#: determined directions of a least-squares problem whose residual is the noise: without
#: this test a start at its optimum goes on for 5–7 iterations, each moving the estimate by
#: less than 0.1 standard errors, until the stall test below stops it (docs/identification.md
#: §5). Status :data:`CONVERGED_GN`, a success.
GN_STEP_SE = 0.1
CONVERGED_GN = "Converged_GN_Step"

#: IPOPT statuses that count as converged, and those accepted but flagged
SUCCESS = ("Solve_Succeeded", CONVERGED_GN, "Converged_Gradient", "Converged_Cost",
           "Converged_Step", "Converged_Cost_Step")
ACCEPTABLE = ("Solved_To_Acceptable_Level", "Stalled_Cost")

#: the problem's ``solver``: IPOPT (every fit) or scipy's trust-region-reflective least
#: squares (``scipy.optimize.least_squares``, method "trf": Gauss–Newton steps in a trust
#: region, bounds by reflection), for a polish from an optimum, where IPOPT gains little
#: per iteration (the joint fit's second pass of animal 9: one Gauss–Newton step reached a
#: lower cost than IPOPT's five iterations; docs/identification.md §5).
SOLVERS = ("ipopt", "trf")
#: TRF's stop: the last step lowered the cost by less than TRF_FTOL of it (with the model's
#: prediction in agreement). With ~75 000 residuals, 1e-7 of the cost is a step of ~0.1
#: standard errors in the worst-determined direction.
TRF_FTOL = 1e-7
#: TRF statuses (scipy's codes) by our names; 0 (evaluations exhausted) is a failure
TRF_STATUS = {1: "Converged_Gradient", 2: "Converged_Cost", 3: "Converged_Step",
              4: "Converged_Cost_Step", 0: "Maximum_Evaluations_Exceeded"}
#: TRF's budget of cost evaluations per start. A polish from an optimum needs fewer than
#: 20; the joint fit in one pass (``joint_single_pass``) starts from the alternation, where
#: the cost of some animals is still falling after 17 iterations (docs/identification.md
#: §5), hence 40.
TRF_MAX_NFEV = 40

#: Our own stop for a least-squares cost that no longer decreases (IPOPT's acceptable-level
#: test uses an absolute change in f for f < 1: far too strict for the dynamic cost, where
#: f = ½ RMSE² ≈ 0.1–1): after STALL_WINDOW iterations whose best cost is within
#: tol = max(STALL_RTOL·f, STALL_ATOL) of the cost f before them, and whose last cost is not
#: above f + tol (IPOPT returns the last iterate, not the best), the start stops with
#: status "Stalled_Cost" — accepted and flagged, like an acceptable-level stop. RTOL 1e-4
#: in f is 5e-5 relative in RMSE; ATOL 1e-6 in f (RMSE in %) is what matters for the tiny
#: static costs (RMSE ~0.01 %: 1e-4 percentage points, i.e. 1e-6 F_max, over 5 iterations).
STALL_WINDOW = 5
STALL_RTOL = 1e-4
STALL_ATOL = 1e-6

#: Default IPOPT options (the Hessian is the Gauss–Newton one, given through hess_lag).
#: The simulated forces carry a small discretisation ripple in some parameters (a CE that
#: shortens quickly through a slack SEE crosses bond-length cells; the tetanic plateau then
#: varies periodically in l_CE,opt with a period of one cell, by ≤ 4.5e-5 F_max,
#: docs/identification.md §5), so near the optimum the line search can stall before
#: ``tol`` is met. The acceptable-level test stops a start that makes no progress
#: (|Δf| ≤ 1e-7 in f = ½ RMSE², RMSE in %) for 5 iterations with a scaled NLP error
#: ≤ 1e-2; such a start is accepted but flagged.
IPOPT_OPTIONS: dict[str, Any] = {
    "tol": 1e-8,
    "acceptable_tol": 1e-2,
    "acceptable_obj_change_tol": 1e-7,
    "acceptable_iter": 5,
    "max_iter": 100,
    "mu_strategy": "adaptive",
    "print_level": 0,
    "sb": "yes",
}
