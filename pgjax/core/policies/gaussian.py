"""Diagonal Gaussian policy: a ~ N(μ_θ(s), diag(exp(2·log_std))), μ an MLP, log_std state-independent.

``params = {"mean": mlp_params, "log_std": [action_size]}``; ``obs`` is one flat ``[obs_size]``.
Used for Brax's continuous actions (the rollout clips actions to the env's box; the log-prob is of
the unclipped sample, as in PureJaxRL and most PPO code).
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.core import checks as ck
from pgjax.core.networks import mlp_apply, mlp_init

_LOG_2PI = math.log(2.0 * math.pi)  # a Python float: importing pgjax must not start a JAX backend


def _log_std(fn, params):
    ck.layout(fn, "params", params, ("mean", "log_std"), "{'mean': mlp_params, 'log_std': [m]} (gaussian.init's)")
    return ck.floating(fn, "params['log_std']", params["log_std"], rank=1)


def _dist(fn, params, obs, bounded_mean):
    if not isinstance(bounded_mean, (bool, np.bool_)):
        raise TypeError(f"{fn}: bounded_mean must be a Python bool (static), got {type(bounded_mean).__name__}")
    log_std = _log_std(fn, params)
    obs = ck.mlp_input(fn, params["mean"], obs, "params['mean']")
    mean = mlp_apply(params["mean"], obs)
    ck.shape(fn, "params['log_std']", log_std, mean.shape, f"[m] = {list(mean.shape)} (the mean network's output)")
    return (jnp.tanh(mean) if bool(bounded_mean) else mean), log_std


def _action(fn, action, like):
    action = ck.floating(fn, "action", action, rank=1)
    ck.shape(fn, "action", action, like.shape, f"[m] = {list(like.shape)} (the action size)")
    return action


def _diag_log_prob(mean, log_std, action):
    z = (action - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * _LOG_2PI)


def init(key: jax.Array, obs_size: int, action_size: int, hidden: Sequence[int] = (64, 64),
         init_log_std: float = 0.0):
    """MLP mean ``[obs_size] -> [action_size]`` (small final layer) and a constant log-std."""
    ck.prng_key("gaussian.init", "key", key)
    ck.python_int("gaussian.init", "obs_size", obs_size)
    action_size = ck.python_int("gaussian.init", "action_size", action_size)
    ck.finite("gaussian.init", "init_log_std", init_log_std)
    return {"mean": mlp_init(key, (obs_size, *hidden, action_size), final_scale=0.01),
            "log_std": jnp.full((action_size,), init_log_std, jnp.float32)}


def dist(params, obs: jax.Array, bounded_mean: bool = False):
    """The distribution's parameters ``(mean [m], log_std [m])`` for one observation.

    ``bounded_mean`` puts the mean through tanh, keeping it inside Brax's [-1, 1] action box: an
    unbounded mean can drift past the clip, where every sample has the same effect and the
    gradient carries no signal back (seen as late collapses on inverted_pendulum).
    """
    return _dist("gaussian.dist", params, obs, bounded_mean)


def diag_gaussian_log_prob(mean, log_std, action) -> jax.Array:
    """log N(action; mean, diag(exp(log_std)²)) summed over action dims; scalar."""
    fn = "diag_gaussian_log_prob"
    mean = ck.floating(fn, "mean", mean, rank=1)
    log_std = ck.floating(fn, "log_std", log_std, shape=mean.shape)
    return _diag_log_prob(mean, log_std, _action(fn, action, mean))


def tanh_gaussian_log_prob(mean, log_std, action) -> jax.Array:
    """log-density of a = tanh(u), u ~ N(mean, diag(exp(log_std)²)), at ``action [m]`` in (-1, 1).

    Change of variables: log N(atanh a) − Σ_i log(1 − a_i²) (Haarnoja et al. 2018, Eq. 21).
    The tanh-squashed policies of pgjax record u, not a (``pgjax.core.policies.tanh_to_box``); this is
    the density of the action the env receives. Scalar."""
    fn = "tanh_gaussian_log_prob"
    mean = ck.floating(fn, "mean", mean, rank=1)
    log_std = ck.floating(fn, "log_std", log_std, shape=mean.shape)
    a = _action(fn, action, mean)
    return _diag_log_prob(mean, log_std, jnp.arctanh(a)) - jnp.sum(jnp.log1p(-jnp.square(a)))


def log_prob(params, obs: jax.Array, action: jax.Array, bounded_mean: bool = False) -> jax.Array:
    """log π(a|s) for one observation and action ``[m]``; scalar."""
    mean, log_std = _dist("gaussian.log_prob", params, obs, bounded_mean)
    return _diag_log_prob(mean, log_std, _action("gaussian.log_prob", action, mean))


def sample(params, obs: jax.Array, key: jax.Array, bounded_mean: bool = False) -> jax.Array:
    """Draw a = μ(s) + σ ⊙ ε, ε ~ N(0, I); ``[m]``."""
    mean, log_std = _dist("gaussian.sample", params, obs, bounded_mean)
    key = ck.prng_key("gaussian.sample", "key", key)
    return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)


def entropy(params, obs: jax.Array) -> jax.Array:
    """H = Σ_i (log σ_i + ½ log 2πe); scalar (independent of obs)."""
    return jnp.sum(_log_std("gaussian.entropy", params) + 0.5 * (_LOG_2PI + 1.0))


def _log1m_tanh_sq(x):
    """log(1 − tanh(x)²) = 2(log 2 − x − softplus(−2x)), finite for any |x|."""
    return 2.0 * (math.log(2.0) - x - jax.nn.softplus(-2.0 * x))


def _tanh_entropy_at(mean, log_std, u):
    std = jnp.exp(log_std)
    u = mean + std * jax.lax.stop_gradient((u - mean) / std)
    return jnp.sum(log_std + 0.5 * (_LOG_2PI + 1.0) + _log1m_tanh_sq(u))


def tanh_entropy(params, obs: jax.Array, action: jax.Array, bounded_mean: bool = False) -> jax.Array:
    """Entropy of a = tanh(u), u ~ N(μ(s), σ²), estimated at one recorded sample u = ``action [m]``.

    H[tanh(u)] = H[u] + E Σ_i log(1 − tanh(u_i)²) (change of variables; Haarnoja et al. 2018,
    App. C); the expectation is estimated at ũ = μ + σ ⊙ sg((u − μ)/σ), equal to u in value and
    differentiated as a reparameterised sample, so the bonus penalises saturating means. Unbiased,
    with its gradient, when u was drawn from the policy at ``params``. Scalar.
    """
    mean, log_std = _dist("gaussian.tanh_entropy", params, obs, bounded_mean)
    return _tanh_entropy_at(mean, log_std, _action("gaussian.tanh_entropy", action, mean))


def log_prob_tanh_entropy(params, obs: jax.Array, action: jax.Array, bounded_mean: bool = False) -> tuple:
    """``(log_prob, tanh_entropy)`` at one observation and recorded sample u ``[m]`` from one pass of
    the mean network (the training loss needs both; two calls would run it, and its backward
    pass, twice). Scalars."""
    fn = "gaussian.log_prob_tanh_entropy"
    mean, log_std = _dist(fn, params, obs, bounded_mean)
    u = _action(fn, action, mean)
    return _diag_log_prob(mean, log_std, u), _tanh_entropy_at(mean, log_std, u)


def mode(params, obs: jax.Array, bounded_mean: bool = False) -> jax.Array:
    """The mean action μ(s), the deterministic evaluation action."""
    return _dist("gaussian.mode", params, obs, bounded_mean)[0]
