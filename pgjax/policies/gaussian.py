"""Diagonal Gaussian policy: a ~ N(μ_θ(s), diag(exp(2·log_std))), μ an MLP, log_std state-independent.

``params = {"mean": mlp_params, "log_std": [action_size]}``; ``obs`` is one flat ``[obs_size]``.
Used for Brax's continuous actions (the rollout clips actions to the env's box; the log-prob is of
the unclipped sample, as in PureJaxRL and most PPO code).
"""
from __future__ import annotations

import math
from typing import Sequence

import chex
import jax
import jax.numpy as jnp

from pgjax.networks import mlp_apply, mlp_init

_LOG_2PI = math.log(2.0 * math.pi)  # a Python float: importing pgjax must not start a JAX backend


def init(key: jax.Array, obs_size: int, action_size: int, hidden: Sequence[int] = (64, 64),
         init_log_std: float = 0.0):
    """MLP mean ``[obs_size] -> [action_size]`` (small final layer) and a constant log-std."""
    return {"mean": mlp_init(key, (obs_size, *hidden, action_size), final_scale=0.01),
            "log_std": jnp.full((action_size,), init_log_std, jnp.float32)}


def dist(params, obs: jax.Array, bounded_mean: bool = False):
    """The distribution's parameters ``(mean [m], log_std [m])`` for one observation.

    ``bounded_mean`` puts the mean through tanh, keeping it inside Brax's [-1, 1] action box: an
    unbounded mean can drift past the clip, where every sample has the same effect and the
    gradient carries no signal back (seen as late collapses on inverted_pendulum).
    """
    chex.assert_rank(obs, 1)
    mean = mlp_apply(params["mean"], obs)
    return (jnp.tanh(mean) if bounded_mean else mean), params["log_std"]


def diag_gaussian_log_prob(mean, log_std, action) -> jax.Array:
    """log N(action; mean, diag(exp(log_std)²)) summed over action dims; scalar."""
    z = (action - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * _LOG_2PI)


def log_prob(params, obs: jax.Array, action: jax.Array, bounded_mean: bool = False) -> jax.Array:
    """log π(a|s) for one observation and action ``[m]``; scalar."""
    chex.assert_rank(action, 1)
    mean, log_std = dist(params, obs, bounded_mean)
    return diag_gaussian_log_prob(mean, log_std, action)


def sample(params, obs: jax.Array, key: jax.Array, bounded_mean: bool = False) -> jax.Array:
    """Draw a = μ(s) + σ ⊙ ε, ε ~ N(0, I); ``[m]``."""
    mean, log_std = dist(params, obs, bounded_mean)
    return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)


def entropy(params, obs: jax.Array) -> jax.Array:
    """H = Σ_i (log σ_i + ½ log 2πe); scalar (independent of obs)."""
    return jnp.sum(params["log_std"] + 0.5 * (_LOG_2PI + 1.0))


def mode(params, obs: jax.Array, bounded_mean: bool = False) -> jax.Array:
    """The mean action μ(s), the deterministic evaluation action."""
    return dist(params, obs, bounded_mean)[0]
