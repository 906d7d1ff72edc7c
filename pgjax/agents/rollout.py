"""Rollout: a ``lax.scan`` over time of a ``jax.vmap``-batched env and policy, recorded time-major.

The env is an unbatched Brax-protocol env wrapped by ``pgjax.envs.wrap_for_training`` (so its
state carries ``info["truncation"]`` and ``info["next_obs"]``); the batch comes from ``jax.vmap``.
"""
from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

from pgjax.core import checks as ck
from pgjax.core.policies import Policy, clip_to_box  # noqa: F401  (clip_to_box: re-exported, public name)


class Trajectory(NamedTuple):
    """One batch of experience, every leaf time-major ``[T, B, ...]``.

    obs         observation s_t the action was chosen in (array or dict pytree)
    action      a_t as sampled (before any clipping to the env's action box)
    reward      r_t
    log_prob    log π_old(a_t|s_t) at collection time (for importance ratios / KL)
    terminated  1.0 if s_{t+1} is terminal (no bootstrap)
    truncated   1.0 if the episode was cut by the time limit after this step (bootstrap from next_obs)
    next_obs    the true s_{t+1}, before any auto-reset (what truncation bootstraps from)
    time        the step index of s_t within its episode (for time-dependent baselines)
    """
    obs: Any
    action: jax.Array
    reward: jax.Array
    log_prob: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    next_obs: Any
    time: jax.Array

    @property
    def done(self) -> jax.Array:
        """1.0 where an episode ended after step t, by termination or truncation."""
        return jnp.maximum(self.terminated, self.truncated)


def reset(env, key: jax.Array, num_envs: int):
    """Reset ``num_envs`` copies of ``env`` with independent keys; returns the batched ``State``."""
    ck.python_int("reset", "num_envs", num_envs)
    return jax.vmap(env.reset)(jax.random.split(key, num_envs))


def rollout(env, policy: Policy, params, env_state, key: jax.Array, num_steps: int,
            action_to_env: Optional[Callable] = None):
    """Run ``num_steps`` of the batched env under ``policy``; returns ``(env_state, Trajectory)``.

    ``env_state`` is a batched ``State`` (from ``reset``); ``action_to_env`` maps the sampled action
    to what the env receives (e.g. ``clip_to_box`` for Brax control); default identity.
    """
    act = action_to_env or (lambda a: a)

    def one_env(state, k):
        action = policy.sample(params, state.obs, k)
        logp = policy.log_prob(params, state.obs, action)
        nstate = env.step(state, act(action))
        trunc = nstate.info["truncation"].astype(jnp.float32)
        done = nstate.done.astype(jnp.float32)
        t = state.info["steps"]
        t = jnp.where(state.done > 0, 0.0, t).astype(jnp.int32)  # the wrapper zeroes it lazily
        rec = (state.obs, action, nstate.reward.astype(jnp.float32), logp,
               done * (1.0 - trunc), trunc, nstate.info["next_obs"], t)
        return nstate, rec

    batched = jax.vmap(one_env)

    def body(state, k):
        keys = jax.random.split(k, state.reward.shape[0])
        nstate, rec = batched(state, keys)
        return nstate, Trajectory(*rec)

    return jax.lax.scan(body, env_state, jax.random.split(key, num_steps))


def _eval_step(env, policy: Policy, params, act, deterministic: bool, key: jax.Array):
    """One step of evaluation over a batch, accumulating first-episode return and length."""
    def step(carry, t):
        state, ret, length, alive = carry
        if deterministic:
            action = jax.vmap(policy.mode, in_axes=(None, 0))(params, state.obs)
        else:
            keys = jax.random.split(jax.random.fold_in(key, t), ret.shape[0])
            action = jax.vmap(policy.sample, in_axes=(None, 0, 0))(params, state.obs, keys)
        nstate = jax.vmap(env.step)(state, act(action))
        ret = ret + alive * nstate.reward
        length = length + alive
        # A non-finite action, observation or reward is a failure, never a success: the episode's
        # return becomes NaN and the episode ends (NaN physics never triggers termination itself).
        # A discrete action from NaN logits is a valid index, so the distribution is checked too.
        dist = jax.vmap(policy.dist, in_axes=(None, 0))(params, state.obs)
        broken = (alive > 0) & ~(_finite_rows(action) & _finite_rows(dist) & _finite_rows(nstate.obs)
                                 & jnp.isfinite(nstate.reward))
        ret = jnp.where(broken, jnp.nan, ret)
        alive = alive * (1.0 - nstate.done.astype(jnp.float32)) * (1.0 - broken)
        return (nstate, ret, length, alive), None
    return step


