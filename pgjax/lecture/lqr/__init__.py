"""LQR through back-propagation (§11.2–11.3): adjoints, Riccati by autodiff, exact policy gradients.

Sign convention, everywhere in pgjax: **u = K x** (as in the lecture), so the optimal gain is
K = −(R + BᵀVB)⁻¹BᵀVA; every function that takes a gain says so again. The package reads like the
section, one module per part:

* ``problem``: ``LQRProblem`` (Eq. 11.3.1) and the argument checks every function runs first;
* ``open_loop``: the open-loop cost, its gradient by the adjoint recursion (Eqs. 11.3.3–11.3.6) and
  gradient descent on the controls (policy search on LQR);
* ``riccati_recursion``: the Riccati recursion derived by zeroing autodiff gradients (Eqs. 11.3.7–11.3.12),
  the closed form, and its infinite-horizon fixed point;
* ``evaluation``: exact evaluation and policy gradient of u = K x (Fazel, Ge, Kakade and Mesbahi,
  ICML 2018, translated from their u = −Kx);
* ``fazel``: the natural-gradient and Gauss–Newton steps, their step sizes and ``optimise_policy``;
* ``finite_horizon``: exact finite-horizon costs and gradients, the model-based gradient through a
  simulated rollout, and the exact J and ∇J of u = Kx + σε (§11.4 on LQR);
* ``examples``: ``double_integrator`` and ``random_stable_system``.

Numerics: the documented accuracies need **float64** inputs (call inside
``with jax.enable_x64(True):`` and create the arrays there); in float32 the functions run with
float32 accuracy, except ``infinite_horizon`` whose default tolerance requires float64.
Every public name is re-exported here: ``pgjax.lecture.lqr.riccati``, ``from pgjax.lecture import lqr``.
"""
from pgjax.lecture.lqr import evaluation, examples, fazel, finite_horizon, open_loop, problem, riccati_recursion
from pgjax.lecture.lqr.evaluation import (
    PolicyEvaluation, evaluate_policy, is_stabilising, policy_cost, policy_gradient, solve_discrete_lyapunov,
    spectral_radius,
)
from pgjax.lecture.lqr.examples import ExampleSystem, double_integrator, random_stable_system
from pgjax.lecture.lqr.fazel import (
    fazel_natural_step_size, gauss_newton_step, gradient_step_size, iterations_to_tolerance,
    natural_policy_gradient, natural_step_size, optimise_policy,
)
from pgjax.lecture.lqr.finite_horizon import (
    finite_horizon_policy_cost, finite_horizon_policy_gradient, gaussian_policy_gradient,
    gaussian_policy_return, psd_sqrt, rollout_cost, rollout_policy_gradient,
)
from pgjax.lecture.lqr.open_loop import (
    open_loop_adjoint_grad, open_loop_cost, open_loop_grad, open_loop_hessian, optimise_open_loop,
    rollout_open_loop,
)
from pgjax.lecture.lqr.problem import LQRProblem
from pgjax.lecture.lqr.riccati_recursion import infinite_horizon, riccati, riccati_via_grad

__all__ = [
    "evaluation", "examples", "fazel", "finite_horizon", "open_loop", "problem", "riccati_recursion",
    "LQRProblem", "psd_sqrt",
    "rollout_open_loop", "open_loop_cost", "open_loop_grad", "open_loop_adjoint_grad", "open_loop_hessian",
    "optimise_open_loop",
    "riccati_via_grad", "riccati", "infinite_horizon",
    "solve_discrete_lyapunov", "is_stabilising", "spectral_radius", "PolicyEvaluation", "evaluate_policy",
    "policy_cost", "policy_gradient",
    "natural_policy_gradient", "gauss_newton_step", "natural_step_size", "gradient_step_size",
    "fazel_natural_step_size", "optimise_policy", "iterations_to_tolerance",
    "finite_horizon_policy_cost", "finite_horizon_policy_gradient", "rollout_cost", "rollout_policy_gradient",
    "gaussian_policy_return", "gaussian_policy_gradient",
    "ExampleSystem", "double_integrator", "random_stable_system",
]
