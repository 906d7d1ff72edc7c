"""The training loop: ``make_train(config) -> train(key, hparams) -> (params, metrics)``.

One iteration = rollout → update → metrics; a run is a ``lax.scan`` over chunks of iterations
(each chunk ends with an evaluation of the deterministic policy on separate eval envs), so the
whole run jits end to end and ``jax.vmap(train)`` sweeps seeds — and, because every numeric
hyperparameter is a leaf of ``HParams`` passed to ``train``, hyperparameters too.

What varies between methods is passed in, never looked up by name inside the loop:
``config.objective`` (an ``pgjax.agents.objectives.Objective``: the estimator as a surrogate loss),
``config.optimizer`` (``(hp, total_updates, anneal_lr) -> optax.GradientTransformation``: Adam,
or the natural-gradient transforms of ``pgjax.agents.natural_updates`` partitioned with the critic's
Adam), ``config.optimizer_args`` (the per-batch extra args those transforms read) and
``config.update`` (a function building the update rule: ``gradient_update`` by default; APG's
pathwise rule plugs in here).

Observation normalisation (``config.normalize_obs``; flat float observations only) is pure state
in the run: ``Runner.obs_stats`` (a ``pgjax.core.normalize.RunningStats``; None when off). Each
iteration acts with the policy reading observations normalised by the stats of the *previous*
batches, merges the new batch's ``traj.obs`` into the stats, and then, before the update,
replaces ``traj.obs`` and ``traj.next_obs`` by their normalisation under the *updated* stats —
so the objective, the critic, the natural-gradient Fisher products and the optimiser all see
normalised observations without knowing it, and the network is trained on inputs scaled exactly
as the next rollout and the chunk's evaluation (which normalise with the same, current stats)
will present them. This is Brax's PPO order (update the normaliser, then the SGD on the new
stats); ``traj.log_prob`` stays the behaviour log-probability under the stats the actions were
drawn with, so PPO's ratio is against the true behaviour policy (it starts slightly off 1 when
the stats move). The checkpoint saves the stats with the rest of the ``Runner``; an exported
policy is ``pgjax.core.normalize.normalized_policy(config.policy, runner.obs_stats)``
(``make_train`` returns the final stats as ``metrics["obs_stats"]``).

Reward scaling: ``hp.reward_scale`` multiplies the rewards the update sees (returns, advantages,
critic targets); the reported returns (``train_return``, ``reward_per_step``, evaluation) are
the env's own.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
import optax

from pgjax.core import normalize
from pgjax.core.networks import value_init
from pgjax.agents.objectives import Objective, action_input, q_action_count, value_input
from pgjax.core.policies import Policy
from pgjax.agents.rollout import evaluate, reset, rollout


class HParams(NamedTuple):
    """Numeric hyperparameters: pytree leaves, so ``jax.vmap`` can sweep them."""
    lr: float = 3e-4
    gamma: float = 0.99
    lam: float = 0.95
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    clip_eps: float = 0.2
    max_grad_norm: float = 0.5
    max_kl: float = 0.01
    damping: float = 0.1
    fisher_beta: float = 0.2  # running-average weight β of the empirical Fisher (Eq. 11.10.11)
    npg_lambda: float = 0.5   # λ of the fixed-multiplier natural step Δθ = G̃⁻¹g / 2λ (Eq. 11.10.12)
    reward_scale: float = 1.0  # rewards are multiplied by it before the estimators (not in eval)
    q_baseline: float = 1.0    # q_actor_critic: policy weights Q_φ(s, a) − q_baseline · V_φ(s)
    discount_weighting: float = 0.0  # 1: step t's score term weighted by γᵗ (unbiased for J_γ); 0: the common form


class Bounds(NamedTuple):
    """A closed or open interval of numbers; ``x in bounds`` is False for NaN. ``str`` is how an error
    message states it (``> 0``, ``>= 0``, ``in (0, 1]``)."""
    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False

    def __contains__(self, x) -> bool:
        x = float(x)
        above = x > self.low if self.low_open else x >= self.low
        below = x < self.high if self.high_open else x <= self.high
        return above and below

    def __str__(self) -> str:
        if self.high == math.inf:
            return f"{'>' if self.low_open else '>='} {self.low:g}"
        return f"in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"


_POSITIVE, _NON_NEGATIVE, _UNIT = Bounds(0.0, low_open=True), Bounds(0.0), Bounds(0.0, 1.0)
HPARAM_BOUNDS = {
    "lr": _POSITIVE, "gamma": _UNIT, "lam": _UNIT, "ent_coef": _NON_NEGATIVE, "vf_coef": _NON_NEGATIVE,
    "clip_eps": _POSITIVE, "max_grad_norm": _POSITIVE, "max_kl": _POSITIVE, "damping": _NON_NEGATIVE,
    "fisher_beta": Bounds(0.0, 1.0, low_open=True), "npg_lambda": _POSITIVE, "reward_scale": _POSITIVE,
    "q_baseline": _UNIT, "discount_weighting": _UNIT}
"""The range of every ``HParams`` field: the one source of these checks (``validate_hparams`` here,
the settings rows of ``pgjax.registry.settings``, which this layer may not import)."""


def default_optimizer(hp: HParams, total_updates: int, anneal_lr: bool = False) -> optax.GradientTransformation:
    """Global-norm clipping then Adam at ``hp.lr``, optionally annealed linearly to 0 over the run.

    Built inside ``train`` so ``hp.lr`` may be a traced (swept) value.
    """
    lr = optax.linear_schedule(hp.lr, 0.0, total_updates) if anneal_lr else hp.lr
    return optax.chain(optax.clip_by_global_norm(hp.max_grad_norm), optax.adam(lr))


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Structure of a run (static). Numeric knobs live in ``hparams``.

    env               unbatched Brax-protocol env wrapped by ``pgjax.envs.wrap_for_training``
    policy            a ``pgjax.core.policies.Policy``
    objective         a ``pgjax.agents.objectives.Objective`` (the estimator)
    num_envs          parallel envs per seed (B); num_steps: rollout length per iteration (T)
    num_iterations    updates in the run; eval_every: iterations per chunk (one eval per chunk)
    episodic          reset all envs at the start of every rollout (Monte Carlo estimators)
    num_epochs, num_minibatches: passes and minibatches (split over envs) per rollout of the update's
                      steps (``gradient_update``: of the whole loss; ``natural_updates.natural_update``:
                      of the critic, after the policy's one step)
    optimizer         ``(hp, total_updates, anneal_lr) -> optax.GradientTransformation`` (one
                      optimiser for all params; ``pgjax.agents.natural_updates`` builds natural-gradient ones)
    optimizer_args    ``(policy, params, traj, extras, hp) -> dict`` of keyword args for
                      ``optimizer.update`` (e.g. a Fisher-vector product); None = no extra args
    update            ``config -> update rule`` (default ``gradient_update``)
    normalize_obs     normalise flat float observations by their running mean and variance
                      (``Runner.obs_stats``; see the module docstring). An update rule that
                      re-simulates instead of reading ``traj`` (``pgjax.agents.apg``) refuses it
    recipe            how ``pgjax.registry.presets.make_config`` built it (names and resolved settings;
                      ``config.json`` records it and ``presets.config_from_recipe`` rebuilds it)
    """
    env: Any
    policy: Policy
    objective: Objective
    obs_size: Optional[int] = None
    num_envs: int = 16
    num_steps: int = 128
    num_iterations: int = 100
    eval_every: int = 10
    eval_envs: int = 8
    eval_steps: int = 1000
    episodic: bool = False
    num_epochs: int = 1
    num_minibatches: int = 1
    value_hidden: tuple = (64, 64)
    action_to_env: Optional[Callable] = None
    anneal_lr: bool = False
    normalize_obs: bool = False
    optimizer: Callable[..., optax.GradientTransformation] = default_optimizer
    optimizer_args: Optional[Callable] = None
    update: Optional[Callable] = None
    hparams: HParams = HParams()
    recipe: Optional[dict] = None  # {"env", "method", "settings"} when built by pgjax.registry.presets


