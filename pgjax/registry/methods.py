"""The method table: one row per training method (estimator + update rule).

Each row holds the functions the training loop receives (objective, update rule, optimiser
factory) and what the edge needs to know about them: the settings it reads (an explicit set of
names of ``pgjax.registry.settings.SETTINGS``), which of them give the update's epochs and
minibatches, what it needs from the env, and its help text and lecture reference. ``pgjax list``,
the CLI's choices, the presets' validation and the README's method table all derive from
``METHODS``; the loop itself never sees a name.

Adding a method: write its objective (``pgjax.agents.objectives``) or update rule, then add one row
(or ``register`` it; docs/extending.md).
"""
from __future__ import annotations

from typing import Callable, Dict, FrozenSet, NamedTuple, Optional, Tuple

from pgjax import envs
from pgjax.agents import natural_updates
from pgjax.agents.apg import apg_update
from pgjax.agents.objectives import OBJECTIVES, Objective
from pgjax.agents.train import default_optimizer, gradient_update
from pgjax.registry.settings import SETTINGS

# what a method may need from the env (``pgjax.envs.EnvSpec``)
CONTINUOUS_ACTIONS = "continuous actions"
DIFFERENTIABLE = "differentiable dynamics"


class Method(NamedTuple):
    """One row of the method table.

    objective       a ``pgjax.agents.objectives.Objective`` (surrogate loss and its per-rollout prepare)
    help, lecture   one line for ``pgjax list``; the lecture equation / paper
    functions       the public functions behind it (the README's table)
    reads           the settings it reads (names in ``SETTINGS``); a run also reads the settings
                    every run and its env read (``settings.reads``), and refuses any other
    update          ``config -> update rule`` (``pgjax.agents.train.gradient_update`` for optax steps)
    optimizer       ``(hp, total_updates, anneal_lr) -> optax.GradientTransformation``
    optimizer_args  ``(policy, params, traj, extras, hp) -> dict`` of extra args of its update
                    (natural-gradient transforms: the batch's Fisher products, KL, surrogate)
    epochs_from     the two settings that give ``TrainConfig.num_epochs`` and ``num_minibatches``
                    (the update's minibatch steps: of the whole loss, or of npg/trpo's critic fit
                    after the policy's one step); () = one step per rollout
    needs           env capabilities it requires (``CONTINUOUS_ACTIONS``, ``DIFFERENTIABLE``)
    min_envs        the fewest envs per batch its estimator is defined for (a leave-one-out
                    baseline needs 2; ``pgjax diagnose`` refuses smaller N)
    not_diagnosed   why ``pgjax diagnose`` cannot measure its estimate ("" = it can: the update
                    steps on the objective's own gradient)
    why_not         ``{setting: reason}`` for a refused setting whose refusal needs a reason
    max_policy_params the most policy parameters its update can hold (a dense P×P matrix); a larger
                    policy is refused when the config is built
    """
    objective: Objective
    help: str
    lecture: str
    functions: str
    reads: FrozenSet[str]
    update: Callable = gradient_update
    optimizer: Callable = default_optimizer
    optimizer_args: Optional[Callable] = None
    epochs_from: Tuple[str, ...] = ()
    needs: FrozenSet[str] = frozenset()
    min_envs: int = 1
    not_diagnosed: str = ""
    why_not: Tuple[Tuple[str, str], ...] = ()
    max_policy_params: Optional[int] = None

    @property
    def episodic(self) -> bool:
        """Monte Carlo: every rollout restarts the envs and covers one episode per env."""
        return self.objective.needs_episodes

    @property
    def uses_critic(self) -> bool:
        return self.objective.uses_critic


# The settings groups the rows are written from (each row's ``reads`` is an explicit set).
SGD = frozenset({"lr", "max_grad_norm", "gamma", "ent_coef", "reward_scale", "anneal_lr"})  # optax-stepped
LOOP_OBS = frozenset({"normalize_obs"})   # learns on the loop's observations (apg re-simulates instead)
STEPS = frozenset({"num_steps"})          # rolls out num_steps per iteration (not Monte Carlo)
EPOCHS = frozenset({"num_epochs", "num_minibatches"})
CRITIC = frozenset({"hidden", "critic_hidden"})                 # a learned V(s) or Q(s, a)
CRITIC_LOSS = CRITIC | {"vf_coef"}                               # ... trained through the loss
CRITIC_FIT = frozenset({"critic_epochs", "critic_minibatches"})
W = frozenset({"discount_weighting"})     # estimators with per-step weights ψ_t (γᵗ-weighting applies)
NATURAL = frozenset({"max_kl", "damping"})
_NATURAL_NOT_DIAGNOSED = "preconditions gae's estimate (diagnose gae measures it)"

