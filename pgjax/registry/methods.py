"""The method table: one row per training method (estimator + update rule).

Each row holds the functions the training loop receives (objective, update rule, optimiser
factory) and what the edge needs to know about them: whether the method is episodic (Monte Carlo
returns over whole episodes), whether it takes several minibatch epochs per rollout, what it
needs from the env, which ``HParams`` leaves it reads, and its help text and lecture reference.
``pgjax list``, the CLI's choices, the presets' validation and the README's method table all
derive from ``METHODS``; the loop itself never sees a name.

Adding a method: write its objective (``pgjax.agents.objectives``) or update rule, then add one row.
"""
from __future__ import annotations

from typing import Callable, Dict, FrozenSet, NamedTuple, Optional, Tuple

from pgjax.agents import natural_updates as natural_train
from pgjax.agents.objectives import OBJECTIVES, Objective
from pgjax.agents.train import default_optimizer, gradient_update

# what a method may need from the env (``pgjax.envs.EnvSpec``)
CONTINUOUS_ACTIONS = "continuous actions"
DIFFERENTIABLE = "differentiable dynamics"


class Method(NamedTuple):
    """One row of the method table.

    objective       a ``pgjax.agents.objectives.Objective`` (surrogate loss and its per-rollout prepare)
    update          ``config -> update rule`` (``pgjax.agents.train.gradient_update`` for optax steps)
    optimizer       ``(hp, total_updates, anneal_lr) -> optax.GradientTransformation``
    optimizer_args  ``(policy, params, traj, extras, hp) -> dict`` of extra args of its update
                    (natural-gradient transforms: the batch's Fisher products, KL, surrogate)
    minibatched     reads ``num_epochs`` and ``num_minibatches`` (else one step per rollout)
    critic_fit      reads ``critic_epochs`` and ``critic_minibatches``: the critic's Adam steps
                    after the policy's one step per rollout (``natural_train.natural_update``)
    needs           env capabilities it requires (``CONTINUOUS_ACTIONS``, ``DIFFERENTIABLE``)
    knobs           the ``HParams`` fields it reads
    help, lecture   one line for ``pgjax list``; the lecture equation / paper
    functions       the public functions behind it (the README's table)
    """
    objective: Objective
    help: str
    lecture: str
    functions: str
    knobs: Tuple[str, ...]
    update: Callable = gradient_update
    optimizer: Callable = default_optimizer
    optimizer_args: Optional[Callable] = None
    minibatched: bool = False
    critic_fit: bool = False
    needs: FrozenSet[str] = frozenset()

    @property
    def episodic(self) -> bool:
        """Monte Carlo: every rollout restarts the envs and covers one episode per env."""
        return self.objective.needs_episodes

    @property
    def uses_critic(self) -> bool:
        return self.objective.uses_critic


_SGD = ("lr", "max_grad_norm", "gamma", "ent_coef", "reward_scale")   # every optax-stepped method
_CRITIC = ("vf_coef",)
_W = ("discount_weighting",)   # estimators with per-step weights ψ_t (γᵗ-weighting applies)


def _apg_update(config):
    from pgjax.agents.apg import apg_update
    return apg_update(config)