def _finite_rows(tree) -> jax.Array:
    """``[B]``: every float entry of env b's leaves of ``tree`` is finite."""
    leaves = [x for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)]
    ok = [jnp.all(jnp.isfinite(x.reshape(x.shape[0], -1)), axis=1) for x in leaves]
    return functools.reduce(jnp.logical_and, ok) if ok else True


def _eval_start(env, key, num_envs, deterministic):
    k_reset, k_act = jax.random.split(key)
    state = reset(env, key if deterministic else k_reset, num_envs)
    zeros = jnp.zeros((num_envs,), jnp.float32)
    return (state, zeros, zeros, jnp.ones_like(zeros)), k_act


def evaluate(env, policy: Policy, params, key: jax.Array, num_envs: int, num_steps: int,
             action_to_env: Optional[Callable] = None, deterministic: bool = True) -> jax.Array:
    """Undiscounted return of each env's first episode under the deterministic policy (``policy.mode``).

    An episode that meets a non-finite action, policy distribution, observation or reward scores
    NaN (and ends there).

    Runs ``num_steps`` (≥ the episode length) from a fresh reset of ``num_envs`` separate eval envs;
    rewards after an env's first episode ends are ignored. ``deterministic=False`` samples actions
    from the policy instead (keys split from ``key``). Returns ``[num_envs]`` returns.
    """
    act = action_to_env or (lambda a: a)
    carry, k_act = _eval_start(env, key, num_envs, deterministic)
    step = _eval_step(env, policy, params, act, deterministic, k_act)
    (_, ret, _, _), _ = jax.lax.scan(step, carry, jnp.arange(num_steps))
    return ret


class Episodes(NamedTuple):
    """First-episode statistics of a batch of eval envs, each ``[num_envs]``."""
    returns: jax.Array   # undiscounted return
    lengths: jax.Array   # steps taken in the episode (≤ max_steps)
    ended: jax.Array     # 1.0 if the episode ended within max_steps (else it was cut there)


def evaluate_episodes(env, policy: Policy, params, key: jax.Array, num_envs: int, max_steps: int,
                      chunk: int = 1000, action_to_env: Optional[Callable] = None,
                      deterministic: bool = True) -> Episodes:
    """Play each of ``num_envs`` fresh eval envs until its first episode ends, or ``max_steps``.

    Steps in ``lax.scan`` chunks of ``chunk`` inside a ``lax.while_loop`` that stops once every
    episode has ended, so episodes of unknown and widely varying length (Tetris games with a good
    policy) cost no more than the longest one, rounded up to a chunk (so is ``max_steps``).
    Jittable; not differentiable (while_loop). Returns ``Episodes`` of ``[num_envs]`` arrays.
    """
    ck.python_int("evaluate_episodes", "max_steps", max_steps)
    ck.python_int("evaluate_episodes", "chunk", chunk)
    act = action_to_env or (lambda a: a)
    carry, k_act = _eval_start(env, key, num_envs, deterministic)
    step = _eval_step(env, policy, params, act, deterministic, k_act)
    num_chunks = -(-int(max_steps) // int(chunk))

    def cond(c):
        (_, _, _, alive), i = c
        return (i < num_chunks) & jnp.any(alive > 0)

    def body(c):
        inner, i = c
        inner, _ = jax.lax.scan(step, inner, i * chunk + jnp.arange(chunk))
        return inner, i + 1

    (_, ret, length, alive), _ = jax.lax.while_loop(cond, body, (carry, jnp.zeros((), jnp.int32)))
    return Episodes(ret, length, 1.0 - alive)
