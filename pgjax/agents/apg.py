"""Analytic policy gradients (APG): ``jax.grad`` of the return of a differentiable rollout.

The model-based gradient of §11.3 (back-propagation through the dynamics, the "DDP paragraph"),
applied to a differentiable simulator (Brax/MJX, or pgjax's own envs) instead of a known model:

    ∇θ J ≈ ∇θ (1/(T·B)) Σ_b Σ_t γ^{t−start_b(t)} r(s_t, a_t),   a_t = μθ(s_t) + σθ ⊙ ε_t,

with the policy noise ε_t drawn once and held fixed (the reparameterisation trick), so the return
of each rollout is a deterministic, differentiable function of θ and reverse-mode autodiff through
``lax.scan`` gives its exact derivative (the pathwise gradient). Unlike the likelihood-ratio
estimators of ``pgjax.core.estimators`` it needs a reward that is a differentiable function of the state
and action; a reward that is constant while alive (Brax's ``inverted_pendulum``) has pathwise
gradient exactly 0, and the effect of θ on *when* an episode terminates is never seen (the done
flag is a step function). ``reward_fn`` lets an experiment supply a smooth reward for APG.

Long unrolls through unstable or contact dynamics give exploding or NaN gradients: the rule
offers truncation (``stop_gradient`` on the env state every ``truncation_length`` steps), global
norm clipping (by the loop's optimizer, ``optax.clip_by_global_norm(hp.max_grad_norm)``) and a
guard that skips a non-finite update and reports it (``aux["nonfinite_grad"] = 1``).

Degrave, Hermans, Dambre and wyffels (2019), "A differentiable physics engine for deep learning
in robotics"; Freeman et al. (2021), "Brax" (its APG trainer); Suh et al. (2022), "Do
differentiable simulators give better policy gradients?" (bias and variance of pathwise vs
likelihood-ratio gradients).
"""
from __future__ import annotations

from typing import Callable, Optional

import jax
import jax.numpy as jnp
import optax

from pgjax.core import checks as ck
from pgjax.envs import make, wrap_for_training
from pgjax.envs.differentiable import check_differentiable, differentiable
from pgjax.core.policies import entropy_estimate
from pgjax.agents.rollout import reset

RewardFn = Callable[[jax.Array, jax.Array, jax.Array, jax.Array], jax.Array]
"""``reward_fn(obs, action, next_obs, env_reward) -> scalar`` for one env and step."""


def make_env(name: str, episode_length: int = 1000, backend: str = "mjx", **kw):
    """``pgjax.envs.make`` for APG: the bare env made ``differentiable`` and then wrapped (time limit,
    next-obs record, auto-reset)."""
    return wrap_for_training(differentiable(make(name, backend=backend, wrap=False, **kw)),
                             episode_length)


def _check_options(fn, num_envs, num_steps, truncation_length):
    ck.python_int(fn, "num_envs", num_envs)
    ck.python_int(fn, "num_steps", num_steps)
    if truncation_length is not None:
        ck.python_int(fn, "truncation_length", truncation_length)


def _check_continuous(fn, policy):
    if policy.discrete:
        raise ValueError(f"{fn}: policy must be continuous and reparameterisable (a = mean + σ·ε), "
                         "got a discrete policy (use a likelihood-ratio objective instead)")


def _check_policy(fn, policy, env):
    _check_continuous(fn, policy)
    obs = jax.eval_shape(lambda k: env.reset(k).obs, jax.random.PRNGKey(0))
    params = jax.eval_shape(policy.init, jax.random.PRNGKey(0))
    out = jax.eval_shape(policy.dist, params, obs)
    if not (isinstance(out, tuple) and len(out) == 2 and out[0].shape == out[1].shape):
        raise ValueError(f"{fn}: policy.dist(params, obs) must return (mean [m], log_std [m]) "
                         f"(a Gaussian policy), got {out}")