METHODS: Dict[str, Method] = {
    "reinforce": Method(
        OBJECTIVES["reinforce"], "REINFORCE, total return", "Eq. 11.4.3, Alg. 20",
        "`estimators.reinforce_loss`, `episode_returns`", SGD | LOOP_OBS),
    "reward_to_go": Method(
        OBJECTIVES["reward_to_go"], "REINFORCE with reward-to-go", "Eq. 11.5.1",
        "`estimators.reward_to_go`, `reward_to_go_loss`", SGD | LOOP_OBS | W),
    "baseline": Method(
        OBJECTIVES["baseline"], "reward-to-go minus a learned V(s) baseline", "Eq. 11.5.4",
        "`estimators.baseline_loss` with a learned V(s)", SGD | LOOP_OBS | CRITIC_LOSS | W),
    "time_baseline": Method(
        OBJECTIVES["time_baseline"], "reward-to-go minus a time-indexed leave-one-out batch baseline",
        "Eq. 11.5.4", "`estimators.baseline_loss` + `batch_mean_baseline`", SGD | LOOP_OBS | W, min_envs=2),
    "eligibility": Method(
        OBJECTIVES["eligibility"], "eligibility-trace REINFORCE", "Alg. 21",
        "`estimators.eligibility_trace_loss` / `eligibility_trace_gradient`", SGD | LOOP_OBS),
    "actor_critic": Method(
        OBJECTIVES["actor_critic"], "actor-critic with a TD(0) critic", "Eq. 11.8.8",
        "`estimators.actor_critic_loss` with TD(0) advantages", SGD | LOOP_OBS | STEPS | EPOCHS | CRITIC_LOSS | W,
        epochs_from=("num_epochs", "num_minibatches")),
    "gae": Method(
        OBJECTIVES["gae"], "GAE(γ, λ) actor-critic", "Eq. 11.8.8 + Schulman et al. 2016",
        "`estimators.gae_advantages` + `actor_critic_loss`",
        SGD | LOOP_OBS | STEPS | EPOCHS | CRITIC_LOSS | W | {"lam"}, epochs_from=("num_epochs", "num_minibatches")),
    "ppo": Method(
        OBJECTIVES["ppo"], "GAE actor-critic with PPO's clipped surrogate",
        "Schulman et al. 2017 (beyond the lecture)", "`estimators.ppo_clip_loss` on GAE advantages",
        SGD | LOOP_OBS | STEPS | EPOCHS | CRITIC_LOSS | W | {"lam", "clip_eps"},
        epochs_from=("num_epochs", "num_minibatches")),
    "q_actor_critic": Method(
        OBJECTIVES["q_actor_critic"], "actor-critic with a learned Q(s, a), TD targets through V, "
        "weights Q − q_baseline·V", "Eqs. 11.8.1–11.8.2 (the policy gradient theorem with Q_φ)",
        "`objectives.q_values`, `action_input`",
        SGD | LOOP_OBS | STEPS | EPOCHS | CRITIC_LOSS | W | {"q_baseline"},
        epochs_from=("num_epochs", "num_minibatches")),
    "q_actor_critic_mc": Method(
        OBJECTIVES["q_actor_critic_mc"], "actor-critic with a learned Q(s, a) on Monte Carlo "
        "returns-to-go, weights Q − q_baseline·V", "Eqs. 11.8.1–11.8.2",
        "`objectives.q_values`, `action_input`", SGD | LOOP_OBS | CRITIC_LOSS | W | {"q_baseline"}),
    "npg": Method(
        OBJECTIVES["gae"], "natural policy gradient on GAE advantages, KL-normalised step",
        "Eqs. 11.10.7–11.10.12", "`natural_updates.natural_policy_gradient`, "
        "`natural.gauss_newton_kl_fvp`, `natural_gradient`, `trust_region_step`, `natural_update`",
        SGD | STEPS | CRITIC_LOSS | CRITIC_FIT | NATURAL | W | {"lam"}, optimizer=natural_updates.npg_optimizer,
        optimizer_args=natural_updates.natural_optimizer_args, update=natural_updates.natural_update,
        epochs_from=("critic_epochs", "critic_minibatches"), not_diagnosed=_NATURAL_NOT_DIAGNOSED),
    "trpo": Method(
        OBJECTIVES["gae"], "TRPO: natural step + backtracking line search on surrogate and KL",
        "§11.10 + Schulman et al. 2015", "`natural_updates.trust_region_policy_gradient`, "
        "`natural.trpo_step`, `mean_kl`, `natural_updates.natural_update`",
        SGD | STEPS | CRITIC_LOSS | CRITIC_FIT | NATURAL | W | {"lam"},
        optimizer=natural_updates.trpo_optimizer, optimizer_args=natural_updates.natural_optimizer_args,
        update=natural_updates.natural_update, epochs_from=("critic_epochs", "critic_minibatches"),
        not_diagnosed=_NATURAL_NOT_DIAGNOSED),
    "npg_empirical": Method(
        OBJECTIVES["time_baseline"], "the lecture's NPG: running-average empirical Fisher, "
        "KL-normalised step, on baselined reward-to-go", "Eqs. 11.10.11–11.10.12",
        "`natural_updates.empirical_natural_gradient`, `empirical_npg_optimizer`",
        SGD | LOOP_OBS | NATURAL | W | {"fisher_beta"}, optimizer=natural_updates.empirical_npg_optimizer,
        optimizer_args=natural_updates.empirical_npg_optimizer_args, min_envs=2,
        max_policy_params=natural_updates.DENSE_FISHER_MAX_PARAMS),
    "apg": Method(  # the objective only shapes the loop's own rollout (metrics); apg re-simulates
        OBJECTIVES["gae"], "analytic policy gradient through the differentiable env",
        "§11.3 (back-propagation through the dynamics)", "`apg.apg_update`, `apg_loss`", SGD | STEPS | CRITIC,
        update=apg_update, needs=frozenset({CONTINUOUS_ACTIONS, DIFFERENTIABLE}),
        not_diagnosed="re-simulates its own gradient (not an objective's estimate)",
        why_not=(("normalize_obs", "it re-simulates from reset and never reads the loop's observations"),)),
}
"""The method table (see ``Method``)."""


