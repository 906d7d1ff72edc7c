"""Policy families as pure functions, and the ``Policy`` bundle the rollout and training loop use.

Each module (``gibbs``, ``categorical``, ``gaussian``, ``linear_gaussian``) exposes pure
``log_prob / sample / entropy / mode`` functions; the score ∇θ log π is ``jax.grad`` of ``log_prob``
(and ``gibbs.score`` gives it analytically, Eq. 11.4.4).

A ``Policy`` bundles those functions with a uniform signature over one env observation (a flat
array, or for Gibbs policies the dict ``{"features": [A, d], "mask": [A]}``), so one rollout and
one training loop serve every family. ``dist`` returns the distribution parameters that
``pgjax.core.natural.kl_fvp`` expects: logits for discrete policies, ``(mean, log_std)`` for Gaussians.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp

from pgjax.core import checks as ck
from pgjax.core import networks
from pgjax.core.policies import categorical, gaussian, gibbs, linear_gaussian


class Policy(NamedTuple):
    """Pure functions of one policy family; ``init(key) -> params``, the rest ``(params, obs, ...)``."""
    init: Callable[[jax.Array], Any]
    log_prob: Callable[[Any, Any, Any], jax.Array]
    sample: Callable[[Any, Any, jax.Array], jax.Array]
    entropy: Callable[[Any, Any], jax.Array]
    mode: Callable[[Any, Any], jax.Array]
    dist: Callable[[Any, Any], Any]
    discrete: bool
    log_prob_entropy: Optional[Callable[[Any, Any, Any], tuple]] = None
    """Where the entropy needs the network: ``(params, obs, action) -> (log π(a|s), entropy)`` from
    one pass of it (the training loss needs both); the tanh-squashed Gaussian's entropy is an
    estimate at the recorded action. None: ``log_prob`` and ``entropy``."""


def log_prob_and_entropy(policy: Policy, params, obs, action) -> tuple:
    """``(log π(action|obs), entropy at obs)``: ``log_prob_entropy`` where set (one network pass),
    else ``log_prob`` and ``entropy``."""
    if policy.log_prob_entropy is None:
        return policy.log_prob(params, obs, action), policy.entropy(params, obs)
    return policy.log_prob_entropy(params, obs, action)


def entropy_estimate(policy: Policy, params, obs, action) -> jax.Array:
    """The policy's entropy at ``obs``, estimated at the recorded ``action`` where it has no closed
    form (``log_prob_and_entropy``'s second value; under jit the unused log-prob costs nothing)."""
    if policy.log_prob_entropy is None:
        return policy.entropy(params, obs)
    return policy.log_prob_entropy(params, obs, action)[1]


def clip_to_box(action):
    """Clip continuous actions to Brax's [-1, 1] box (the recorded action stays unclipped)."""
    return jnp.clip(action, -1.0, 1.0)


def tanh_to_box(u):
    """Squash a Gaussian sample u into Brax's (-1, 1) box, a = tanh(u) (the recorded action is u).

    The policy is then a tanh-squashed Gaussian (Haarnoja et al. 2018, App. C): its log-density
    is log N(u) − Σ log(1 − tanh(u)²), and the Jacobian term does not depend on the parameters, so
    likelihood ratios, score functions and KLs of the Gaussian over u are those of the squashed
    policy; the entropy is not (``gaussian.tanh_entropy`` estimates it at the recorded u)."""
    return jnp.tanh(u)


def gibbs_policy(num_features: int, feature_scale=None) -> Policy:
    """Gibbs policy over the obs dict ``{"features": [A, d], "mask": [A]}`` (mask optional).

    ``feature_scale [d]`` (optional) multiplies every feature row: π ∝ exp(θᵀ D f(s,a)), D = diag(scale).
    """
    m = lambda obs: obs.get("mask") if isinstance(obs, dict) else None
    if feature_scale is None:
        f = lambda obs: obs["features"]
    else:
        scale = ck.floating("gibbs_policy", "feature_scale", feature_scale,
                            shape=(num_features,)).astype(jnp.float32)
        f = lambda obs: obs["features"] * scale
    return Policy(
        init=lambda key: gibbs.init(num_features),
        log_prob=lambda th, obs, a: gibbs.log_prob(th, f(obs), a, m(obs)),
        sample=lambda th, obs, key: gibbs.sample(th, f(obs), key, m(obs)),
        entropy=lambda th, obs: gibbs.entropy(th, f(obs), m(obs)),
        mode=lambda th, obs: gibbs.mode(th, f(obs), m(obs)),
        dist=lambda th, obs: gibbs.logits(th, f(obs), m(obs)),
        discrete=True)


def categorical_mlp_policy(obs_size: int, num_actions: int, hidden: Sequence[int] = (64, 64)) -> Policy:
    """Categorical policy with an MLP over flat observations."""
    return Policy(
        init=lambda key: categorical.init(key, obs_size, num_actions, hidden),
        log_prob=categorical.log_prob, sample=categorical.sample, entropy=categorical.entropy,
        mode=categorical.mode, dist=categorical.logits, discrete=True,
        log_prob_entropy=categorical.log_prob_entropy)


def categorical_conv_policy(image_shape: Sequence[int], num_actions: int, channels: Sequence[int] = (16,),
                            hidden: Sequence[int] = (128,)) -> Policy:
    """Categorical policy whose logits come from a small conv net (``networks.conv_init``) over a flat
    observation holding one ``image_shape`` image (MinAtar's 10×10×C)."""
    shape = tuple(int(n) for n in image_shape)
    logits = lambda p, o: networks.conv_apply(p, o, shape)
    logp = lambda p, o: jax.nn.log_softmax(logits(p, o))
    ent = lambda lp: -jnp.sum(jnp.exp(lp) * lp)
    return Policy(
        init=lambda key: networks.conv_init(key, shape, channels, hidden, num_actions, final_scale=0.01),
        log_prob=lambda p, o, a: logp(p, o)[a],
        sample=lambda p, o, k: jax.random.categorical(k, logits(p, o)).astype(jnp.int32),
        entropy=lambda p, o: ent(logp(p, o)), mode=lambda p, o: jnp.argmax(logits(p, o)).astype(jnp.int32),
        dist=logits, discrete=True,
        log_prob_entropy=lambda p, o, a: (lambda lp: (lp[a], ent(lp)))(logp(p, o)))


def gaussian_mlp_policy(obs_size: int, action_size: int, hidden: Sequence[int] = (64, 64),
                        init_log_std: float = 0.0, bounded_mean: bool = False,
                        tanh_squashed: bool = False) -> Policy:
    """Diagonal Gaussian with MLP mean and learned state-independent log-std (Brax control).

    ``bounded_mean`` = tanh on the mean (see ``gaussian.dist``); ``tanh_squashed``: the env receives
    tanh of the sample (``tanh_to_box``), so the entropy is the squashed one's, ``gaussian.tanh_entropy``.
    """
    b = bounded_mean
    return Policy(
        init=lambda key: gaussian.init(key, obs_size, action_size, hidden, init_log_std),
        log_prob=lambda p, o, a: gaussian.log_prob(p, o, a, b),
        sample=lambda p, o, k: gaussian.sample(p, o, k, b), entropy=gaussian.entropy,
        mode=lambda p, o: gaussian.mode(p, o, b), dist=lambda p, o: gaussian.dist(p, o, b),
        discrete=False,
        log_prob_entropy=(lambda p, o, a: gaussian.log_prob_tanh_entropy(p, o, a, b)) if tanh_squashed else None)


def linear_gaussian_policy(K0, sigma) -> Policy:
    """u = Kx + σε starting from gain ``K0 [m, n]`` (u = Kx convention, as in the lecture)."""
    return Policy(
        init=lambda key: linear_gaussian.init(K0, sigma),
        log_prob=linear_gaussian.log_prob, sample=linear_gaussian.sample,
        entropy=linear_gaussian.entropy, mode=linear_gaussian.mode, dist=linear_gaussian.dist,
        discrete=False)


__all__ = ["Policy", "log_prob_and_entropy", "entropy_estimate", "clip_to_box", "tanh_to_box", "gibbs",
           "categorical", "gaussian", "linear_gaussian", "gibbs_policy", "categorical_mlp_policy",
           "categorical_conv_policy", "gaussian_mlp_policy", "linear_gaussian_policy"]