def apg_rewards(env, policy, policy_params, key: jax.Array, num_envs: int, num_steps: int, gamma,
                *, action_to_env: Optional[Callable] = None, truncation_length: Optional[int] = None,
                deterministic: bool = False, reward_fn: Optional[RewardFn] = None):
    """Discounted rewards γ^{t−start} r_t ``[T, B]`` of a fresh differentiable rollout, and aux.

    §11.3 model-based gradient through the simulator: the output is a differentiable function of
    ``policy_params``. ``env``: an unbatched, wrapped env (``pgjax.envs.make`` / ``make_env``);
    ``num_envs`` (B) copies are reset with ``key`` and run ``num_steps`` (T) steps under
    a = μ + σ ⊙ ε (ε ~ N(0, I) fixed by ``key``: reparameterisation; ``deterministic``: a = μ).
    The discount restarts after every ``done``. ``truncation_length`` k: the gradient does not
    flow through the env state across steps k, 2k, … (Brax APG's truncation).
    ``reward_fn(obs, action, next_obs, env_reward)`` replaces the env reward (e.g. a smooth one);
    ``action_to_env`` is applied to the action the env receives. aux: ``entropy`` (mean H over
    the visited states), ``env_reward`` (mean env reward per step), ``done`` ``[T, B]``.
    """
    _check_options("apg_rewards", num_envs, num_steps, truncation_length)
    _check_continuous("apg_rewards", policy)
    check_differentiable(env)
    act = action_to_env or (lambda a: a)
    k_reset, k_noise = jax.random.split(key)
    state = reset(env, k_reset, num_envs)

    def one_env(state, disc, k):
        mean, log_std = policy.dist(policy_params, state.obs)
        if deterministic:
            action = mean
        else:
            action = mean + jnp.exp(log_std) * jax.random.normal(k, mean.shape, mean.dtype)
        nstate = env.step(state, act(action))
        env_r = jnp.asarray(nstate.reward, jnp.float32)
        next_obs = nstate.info.get("next_obs", nstate.obs)
        r = env_r if reward_fn is None else reward_fn(state.obs, action, next_obs, env_r)
        done = jax.lax.stop_gradient(jnp.asarray(nstate.done, jnp.float32))
        next_disc = jnp.where(done > 0, 1.0, disc * gamma)
        ent = entropy_estimate(policy, policy_params, state.obs, action)
        return nstate, next_disc, (disc * r, ent, env_r, done)

    batched = jax.vmap(one_env)

    def body(carry, x):
        state, disc = carry
        t, k = x
        nstate, disc, rec = batched(state, disc, jax.random.split(k, num_envs))
        if truncation_length is not None:
            cut = (t + 1) % truncation_length == 0
            nstate = jax.tree.map(lambda s: jnp.where(cut, jax.lax.stop_gradient(s), s), nstate)
        return (nstate, disc), rec

    disc0 = jnp.ones((num_envs,), jnp.float32)
    xs = (jnp.arange(num_steps), jax.random.split(k_noise, num_steps))
    _, (disc_r, ent, env_r, done) = jax.lax.scan(body, (state, disc0), xs)
    return disc_r, {"entropy": jnp.mean(ent), "env_reward": jnp.mean(env_r), "done": done}


def apg_loss(env, policy, policy_params, key: jax.Array, num_envs: int, num_steps: int, gamma,
             *, ent_coef=0.0, **kw):
    """Negative mean per-step discounted reward of a fresh differentiable rollout; ``(loss, aux)``.

    §11.3 model-based gradient through the simulator; ``jax.grad`` in ``policy_params`` is APG.
    ``loss = −mean_{t,b} γ^{t−start} r_{t,b} − ent_coef · mean H``: the division by T matches the
    per-step losses of ``pgjax.agents.objectives``, so E[loss] = −J_γ / T with J_γ the expected sum of
    the T (discounted) rewards. Arguments and ``kw`` (``action_to_env``, ``truncation_length``,
    ``deterministic``, ``reward_fn``) as ``apg_rewards``. aux: ``policy_loss``, ``entropy``,
    ``apg_return`` (mean discounted return per env over the T steps), ``env_reward``.
    """
    disc_r, aux = apg_rewards(env, policy, policy_params, key, num_envs, num_steps, gamma, **kw)
    policy_loss = -jnp.mean(disc_r)
    aux = {"policy_loss": policy_loss, "entropy": aux["entropy"], "env_reward": aux["env_reward"],
           "apg_return": jnp.mean(jnp.sum(disc_r, axis=0))}
    return policy_loss - ent_coef * aux["entropy"], aux


def tree_all_finite(tree) -> jax.Array:
    """Whether every leaf of ``tree`` is finite (a jit-safe boolean scalar)."""
    leaves = jax.tree.leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves])) if leaves else jnp.array(True)