def validate(config: TrainConfig) -> None:
    """Reject bad configurations with a clear message before anything is traced or compiled."""
    def positive_int(name):
        v = getattr(config, name)
        if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")

    for name in ("num_envs", "num_steps", "num_iterations", "eval_every", "eval_envs",
                 "eval_steps", "num_epochs", "num_minibatches"):
        positive_int(name)
    if config.num_iterations % config.eval_every:
        raise ValueError(f"eval_every ({config.eval_every}) must divide num_iterations "
                         f"({config.num_iterations})")
    if config.num_envs % config.num_minibatches:
        raise ValueError(f"num_minibatches ({config.num_minibatches}) must divide num_envs "
                         f"({config.num_envs})")
    if config.objective.needs_episodes and not config.episodic:
        raise ValueError("this estimator uses whole-episode returns: set episodic=True "
                         "(rollouts then restart every iteration)")
    if not isinstance(config.policy, Policy):
        raise TypeError(f"policy must be a pgjax.core.policies.Policy, got {type(config.policy).__name__}")
    if not isinstance(config.objective, Objective):
        raise TypeError(f"objective must be a pgjax.agents.objectives.Objective, got "
                        f"{type(config.objective).__name__}")
    if config.normalize_obs:
        obs = jax.eval_shape(lambda k: config.env.reset(k).obs, jax.random.PRNGKey(0))
        if not hasattr(obs, "dtype") or not jnp.issubdtype(obs.dtype, jnp.floating) or obs.ndim != 1:
            raise ValueError("normalize_obs applies to flat float observations only; this env's "
                             f"observation is {jax.tree.map(lambda x: (x.shape, str(x.dtype)), obs)}")
    validate_hparams(config.hparams)


