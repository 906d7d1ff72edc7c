"""Linear-Gaussian policy u = K x + σ ⊙ ε, ε ~ N(0, I) (the LQR policy class, §11.3).

Sign convention throughout pgjax: **u = K x** (as in the lecture), so the LQR optimum is
K = −(R + BᵀVB)⁻¹BᵀVA. ``params = {"K": [m, n], "log_std": [m]}``; ``x`` is ``[n]``, ``u`` ``[m]``.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from pgjax.core import checks as ck
from pgjax.core.policies.gaussian import _diag_log_prob


def _params(fn, params):
    ck.layout(fn, "params", params, ("K", "log_std"), "{'K': [m, n], 'log_std': [m]} (linear_gaussian.init's)")
    K = ck.floating(fn, "params['K']", params["K"], rank=2)
    log_std = ck.floating(fn, "params['log_std']", params["log_std"], shape=(K.shape[0],))
    return K, log_std


def _dist(fn, params, x):
    K, log_std = _params(fn, params)
    x = ck.floating(fn, "x", x, rank=1)
    ck.shape(fn, "x", x, (K.shape[1],), f"[n] = [{K.shape[1]}] (K is {K.shape})")
    return K @ x, log_std


def init(K: jax.Array, sigma) -> dict:
    """Params from a gain ``K [m, n]`` (u = Kx) and a noise scale ``sigma`` (scalar or ``[m]``)."""
    K = ck.floating("linear_gaussian.init", "K", K, rank=2)
    sigma = ck.positive("linear_gaussian.init", "sigma", sigma, rank=(0, 1))
    sigma = jnp.asarray(sigma, K.dtype)
    if sigma.ndim == 1:
        ck.shape("linear_gaussian.init", "sigma", sigma, (K.shape[0],), f"a scalar or [m] = [{K.shape[0]}]")
    log_std = jnp.broadcast_to(jnp.log(sigma), (K.shape[0],))
    return {"K": K, "log_std": log_std}


def dist(params, x: jax.Array):
    """``(mean = K x [m], log_std [m])`` for one state ``x [n]``."""
    return _dist("linear_gaussian.dist", params, x)


def log_prob(params, x: jax.Array, u: jax.Array) -> jax.Array:
    """log N(u; Kx, diag σ²); scalar."""
    mean, log_std = _dist("linear_gaussian.log_prob", params, x)
    u = ck.floating("linear_gaussian.log_prob", "u", u, shape=mean.shape)
    return _diag_log_prob(mean, log_std, u)


def sample(params, x: jax.Array, key: jax.Array) -> jax.Array:
    """u = Kx + σ ⊙ ε; ``[m]``."""
    mean, log_std = _dist("linear_gaussian.sample", params, x)
    key = ck.prng_key("linear_gaussian.sample", "key", key)
    return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)


def entropy(params, x: jax.Array) -> jax.Array:
    """Differential entropy of the action noise; scalar."""
    _, log_std = _params("linear_gaussian.entropy", params)
    return jnp.sum(log_std + 0.5 * (jnp.log(2.0 * jnp.pi) + 1.0))


def mode(params, x: jax.Array) -> jax.Array:
    """The noiseless action Kx."""
    return _dist("linear_gaussian.mode", params, x)[0]