METHODS: Dict[str, Method] = {
    "reinforce": Method(
        OBJECTIVES["reinforce"], "REINFORCE, total return", "Eq. 11.4.3, Alg. 20",
        "`estimators.reinforce_loss`, `episode_returns`", _SGD),
    "reward_to_go": Method(
        OBJECTIVES["reward_to_go"], "REINFORCE with reward-to-go", "Eq. 11.5.1",
        "`estimators.reward_to_go`, `reward_to_go_loss`", _SGD + _W),
    "baseline": Method(
        OBJECTIVES["baseline"], "reward-to-go minus a learned V(s) baseline", "Eq. 11.5.4",
        "`estimators.baseline_loss` with a learned V(s)", _SGD + _CRITIC + _W),
    "time_baseline": Method(
        OBJECTIVES["time_baseline"], "reward-to-go minus a time-indexed leave-one-out batch baseline",
        "Eq. 11.5.4", "`estimators.baseline_loss` + `batch_mean_baseline`", _SGD + _W),
    "eligibility": Method(
        OBJECTIVES["eligibility"], "eligibility-trace REINFORCE", "Alg. 21",
        "`estimators.eligibility_trace_loss` / `eligibility_trace_gradient`", _SGD),
    "actor_critic": Method(
        OBJECTIVES["actor_critic"], "actor-critic with a TD(0) critic", "Eq. 11.8.8",
        "`estimators.actor_critic_loss` with TD(0) advantages", _SGD + _CRITIC + _W, minibatched=True),
    "gae": Method(
        OBJECTIVES["gae"], "GAE(γ, λ) actor-critic", "Eq. 11.8.8 + Schulman et al. 2016",
        "`estimators.gae_advantages` + `actor_critic_loss`", _SGD + _CRITIC + ("lam",) + _W,
        minibatched=True),
    "ppo": Method(
        OBJECTIVES["ppo"], "GAE actor-critic with PPO's clipped surrogate",
        "Schulman et al. 2017 (beyond the lecture)", "`estimators.ppo_clip_loss` on GAE advantages",
        _SGD + _CRITIC + ("lam", "clip_eps") + _W, minibatched=True),
    "q_actor_critic": Method(
        OBJECTIVES["q_actor_critic"], "actor-critic with a learned Q(s, a), TD targets through V, "
        "weights Q − q_baseline·V", "Eqs. 11.8.1–11.8.2 (the policy gradient theorem with Q_φ)",
        "`objectives.q_values`, `action_input`", _SGD + _CRITIC + ("q_baseline",) + _W, minibatched=True),
    "q_actor_critic_mc": Method(
        OBJECTIVES["q_actor_critic_mc"], "actor-critic with a learned Q(s, a) on Monte Carlo "
        "returns-to-go, weights Q − q_baseline·V", "Eqs. 11.8.1–11.8.2",
        "`objectives.q_values`, `action_input`", _SGD + _CRITIC + ("q_baseline",) + _W),
    "npg": Method(
        OBJECTIVES["gae"], "natural policy gradient on GAE advantages, KL-normalised step",
        "Eqs. 11.10.7–11.10.12", "`natural_train.natural_policy_gradient`, "
        "`natural.gauss_newton_kl_fvp`, `natural_gradient`, `trust_region_step`, `natural_update`",
        _SGD + _CRITIC + ("lam", "max_kl", "damping") + _W, optimizer=natural_train.npg_optimizer,
        optimizer_args=natural_train.natural_optimizer_args, update=natural_train.natural_update,
        critic_fit=True),
    "trpo": Method(
        OBJECTIVES["gae"], "TRPO: natural step + backtracking line search on surrogate and KL",
        "§11.10 + Schulman et al. 2015", "`natural_train.trust_region_policy_gradient`, "
        "`natural.trpo_step`, `mean_kl`, `natural_train.natural_update`",
        _SGD + _CRITIC + ("lam", "max_kl", "damping") + _W,
        optimizer=natural_train.trpo_optimizer, optimizer_args=natural_train.natural_optimizer_args,
        update=natural_train.natural_update, critic_fit=True),
    "npg_empirical": Method(
        OBJECTIVES["time_baseline"], "the lecture's NPG: running-average empirical Fisher, "
        "KL-normalised step, on baselined reward-to-go", "Eqs. 11.10.11–11.10.12",
        "`natural_train.empirical_natural_gradient`, `empirical_npg_optimizer`",
        _SGD + ("max_kl", "damping", "fisher_beta") + _W, optimizer=natural_train.empirical_npg_optimizer,
        optimizer_args=natural_train.empirical_npg_optimizer_args),
    "apg": Method(  # the objective only shapes the loop's own rollout (metrics); apg re-simulates
        OBJECTIVES["gae"], "analytic policy gradient through the differentiable env",
        "§11.3 (back-propagation through the dynamics)", "`apg.apg_update`, `apg_loss`", _SGD,
        update=_apg_update, needs=frozenset({CONTINUOUS_ACTIONS, DIFFERENTIABLE})),
}
"""The method table (see ``Method``)."""


def method(name: str) -> Method:
    """The row of ``name`` (``ValueError`` naming the valid methods otherwise)."""
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; valid methods: {', '.join(METHODS)}")
    return METHODS[name]


def refusal(method_name: str, env_name: str) -> Optional[str]:
    """Why ``method_name`` cannot train on ``env_name`` (one line), or None when it can."""
    from pgjax import envs
    m, e = method(method_name), envs.spec(env_name)
    if e.unavailable:
        return f"{env_name} cannot run under the pinned versions: {e.unavailable}"
    if CONTINUOUS_ACTIONS in m.needs and e.action_space != envs.CONTINUOUS:
        return (f"{method_name} needs continuous actions (a reparameterised Gaussian policy); "
                f"{env_name}'s actions are {e.action_space}")
    if DIFFERENTIABLE in m.needs and not e.differentiable:
        return f"{method_name} needs differentiable dynamics; {env_name}'s step is not differentiable"
    return None


def markdown_table() -> str:
    """The README's method table, generated from ``METHODS``."""
    rows = ["| `--method` | what | function(s) | lecture |", "|---|---|---|---|"]
    rows += [f"| `{n}` | {m.help} | {m.functions} | {m.lecture} |" for n, m in METHODS.items()]
    return "\n".join(rows)