def validate_hparams(hp: HParams) -> None:
    """Every leaf of ``hp`` lies in its ``HPARAM_BOUNDS`` (checked on concrete values only: a traced,
    swept leaf is checked where the sweep is built). ``ValueError`` naming the field otherwise."""
    for name, bounds in HPARAM_BOUNDS.items():
        v = getattr(hp, name)
        if isinstance(v, jax.core.Tracer):
            continue
        concrete = np.asarray(v, np.float64)   # host values: no JAX computation (XLA's flags may not be set yet)
        if concrete.ndim == 0:
            if float(concrete) not in bounds:
                raise ValueError(f"{name} must be {bounds}, got {float(concrete)}")
        elif not all(x in bounds for x in concrete.ravel().tolist()):
            raise ValueError(f"every {name} in the sweep must be {bounds}, got {concrete}")


class Runner(NamedTuple):
    """Everything a run carries from one iteration to the next (a pytree: checkpointable)."""
    params: Any
    opt_state: Any
    env_state: Any
    key: jax.Array
    episode_return: jax.Array  # [B] running return of each env's current episode
    last_return: jax.Array     # mean return of the most recently completed episodes
    iteration: jax.Array
    obs_stats: Any = None      # normalize.RunningStats of the observations seen (normalize_obs), else None


def optimizer_metrics(opt_state) -> dict:
    """Diagnostics an optimiser keeps in its state: the entries of every ``metrics`` dict found on a
    node of ``opt_state`` (e.g. ``kl``, ``accepted``, ``step_fraction`` of the natural-gradient
    transforms in ``pgjax.agents.natural_updates``; optax transforms cannot return aux). ``{}`` for Adam."""
    has = lambda node: isinstance(getattr(node, "metrics", None), dict)
    out = {}
    for node in jax.tree.leaves(opt_state, is_leaf=has):
        if has(node):
            out.update(node.metrics)
    return out


def objective_step(objective, policy, optimizer_args=None):
    """One optimiser step on ``objective.loss``: ``step(params, opt_state, traj, extras, hp, optimizer,
    **flags) -> (params, opt_state, metrics)``. The optimiser gets ``flags`` and
    ``optimizer_args(policy, params, traj, extras, hp)`` as extra args; ``metrics`` are the loss's
    aux, ``loss``, ``grad_norm`` and ``optimizer_metrics`` after the step. Shared by
    ``gradient_update`` and ``pgjax.agents.natural_updates.natural_update``."""
    make_args = optimizer_args or (lambda *_: {})

    def step(params, opt_state, traj, extras, hp, optimizer, **flags):
        (loss, aux), grads = jax.value_and_grad(objective.loss, argnums=1, has_aux=True)(
            policy, params, traj, extras, hp)
        updates, opt_state = optimizer.update(grads, opt_state, params, **flags,
                                              **make_args(policy, params, traj, extras, hp))
        params = optax.apply_updates(params, updates)
        return params, opt_state, dict(aux, loss=loss, grad_norm=optax.tree.norm(grads),
                                       **optimizer_metrics(opt_state))

    return step


