"""Categorical policy with an MLP over observations: π(a|s) = softmax(MLP_θ(s))_a (discrete actions).

``params`` is an MLP pytree (``pgjax.core.networks``); ``obs`` is one flat observation ``[obs_size]``.
"""
from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp

from pgjax.core import checks as ck
from pgjax.core.networks import mlp_apply, mlp_init


def init(key: jax.Array, obs_size: int, num_actions: int, hidden: Sequence[int] = (64, 64)):
    """MLP params mapping ``[obs_size]`` to ``[num_actions]`` logits; near-uniform at init."""
    ck.prng_key("categorical.init", "key", key)
    ck.python_int("categorical.init", "obs_size", obs_size)
    ck.python_int("categorical.init", "num_actions", num_actions)
    return mlp_init(key, (obs_size, *hidden, num_actions), final_scale=0.01)


def logits(params, obs: jax.Array) -> jax.Array:
    """Unnormalised log-probabilities ``[A]`` for one observation ``[obs_size]``."""
    obs = ck.mlp_input("categorical.logits", params, obs)
    return mlp_apply(params, obs)


def log_prob(params, obs: jax.Array, action) -> jax.Array:
    """log π(a|s) for one observation and an integer action; scalar."""
    obs = ck.mlp_input("categorical.log_prob", params, obs)
    z = mlp_apply(params, obs)
    action = ck.index("categorical.log_prob", "action", action, z.shape[-1])
    return jax.nn.log_softmax(z)[action]


def sample(params, obs: jax.Array, key: jax.Array) -> jax.Array:
    """Draw a ~ π(·|s); int32 scalar."""
    obs = ck.mlp_input("categorical.sample", params, obs)
    key = ck.prng_key("categorical.sample", "key", key)
    return jax.random.categorical(key, mlp_apply(params, obs)).astype(jnp.int32)


def entropy(params, obs: jax.Array) -> jax.Array:
    """H(π(·|s)); scalar."""
    obs = ck.mlp_input("categorical.entropy", params, obs)
    logp = jax.nn.log_softmax(mlp_apply(params, obs))
    return -jnp.sum(jnp.exp(logp) * logp)


def log_prob_entropy(params, obs: jax.Array, action) -> tuple:
    """``(log_prob, entropy)`` from one pass of the network (the training loss needs both); scalars."""
    obs = ck.mlp_input("categorical.log_prob_entropy", params, obs)
    logp = jax.nn.log_softmax(mlp_apply(params, obs))
    action = ck.index("categorical.log_prob_entropy", "action", action, logp.shape[-1])
    return logp[action], -jnp.sum(jnp.exp(logp) * logp)


def mode(params, obs: jax.Array) -> jax.Array:
    """argmax_a π(a|s), the deterministic evaluation action."""
    obs = ck.mlp_input("categorical.mode", params, obs)
    return jnp.argmax(mlp_apply(params, obs)).astype(jnp.int32)
