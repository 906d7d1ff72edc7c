"""pgjax.core: the pure maths of policy gradients, usable alone (imports jax, optax and chex only).

Estimators take one sequence, time first (``[T, ...]``), and batch by ``jax.vmap``; every
function checks its arguments at the door (``pgjax.core.checks``).
"""
from pgjax.core import checks, estimators, natural, networks, normalize, policies
from pgjax.core.estimators import (
    actor_critic_loss, baseline_loss, batch_mean_baseline, discount_weights, eligibility_trace_gradient,
    eligibility_trace_loss, episode_returns, gae_advantages, policy_gradient_loss, ppo_clip_loss,
    q_actor_critic_loss, reinforce_loss, reward_to_go, reward_to_go_loss, td_errors, value_loss,
)
from pgjax.core.natural import (
    categorical_kl, diag_gaussian_kl, empirical_fvp, explicit_empirical_fisher, explicit_kl_fisher,
    gauss_newton_kl_fvp, kl_fvp, mean_kl, natural_gradient, pinv_natural_gradient, trpo_step, trust_region_step,
)
from pgjax.core.networks import mlp_apply, mlp_init, value_apply, value_init
from pgjax.core.normalize import RunningStats, normalized_policy
from pgjax.core.policies import (
    Policy, categorical_mlp_policy, clip_to_box, entropy_estimate, gaussian_mlp_policy, gibbs_policy,
    linear_gaussian_policy, log_prob_and_entropy, tanh_to_box,
)

__all__ = [
    "checks", "estimators", "natural", "networks", "normalize", "policies",
    # estimators
    "reward_to_go", "episode_returns", "discount_weights", "policy_gradient_loss", "reinforce_loss",
    "reward_to_go_loss", "baseline_loss", "batch_mean_baseline", "eligibility_trace_loss",
    "eligibility_trace_gradient", "td_errors", "gae_advantages", "actor_critic_loss", "q_actor_critic_loss",
    "value_loss", "ppo_clip_loss",
    # natural gradient
    "categorical_kl", "diag_gaussian_kl", "mean_kl", "empirical_fvp", "kl_fvp", "gauss_newton_kl_fvp",
    "explicit_empirical_fisher", "explicit_kl_fisher", "pinv_natural_gradient", "natural_gradient",
    "trust_region_step", "trpo_step",
    # policies and networks
    "Policy", "gibbs_policy", "categorical_mlp_policy", "gaussian_mlp_policy", "linear_gaussian_policy",
    "log_prob_and_entropy", "entropy_estimate", "clip_to_box", "tanh_to_box",
    "mlp_init", "mlp_apply", "value_init", "value_apply", "RunningStats", "normalized_policy",
]
