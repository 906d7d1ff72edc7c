"""Running mean and variance of observations, as pure state: ``RunningStats(count, mean, m2)``.

``update(stats, batch)`` merges the statistics of a whole batch (leading batch axes, e.g. a
rollout's ``[T, B, obs]``) into the running ones with Chan, Golub and LeVeque's parallel update
(1979): for counts n_a, n_b, means μ_a, μ_b and sums of squared deviations M2_a, M2_b,

    n = n_a + n_b,   δ = μ_b − μ_a,   μ = μ_a + δ·n_b/n,   M2 = M2_a + M2_b + δ²·n_a·n_b/n,

the batch's own (μ_b, M2_b) computed in two passes. ``normalize(stats, x)`` is
(x − μ) / sqrt(M2/n + ε) (population variance, as Brax's and gym's normalisers), the identity
while ``count`` is 0. Everything is a pure function of arrays: jittable, vmappable over seeds (a
leading axis on every leaf), and a ``RunningStats`` is a pytree that a checkpoint saves as it is.
``normalized_policy(policy, stats)`` is ``policy`` reading normalised observations. How the
training loop carries and applies them (``Runner.obs_stats``; merged from each rollout batch
before the update, which sees the batch normalised with the merged stats; rollouts, evaluation
and a saved run's policy normalise with the current stats) is in ``pgjax.agents.train``'s docstring.

Flat float observation arrays only (``init`` refuses anything else): dict observations (the
Gibbs envs' ``{"features", "mask"}``) are never normalised — ``pgjax.agents.train`` refuses
``normalize_obs`` for them.

The count is float32: exact up to 2²⁴ samples and beyond that rounded (relative error ~1e-7),
which moves the weights n_b/n by as little, after the statistics have long settled.
Brax's ``brax.training.acme.running_statistics`` does the same job (a batched Welford update,
algebraically this one; tests/test_normalize.py compares them); pgjax keeps its own so that
this layer imports no flax/Brax and its state is three plain arrays.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from pgjax.core import checks as ck
from pgjax.core.policies import Policy

EPS = 1e-8
"""ε under the square root of ``normalize``: a constant observation dimension stays finite."""


class RunningStats(NamedTuple):
    """Running statistics of samples of shape ``mean.shape``."""
    count: jax.Array   # [] float32: samples seen
    mean: jax.Array    # [*shape]
    m2: jax.Array      # [*shape]: Σ (x − mean)² over the samples seen


def init(example) -> RunningStats:
    """Empty statistics (count 0) for samples shaped like ``example`` (an array or a
    ``jax.ShapeDtypeStruct`` of one observation, no batch axes)."""
    if isinstance(example, (dict, list, tuple)) or not hasattr(example, "shape"):
        raise TypeError("normalize.init: example must be a flat float array observation (observation "
                        f"normalisation applies to those only), got {type(example).__name__}")
    if not jnp.issubdtype(example.dtype, jnp.floating):
        raise TypeError(f"normalize.init: example must be a float observation, got dtype {example.dtype}")
    zeros = jnp.zeros(example.shape, jnp.float32)
    return RunningStats(jnp.zeros((), jnp.float32), zeros, zeros)


def batch_stats(batch: jax.Array, sample_ndim: int) -> RunningStats:
    """The statistics of ``batch`` alone: every axis before its last ``sample_ndim`` is a batch axis."""
    batch = jnp.asarray(batch, jnp.float32)
    lead = batch.ndim - sample_ndim
    n = math.prod(batch.shape[:lead])
    if n == 0:   # an empty batch: count 0 (its mean would be NaN)
        zeros = jnp.zeros(batch.shape[lead:], jnp.float32)
        return RunningStats(jnp.zeros((), jnp.float32), zeros, zeros)
    axes = tuple(range(lead))
    mean = jnp.mean(batch, axis=axes)
    m2 = jnp.sum(jnp.square(batch - mean), axis=axes)
    return RunningStats(jnp.asarray(n, jnp.float32), mean, m2)


def merge(a: RunningStats, b: RunningStats) -> RunningStats:
    """Chan et al.'s parallel combination: the statistics of the union of a's and b's samples."""
    n = a.count + b.count
    safe_n = jnp.maximum(n, 1.0)   # both empty: δ·0 = 0, nothing moves
    delta = b.mean - a.mean
    mean = a.mean + delta * (b.count / safe_n)
    m2 = a.m2 + b.m2 + jnp.square(delta) * (a.count * b.count / safe_n)
    return RunningStats(n, mean, m2)


def update(stats: RunningStats, batch: jax.Array) -> RunningStats:
    """``stats`` with the samples of ``batch`` (leading batch axes, e.g. ``[T, B, obs]``) merged in."""
    k = stats.mean.ndim
    ck.shape("normalize.update", "batch", batch, (...,) + tuple(stats.mean.shape),
             f"[..., {', '.join(map(str, stats.mean.shape))}] (ending in the sample shape of stats)")
    return merge(stats, batch_stats(batch, k))


def variance(stats: RunningStats) -> jax.Array:
    """Population variance M2 / count (1 while count is 0)."""
    return jnp.where(stats.count > 0, stats.m2 / jnp.maximum(stats.count, 1.0), 1.0)


def normalize(stats: RunningStats, x: jax.Array, eps: float = EPS) -> jax.Array:
    """(x − mean) / sqrt(variance + eps); any leading batch axes of ``x`` broadcast."""
    return (x - stats.mean) / jnp.sqrt(variance(stats) + eps)


def normalized_policy(policy: Policy, stats) -> Policy:
    """``policy`` applied to ``normalize(stats, obs)``; ``stats`` None: ``policy`` itself.

    The stats are closed over, so build it where they are known (inside the jitted step, or
    from a checkpoint's ``Runner.obs_stats``); params are the inner policy's, unchanged."""
    if stats is None:
        return policy
    f = lambda obs: normalize(stats, obs)
    return Policy(
        init=policy.init,
        log_prob=lambda p, o, a: policy.log_prob(p, f(o), a),
        sample=lambda p, o, k: policy.sample(p, f(o), k),
        entropy=lambda p, o: policy.entropy(p, f(o)),
        mode=lambda p, o: policy.mode(p, f(o)),
        dist=lambda p, o: policy.dist(p, f(o)),
        discrete=policy.discrete,
        log_prob_entropy=None if policy.log_prob_entropy is None
        else (lambda p, o, a: policy.log_prob_entropy(p, f(o), a)))


__all__ = ["RunningStats", "init", "batch_stats", "merge", "update", "variance", "normalize",
           "normalized_policy", "EPS"]