def gradient_update(config: TrainConfig):
    """The default update rule: ``num_epochs`` × ``num_minibatches`` optimiser steps on the objective.

    With ``config.optimizer_args`` each step calls ``optimizer.update(grads, opt_state, params,
    **optimizer_args(policy, params, minibatch, extras, hp))``; ``optimizer_metrics(opt_state)``
    joins the step's metrics.
    """
    obj, policy = config.objective, config.policy
    E, M = config.num_epochs, config.num_minibatches
    one_step = objective_step(obj, policy, config.optimizer_args)

    def update(params, opt_state, traj, hp, key, optimizer):
        extras = obj.prepare(policy, params, traj, hp)

        def step(carry, batch):
            params, opt_state, metrics = one_step(*carry, *batch, hp, optimizer)
            return (params, opt_state), metrics

        if E == 1 and M == 1:
            (params, opt_state), aux = step((params, opt_state), (traj, extras))
            return params, opt_state, aux
        (params, opt_state), aux = minibatch_epochs(step, (params, opt_state), (traj, extras), key, E, M)
        return params, opt_state, jax.tree.map(jnp.mean, aux)

    return update


def minibatch_epochs(step, carry, data, key, num_epochs: int, num_minibatches: int):
    """``num_epochs`` passes of ``step(carry, minibatch) -> (carry, aux)`` over ``data`` (leaves
    ``[T, B, ...]``), each pass over ``num_minibatches`` minibatches ``[T, B / M, ...]`` of envs drawn
    without replacement (a fresh permutation per pass, from ``key``); ``aux`` stacked ``[E, M]``."""
    B = jax.tree.leaves(data)[0].shape[1]

    def epoch(carry, k):
        perm = jax.random.permutation(k, B)
        split = lambda x: jnp.swapaxes(
            x[:, perm].reshape((x.shape[0], num_minibatches, B // num_minibatches) + x.shape[2:]), 0, 1)
        return jax.lax.scan(step, carry, jax.tree.map(split, data))

    return jax.lax.scan(epoch, carry, jax.random.split(key, num_epochs))


def _completed_returns(episode_return, reward, done):
    """Scan the batch's rewards, returning (running returns, sum and count of completed episodes)."""
    def body(ret, x):
        r, d = x
        ret = ret + r
        done_ret = jnp.sum(d * ret)
        return ret * (1.0 - d), (done_ret, jnp.sum(d))

    ret, (s, n) = jax.lax.scan(body, episode_return, (reward, done))
    return ret, jnp.sum(s), jnp.sum(n)


def eval_key(runner: Runner) -> jax.Array:
    """The key of the evaluation of ``runner``: the one rule behind every evaluation a run reports
    (each chunk's and the one before training), whichever driver runs it."""
    return jax.random.fold_in(runner.key, 7)


def make_stages(config: TrainConfig):
    """``(init(key, hp) -> Runner, train_chunk(runner, hp) -> (runner, iter_metrics),
    evaluate_runner(runner, key=None) -> [eval_envs] returns)``, all jittable."""
    validate(config)
    env, policy = config.env, config.policy
    build_update = config.update or gradient_update
    update = build_update(config)
    total_updates = config.num_iterations * config.num_epochs * config.num_minibatches
    make_optimizer = lambda hp: config.optimizer(hp, total_updates, config.anneal_lr)
    obs_example = jax.eval_shape(lambda k: env.reset(k).obs, jax.random.PRNGKey(0))
    obs_size = int(jax.eval_shape(value_input, obs_example).shape[0])
    if config.objective.q_critic:
        act_example = jax.eval_shape(lambda k, o: policy.sample(policy.init(k), o, k), jax.random.PRNGKey(0),
                                     obs_example)
        num_actions = q_action_count(policy, jax.eval_shape(policy.init, jax.random.PRNGKey(0)), obs_example)
        q_action_size = int(jax.eval_shape(lambda o, a: action_input(o, a, num_actions), obs_example,
                                           act_example).shape[0])

    def init(key, hp: HParams) -> Runner:
        k_pol, k_val, k_env, key = jax.random.split(key, 4)
        params = {"policy": policy.init(k_pol),
                  "value": value_init(k_val, obs_size, config.value_hidden)}
        if config.objective.q_critic:   # Q_φ(s, a) on [value input, action input]; its own key
            params["q"] = value_init(jax.random.fold_in(k_val, 1), obs_size + q_action_size, config.value_hidden)
        opt_state = make_optimizer(hp).init(params)
        env_state = reset(env, k_env, config.num_envs)
        zeros = jnp.zeros((config.num_envs,), jnp.float32)
        stats = normalize.init(obs_example) if config.normalize_obs else None
        return Runner(params, opt_state, env_state, key, zeros, jnp.zeros(()), jnp.zeros((), jnp.int32),
                      stats)

    def iteration(runner: Runner, hp: HParams):
        key, k_reset, k_roll, k_upd = jax.random.split(runner.key, 4)
        env_state, ep_ret = runner.env_state, runner.episode_return
        if config.episodic:
            env_state = reset(env, k_reset, config.num_envs)
            ep_ret = jnp.zeros_like(ep_ret)
        stats = runner.obs_stats
        env_state, traj = rollout(env, normalize.normalized_policy(policy, stats), runner.params["policy"],
                                  env_state, k_roll, config.num_steps, config.action_to_env)
        if config.normalize_obs:  # merge the batch first, then learn on the updated scaling
            stats = normalize.update(stats, traj.obs)
            norm = lambda o: normalize.normalize(stats, o)
            traj = traj._replace(obs=norm(traj.obs), next_obs=norm(traj.next_obs))
        learn = traj._replace(reward=traj.reward * hp.reward_scale)
        params, opt_state, aux = update(runner.params, runner.opt_state, learn, hp, k_upd,
                                        make_optimizer(hp))
        ep_ret, s, n = _completed_returns(ep_ret, traj.reward, traj.done)
        if config.episodic:  # unfinished episodes count with their partial return
            s, n = s + jnp.sum(ep_ret * (ep_ret != 0)), n + jnp.sum(ep_ret != 0)
        last = jnp.where(n > 0, s / jnp.maximum(n, 1.0), runner.last_return)
        metrics = dict(aux, train_return=last, reward_per_step=jnp.mean(traj.reward))
        return Runner(params, opt_state, env_state, key, ep_ret, last, runner.iteration + 1,
                      stats), metrics

    def train_chunk(runner: Runner, hp: HParams):
        return jax.lax.scan(lambda r, _: iteration(r, hp), runner, None, length=config.eval_every)

    def evaluate_runner(runner: Runner, key=None):
        """``[eval_envs]`` returns of the runner's deterministic policy (key: ``eval_key(runner)``)."""
        k_eval = eval_key(runner) if key is None else key
        return evaluate(env, normalize.normalized_policy(policy, runner.obs_stats),
                        runner.params["policy"], k_eval, config.eval_envs, config.eval_steps,
                        config.action_to_env)

    return init, train_chunk, evaluate_runner


def make_parts(config: TrainConfig):
    """``(init(key, hp) -> Runner, run_chunk(runner, hp) -> (runner, metrics))``, both jittable.

    ``run_chunk`` = ``eval_every`` iterations, then one evaluation (``metrics = {"iter": ...,
    "eval_return": [eval_envs]}``). ``make_train`` scans it; ``pgjax.runner.runs`` compiles the two halves
    of ``make_stages`` separately instead (one evaluation program serves every chunk and the
    step-0 evaluation)."""
    init, train_chunk, evaluate_runner = make_stages(config)

    def run_chunk(runner: Runner, hp: HParams):
        runner, metrics = train_chunk(runner, hp)
        return runner, {"iter": metrics, "eval_return": evaluate_runner(runner)}

    return init, run_chunk


def make_train(config: TrainConfig):
    """Build ``train(key, hparams=config.hparams) -> (params, metrics)`` for ``config``.

    ``metrics["iter"]`` holds per-iteration arrays ``[num_iterations]`` (loss, grad_norm,
    entropy, value_loss, train_return, ...); ``metrics["eval_return"]`` is
    ``[num_iterations // eval_every, eval_envs]``; with ``config.normalize_obs``,
    ``metrics["obs_stats"]`` holds the final ``RunningStats`` (the trained policy is
    ``normalize.normalized_policy(config.policy, metrics["obs_stats"])``). Pure and jittable;
    ``jax.vmap(train)`` over keys (and over ``HParams`` leaves) is a sweep.
    """
    init, run_chunk = make_parts(config)
    num_chunks = config.num_iterations // config.eval_every

    def train(key, hparams: Optional[HParams] = None):
        hp = config.hparams if hparams is None else hparams
        runner = init(key, hp)
        runner, metrics = jax.lax.scan(lambda r, _: run_chunk(r, hp), runner, None, length=num_chunks)
        metrics["iter"] = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), metrics["iter"])
        if config.normalize_obs:
            metrics["obs_stats"] = runner.obs_stats
        return runner.params, metrics

    return train


def seed_keys(seed: int, num_seeds: int) -> jax.Array:
    """``num_seeds`` independent keys derived from one integer seed (seed i ↔ keys[i])."""
    if num_seeds <= 0:
        raise ValueError(f"num_seeds must be positive, got {num_seeds}")
    return jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(seed), i))(jnp.arange(num_seeds))
