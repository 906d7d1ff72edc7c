"""pgjax.agents: a whole run as one pure function, ``make_train(config) -> train(key, hparams)``.

Rollout (a ``lax.scan`` of policy and ``env.step``), objectives (the estimators as surrogate
losses: ``Objective(prepare, loss)``), the update rules (optax, the natural-gradient transforms,
APG's pathwise rule) and the loop that composes them.
"""
from pgjax.agents import apg, natural_updates, objectives, rollout, train
from pgjax.agents.apg import apg_loss, apg_update
from pgjax.agents.natural_updates import (
    empirical_natural_gradient, empirical_npg_optimizer, natural_policy_gradient, npg_optimizer,
    trpo_optimizer, trust_region_policy_gradient, with_critic,
)
from pgjax.agents.objectives import OBJECTIVES, Objective
from pgjax.agents.rollout import Episodes, Trajectory, evaluate, evaluate_episodes
from pgjax.agents.train import (
    HParams, Runner, TrainConfig, default_optimizer, gradient_update, make_parts, make_stages, make_train,
    seed_keys,
)

__all__ = [
    "apg", "natural_updates", "objectives", "rollout", "train",
    "make_train", "make_stages", "make_parts", "HParams", "TrainConfig", "Runner", "seed_keys",
    "default_optimizer", "gradient_update", "Objective", "OBJECTIVES", "Trajectory", "Episodes", "evaluate",
    "evaluate_episodes", "natural_policy_gradient", "trust_region_policy_gradient", "empirical_natural_gradient",
    "npg_optimizer", "trpo_optimizer", "empirical_npg_optimizer", "with_critic", "apg_loss", "apg_update",
]
