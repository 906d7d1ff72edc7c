"""Gibbs (Boltzmann) policy over per-action features: π(a|s) ∝ exp(θᵀ f(s,a)) (lecture §11.4).

All functions take ``theta [d]``, ``features [A, d]`` (row a is f(s, a)), an integer ``action``
and an optional boolean ``mask [A]`` (True = allowed). Masked actions get probability exactly 0
and contribute nothing to expectations; no NaNs appear as long as one action is allowed.
Arguments are checked at the door (``pgjax.core.checks``): ranks, d = len(θ), integer actions in range
and masks that allow some action (the values when concrete); integer θ/features are promoted.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from pgjax.core import checks as ck

_NEG = -1e30  # finite stand-in for -inf: keeps softmax/log-softmax free of NaNs and inf*0


def _check(fn, theta, features, mask):
    theta = ck.floating(fn, "theta", theta, rank=1)
    features = ck.floating(fn, "features", features, rank=2)
    ck.shape(fn, "features", features, (None, theta.shape[0]), f"[A, d] with d = len(theta) = {theta.shape[0]}")
    if mask is not None:
        mask = ck.mask(fn, "mask", mask, features.shape[0])
    return theta, features, mask


def _logits(theta, features, mask):
    z = features @ theta
    return z if mask is None else jnp.where(mask, z, _NEG)


def logits(theta: jax.Array, features: jax.Array, mask: jax.Array | None = None) -> jax.Array:
    """Masked logits θᵀf(s,a) for every action, ``[A]``; masked entries are a large negative number."""
    return _logits(*_check("gibbs.logits", theta, features, mask))


def probs(theta, features, mask=None) -> jax.Array:
    """π(·|s) as a ``[A]`` probability vector (Eq. 11.4.4's softmax)."""
    return jax.nn.softmax(_logits(*_check("gibbs.probs", theta, features, mask)))


def log_prob(theta: jax.Array, features: jax.Array, action, mask: jax.Array | None = None) -> jax.Array:
    """log π(a|s) = θᵀf(s,a) − log Σ_a' exp θᵀf(s,a') (§11.4); scalar. −1e30-ish if a is masked."""
    theta, features, mask = _check("gibbs.log_prob", theta, features, mask)
    action = ck.index("gibbs.log_prob", "action", action, features.shape[0])
    return jax.nn.log_softmax(_logits(theta, features, mask))[action]


def score(theta: jax.Array, features: jax.Array, action, mask: jax.Array | None = None) -> jax.Array:
    """Analytic score ∇θ log π(a|s) = f(s,a) − E_π[f(s,·)] (Eq. 11.4.4); ``[d]``."""
    theta, features, mask = _check("gibbs.score", theta, features, mask)
    action = ck.index("gibbs.score", "action", action, features.shape[0])
    p = jax.nn.softmax(_logits(theta, features, mask))
    if mask is not None:  # masked rows may hold garbage features; never let them into the mean
        features_for_mean = jnp.where(mask[:, None], features, 0.0)
    else:
        features_for_mean = features
    return features[action] - p @ features_for_mean


def sample(theta: jax.Array, features: jax.Array, key: jax.Array, mask: jax.Array | None = None) -> jax.Array:
    """Draw a ~ π(·|s); never returns a masked action. Returns an int32 scalar."""
    theta, features, mask = _check("gibbs.sample", theta, features, mask)
    key = ck.prng_key("gibbs.sample", "key", key)
    return jax.random.categorical(key, _logits(theta, features, mask)).astype(jnp.int32)


def entropy(theta: jax.Array, features: jax.Array, mask: jax.Array | None = None) -> jax.Array:
    """H(π(·|s)) = −Σ_a π log π over allowed actions; scalar."""
    logp = jax.nn.log_softmax(_logits(*_check("gibbs.entropy", theta, features, mask)))
    p = jnp.exp(logp)
    return -jnp.sum(jnp.where(p > 0, p * logp, 0.0))


def mode(theta, features, mask=None) -> jax.Array:
    """The most probable allowed action (the deterministic policy used for evaluation)."""
    return jnp.argmax(_logits(*_check("gibbs.mode", theta, features, mask))).astype(jnp.int32)


def init(num_features: int, scale: float = 0.0, key: jax.Array | None = None) -> jax.Array:
    """θ = 0 (uniform policy) or, with ``key``, N(0, scale²) entries; ``[d]``."""
    num_features = ck.python_int("gibbs.init", "num_features", num_features)
    if key is None:
        return jnp.zeros((num_features,), jnp.float32)
    key = ck.prng_key("gibbs.init", "key", key)
    return ck.positive("gibbs.init", "scale", scale, strict=False) * jax.random.normal(
        key, (num_features,), jnp.float32)