def method(name: str) -> Method:
    """The row of ``name`` (``ValueError`` naming the valid methods otherwise)."""
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; valid methods: {', '.join(METHODS)}")
    return METHODS[name]


def refusal(method_name: str, env_name: str) -> Optional[str]:
    """Why ``method_name`` cannot train on ``env_name`` (one line), or None when it can."""
    m, e = method(method_name), envs.spec(env_name)
    if e.unavailable:
        return f"{env_name} cannot run under the pinned versions: {e.unavailable}"
    if CONTINUOUS_ACTIONS in m.needs and e.action_space != envs.CONTINUOUS:
        return (f"{method_name} needs continuous actions (a reparameterised Gaussian policy); "
                f"{env_name}'s actions are {e.action_space}")
    if DIFFERENTIABLE in m.needs and not e.differentiable:
        return f"{method_name} needs differentiable dynamics; {env_name}'s step is not differentiable"
    return None


def register(name: str, row: Method) -> Method:
    """Add ``row`` to the method table as ``name`` (research code's own methods; docs/extending.md).

    Refused (``ValueError``): a taken name, a ``reads`` naming an unknown setting, an ``epochs_from``
    that is not two settings the row reads, an unknown capability in ``needs``."""
    if name in METHODS:
        raise ValueError(f"cannot register method {name!r}: the name is taken")
    check_row(name, row)
    METHODS[name] = row
    return row


def check_row(name: str, row: Method) -> None:
    """``ValueError`` naming what is wrong with the row ``name`` (see ``register``)."""
    unknown = sorted(set(row.reads) - set(SETTINGS))
    if unknown:
        raise ValueError(f"method {name!r} reads unknown setting(s) {', '.join(unknown)}")
    if row.epochs_from and (len(row.epochs_from) != 2 or not set(row.epochs_from) <= set(row.reads)):
        raise ValueError(f"method {name!r}: epochs_from must be two settings it reads, got {row.epochs_from}")
    if not row.needs <= {CONTINUOUS_ACTIONS, DIFFERENTIABLE}:
        raise ValueError(f"method {name!r}: unknown needs {sorted(row.needs)}")
    if row.episodic == ("num_steps" in row.reads):
        raise ValueError(f"method {name!r}: a Monte Carlo objective rolls out whole episodes and reads no "
                         "num_steps; any other reads it")


def markdown_table() -> str:
    """The README's method table, generated from ``METHODS``."""
    rows = ["| `--method` | what | function(s) | lecture |", "|---|---|---|---|"]
    rows += [f"| `{n}` | {m.help} | {m.functions} | {m.lecture} |" for n, m in METHODS.items()]
    return "\n".join(rows)