def guarded_apply(grads, params, opt_state, optimizer: optax.GradientTransformation, ok=None):
    """One optimiser step that is skipped (params and opt_state unchanged) unless ``grads`` are finite.

    Returns ``(params, opt_state, skipped)`` with ``skipped`` 1.0 when the step was not taken.
    ``ok`` (optional boolean scalar) adds a further condition, e.g. a finite loss.
    """
    finite = tree_all_finite(grads) if ok is None else tree_all_finite(grads) & ok
    safe = jax.tree.map(lambda g: jnp.where(finite, g, jnp.zeros_like(g)), grads)
    updates, new_opt_state = optimizer.update(safe, opt_state, params)
    new_params = optax.apply_updates(params, updates)
    keep = lambda new, old: jnp.where(finite, new, old)
    return (jax.tree.map(keep, new_params, params), jax.tree.map(keep, new_opt_state, opt_state),
            1.0 - finite.astype(jnp.float32))


def apg_update(config, *, truncation_length: Optional[int] = None, deterministic: bool = False,
               reward_fn: Optional[RewardFn] = None):
    """APG as a ``pgjax.agents.train`` update rule ``update(params, opt_state, traj, hp, key, optimizer)``.

    §11.3 model-based gradient through the simulator (as Brax's APG). Use
    ``TrainConfig(update=apg_update)`` or ``functools.partial(apg_update, truncation_length=10,
    reward_fn=...)``. The rule receives no env states, so each call makes its own fresh
    differentiable rollout: ``config.num_envs`` envs reset with ``key``, ``config.num_steps``
    steps through ``config.env`` (``config.action_to_env`` applied), discount ``hp.gamma``,
    entropy bonus ``hp.ent_coef``, rewards (``reward_fn``'s if given) multiplied by
    ``hp.reward_scale``. The loop's own rollout ``traj`` is ignored (the loop uses it
    only for its ``train_return`` metrics, so APG costs ~2× the env steps); ``config.objective``
    (the loop requires one: any, e.g. ``OBJECTIVES["reward_to_go"]`` with ``episodic=True``),
    ``num_epochs`` and ``num_minibatches`` are not used: one gradient step per iteration. MJX
    envs must come from ``make_env`` (a plain one is rejected here, before tracing).
    The optimizer (the loop's; by default it clips the global norm to ``hp.max_grad_norm``) is
    applied only when the gradient and loss are finite; otherwise params and optimizer state are
    returned unchanged and ``aux["nonfinite_grad"]`` is 1. aux: ``loss``, ``grad_norm`` (raw,
    before clipping; non-finite when skipped), ``entropy``, ``policy_loss``, ``value_loss`` (0:
    no critic; the value params get zero gradients), ``nonfinite_grad``, ``apg_return``,
    ``env_reward``. ``config.normalize_obs`` is refused: the fresh rollout acts on raw
    observations and the rule receives no observation statistics.
    """
    _check_options("apg_update", config.num_envs, config.num_steps, truncation_length)
    if getattr(config, "normalize_obs", False):
        raise ValueError("apg_update: config.normalize_obs must be False (apg re-simulates from reset "
                         "and never reads the loop's normalised observations), got True")
    check_differentiable(config.env)
    _check_policy("apg_update", config.policy, config.env)
    env, policy = config.env, config.policy

    def loss_fn(params, key, hp):
        scaled = lambda o, a, no, r: hp.reward_scale * (r if reward_fn is None else reward_fn(o, a, no, r))
        return apg_loss(env, policy, params["policy"], key, config.num_envs, config.num_steps,
                        hp.gamma, action_to_env=config.action_to_env,
                        truncation_length=truncation_length, deterministic=deterministic,
                        reward_fn=scaled, ent_coef=hp.ent_coef)

    def update(params, opt_state, traj, hp, key, optimizer):
        del traj  # see the docstring: APG re-simulates from reset
        (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, key, hp)
        params, opt_state, skipped = guarded_apply(grads, params, opt_state, optimizer,
                                                   ok=jnp.isfinite(loss))
        aux = dict(aux, loss=loss, grad_norm=optax.tree.norm(grads),
                   value_loss=jnp.zeros(()), nonfinite_grad=skipped)
        return params, opt_state, aux

    return update
