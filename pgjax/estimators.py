"""Policy-gradient estimators as single-sequence functions over ``[T]`` arrays (batch with ``jax.vmap``).

Every estimator comes in two forms: the per-step weights ψ_t (returns, reward-to-go, advantages),
and a *surrogate loss* ``−Σ_t log π(a_t|s_t) · stop_gradient(ψ_t)`` whose ``jax.grad`` with respect
to the policy parameters is the estimate (negated, so optimisers minimise). A loss over a batch is
the mean over sequences of the per-sequence loss, so its gradient is (1/N) Σ_i of Eq. 11.4.3-style
sums. Episode boundaries inside a sequence are given by ``done`` (terminated or truncated) flags;
``done[t] = 1`` means the episode ended after step t.

Which objective each estimator is unbiased for (tested in ``tests/test_estimators.py``):
* γ = 1, finite horizon: total-return REINFORCE (Eq. 11.4.3), reward-to-go (Eq. 11.5.1), any
  baseline that does not depend on a_t (Eq. 11.5.4), Alg. 21 (×T), GAE(λ=1) with exact V, and
  Q actor-critic with exact Q (Eq. 11.8.8) are all unbiased for ∇J.
* γ < 1: the common "discounted reward-to-go" Σ_t ∇log π_t G^γ_t is **not** the gradient of the
  discounted objective J_γ = E[Σ γᵗ r_t] (Nota & Thomas 2020, "Is the policy gradient a
  gradient?"); weighting each term by γᵗ (``discount_weights``) gives the unbiased estimator.
"""
from __future__ import annotations

from typing import Optional

import chex
import jax
import jax.numpy as jnp

Array = jax.Array


def _check_seq(**arrays):
    """Every argument is a rank-1 ``[T]`` array of the same length (names appear in the error)."""
    shapes = {}
    for name, x in arrays.items():
        if x is None:
            continue
        if jnp.ndim(x) != 1:
            raise ValueError(f"{name} must be a [T] sequence (rank 1), got shape {jnp.shape(x)}; "
                             "batch with jax.vmap")
        shapes[name] = jnp.shape(x)
    if len(set(shapes.values())) > 1:
        raise ValueError(f"sequence arguments must share one length [T], got {shapes}")


def _per_step_discount(discount, like: Array) -> Array:
    discount = jnp.asarray(discount, like.dtype)
    if discount.ndim == 0:
        return jnp.full_like(like, discount)
    _check_seq(discount=discount, rewards=like)
    return discount


def reward_to_go(rewards: Array, discount) -> Array:
    """Discounted reward-to-go G_t = Σ_{t'≥t} γ^{t'−t} r_{t'} (Eq. 11.5.1); ``[T]``.

    ``discount`` is a scalar γ or a ``[T]`` array γ_t (use γ·(1 − done_t) to stop at episode ends):
    G_t = r_t + γ_t G_{t+1}, G_T = 0.
    """
    _check_seq(rewards=rewards)
    disc = _per_step_discount(discount, rewards)

    def back(g_next, x):
        r, d = x
        g = r + d * g_next
        return g, g

    _, g = jax.lax.scan(back, jnp.zeros((), rewards.dtype), (rewards, disc), reverse=True)
    return g


def episode_returns(rewards: Array, done: Array, discount=1.0) -> Array:
    """Each step's total (discounted) episode return R(ξ) (§11.4), broadcast over its episode; ``[T]``.

    An episode starts at t = 0 or after a ``done``; R(ξ) = Σ_t γ^{t−start} r_t over that episode.
    """
    _check_seq(rewards=rewards, done=done)
    g = reward_to_go(rewards, discount * (1.0 - done))
    start = jnp.concatenate([jnp.ones((1,), done.dtype), done[:-1]])

    def fwd(r_prev, x):
        g_t, s_t = x
        r_t = jnp.where(s_t > 0, g_t, r_prev)
        return r_t, r_t

    _, r = jax.lax.scan(fwd, g[0], (g, start))
    return r


def discount_weights(time: Array, gamma) -> Array:
    """γᵗ with t the step index within the episode: the factor that makes discounted estimators unbiased
    for J_γ (Nota & Thomas 2020); ``[T]``."""
    _check_seq(time=time)
    return jnp.power(jnp.asarray(gamma, jnp.float32), time.astype(jnp.float32))


def policy_gradient_loss(log_probs: Array, weights: Array, step_weights: Optional[Array] = None) -> Array:
    """Surrogate −Σ_t log π(a_t|s_t) · sg(ψ_t) [· w_t]; ``jax.grad`` of it is −Σ_t ∇log π_t ψ_t w_t."""
    _check_seq(log_probs=log_probs, weights=weights, step_weights=step_weights)
    psi = jax.lax.stop_gradient(weights)
    if step_weights is not None:
        psi = psi * jax.lax.stop_gradient(step_weights)
    return -jnp.sum(log_probs * psi)


def reinforce_loss(log_probs: Array, rewards: Array, done: Array, discount=1.0) -> Array:
    """REINFORCE with the total return (Eq. 11.4.3, Alg. 20): −Σ_t log π_t · R(ξ)."""
    _check_seq(log_probs=log_probs, rewards=rewards, done=done)
    return policy_gradient_loss(log_probs, episode_returns(rewards, done, discount))


def reward_to_go_loss(log_probs: Array, rewards: Array, done: Array, discount=1.0,
                      step_weights: Optional[Array] = None) -> Array:
    """Reward-to-go REINFORCE (Eq. 11.5.1): −Σ_t log π_t · G_t (G restarts at episode ends)."""
    _check_seq(log_probs=log_probs, rewards=rewards, done=done)
    return policy_gradient_loss(log_probs, reward_to_go(rewards, discount * (1.0 - done)), step_weights)


def baseline_loss(log_probs: Array, rewards: Array, done: Array, baseline: Array, discount=1.0,
                  step_weights: Optional[Array] = None) -> Array:
    """Reward-to-go with a baseline b(s_t) (Eq. 11.5.4): −Σ_t log π_t · (G_t − b_t).

    ``baseline [T]`` may be a constant, a time-dependent mean (``batch_mean_baseline``) or a learned
    V(s_t); it must not depend on a_t (Eq. 11.5.2 then makes its expected contribution zero).
    """
    _check_seq(log_probs=log_probs, rewards=rewards, done=done, baseline=baseline)
    g = reward_to_go(rewards, discount * (1.0 - done))
    return policy_gradient_loss(log_probs, g - baseline, step_weights)


def batch_mean_baseline(returns: Array, leave_one_out: bool = True) -> Array:
    """Time-dependent baseline b_t = mean over the batch of the returns at step t, ``[N, T] -> [N, T]``.

    With ``leave_one_out`` each sequence's baseline excludes itself, so b is independent of that
    sequence's actions and the estimator stays exactly unbiased (the plain batch mean has O(1/N)
    bias). A *constant* baseline is this applied to ``returns`` averaged over t as well.
    """
    chex.assert_rank(returns, 2)
    n = returns.shape[0]
    total = jnp.sum(returns, axis=0, keepdims=True)
    if leave_one_out:
        if n < 2:
            raise ValueError("leave_one_out baseline needs at least 2 sequences")
        return (total - returns) / (n - 1)
    return jnp.broadcast_to(total / n, returns.shape)


def _trace_discounts(done: Array, gamma, like: Array) -> Array:
    """γ(1 − done_{t−1}) for t = 0..T−1 (done_{−1} = 0): the factor on e before adding step t's score."""
    prev = jnp.concatenate([jnp.zeros((1,), like.dtype), done[:-1].astype(like.dtype)])
    return gamma * (1.0 - prev)


def eligibility_trace_loss(log_probs: Array, rewards: Array, done: Array, gamma) -> Array:
    """Alg. 21 (REINFORCE with an eligibility trace) as a scan whose ``jax.grad`` is −Δ_T.

    e ← γ(1 − done_{t−1}) e + log π_t (a scalar trace of log-probs, restarted after each episode end;
    its gradient is Alg. 21's vector trace e ← γe + ∇log π_t by linearity) and
    Δ ← Δ + (r_t e − Δ)/(t+1), the running average counting over the whole sequence. T·Δ_T equals
    ``reward_to_go_loss`` with the same ``done`` and discount γ (the running average's 1/T).
    """
    _check_seq(log_probs=log_probs, rewards=rewards, done=done)
    rewards = jax.lax.stop_gradient(rewards)
    keep = _trace_discounts(done, gamma, log_probs)

    def fwd(carry, x):
        e, delta, t = carry
        lp, r, k = x
        e = k * e + lp
        delta = delta + (r * e - delta) / (t + 1.0)
        return (e, delta, t + 1.0), None

    zero = jnp.zeros((), log_probs.dtype)
    (_, delta, _), _ = jax.lax.scan(fwd, (zero, zero, zero), (log_probs, rewards, keep))
    return -delta


def eligibility_trace_gradient(scores, rewards: Array, done: Array, gamma):
    """Alg. 21 literally, on a pytree of scores with leading axis ``[T]``: returns Δ_T (a pytree).

    ``scores`` holds ∇θ log π(a_t|s_t) for each t; e ← γ(1 − done_{t−1}) e + score_t (the trace
    restarts after an episode end), Δ ← Δ + (r_t e − Δ)/(t+1) over the whole sequence.
    """
    _check_seq(rewards=rewards, done=done)
    zeros = jax.tree.map(lambda s: jnp.zeros_like(s[0]), scores)
    keep = _trace_discounts(done, gamma, rewards)

    def fwd(carry, x):
        e, delta, t = carry
        s, r, k = x
        e = jax.tree.map(lambda e_, s_: k * e_ + s_, e, s)
        delta = jax.tree.map(lambda d_, e_: d_ + (r * e_ - d_) / (t + 1.0), delta, e)
        return (e, delta, t + 1.0), None

    (_, delta, _), _ = jax.lax.scan(fwd, (zeros, zeros, jnp.zeros((), rewards.dtype)),
                                    (scores, rewards, keep))
    return delta


def td_errors(rewards: Array, values: Array, next_values: Array, terminated: Array, gamma) -> Array:
    """TD residuals δ_t = r_t + γ(1 − terminated_t) V(s_{t+1}) − V(s_t); ``[T]``."""
    _check_seq(rewards=rewards, values=values, next_values=next_values, terminated=terminated)
    return rewards + gamma * (1.0 - terminated) * next_values - values


def gae_advantages(rewards: Array, values: Array, next_values: Array, terminated: Array,
                   truncated: Array, gamma, lam) -> Array:
    """Generalised advantage estimates GAE(γ, λ) (Schulman et al. 2016), termination ≠ truncation; ``[T]``.

    ``next_values[t]`` is V of the true next state s_{t+1} (before any auto-reset):
    δ_t = r_t + γ(1 − terminated_t) next_values_t − values_t and
    A_t = δ_t + γλ(1 − terminated_t)(1 − truncated_t) A_{t+1}, A_T = 0 beyond the sequence.
    A truncated step still bootstraps from V(s_{t+1}); a terminated step does not. λ = 1 gives
    reward-to-go minus V (bootstrapped at the sequence end), λ = 0 the TD residual (the
    actor-critic advantage of Eq. 11.8.8).
    """
    _check_seq(rewards=rewards, values=values, next_values=next_values, terminated=terminated,
               truncated=truncated)
    delta = td_errors(rewards, values, next_values, terminated, gamma)
    # A_t = δ_t + c_t A_{t+1} is the reward-to-go recursion with δ as rewards and c as discounts
    return reward_to_go(delta, gamma * lam * (1.0 - terminated) * (1.0 - truncated))


def actor_critic_loss(log_probs: Array, advantages: Array, step_weights: Optional[Array] = None) -> Array:
    """Actor-critic surrogate with critic advantages A_φ(s_t, a_t) (Eq. 11.8.8): −Σ_t log π_t · sg(A_t)."""
    return policy_gradient_loss(log_probs, advantages, step_weights)


def q_actor_critic_loss(log_probs: Array, q_values: Array, baseline: Optional[Array] = None) -> Array:
    """Policy-gradient-theorem surrogate with a critic Q (Eq. 11.8.1/11.8.3): −Σ_t log π_t (Q_t − b_t)."""
    _check_seq(log_probs=log_probs, q_values=q_values, baseline=baseline)
    psi = q_values if baseline is None else q_values - baseline
    return policy_gradient_loss(log_probs, psi)


def value_loss(values: Array, targets: Array) -> Array:
    """Critic regression ½ Σ_t (V(s_t) − sg(target_t))²."""
    _check_seq(values=values, targets=targets)
    return 0.5 * jnp.sum(jnp.square(values - jax.lax.stop_gradient(targets)))


def ppo_clip_loss(log_probs: Array, old_log_probs: Array, advantages: Array, clip_eps) -> Array:
    """PPO's clipped surrogate (Schulman et al. 2017; beyond the lecture): −Σ_t min(ρA, clip(ρ)A)."""
    _check_seq(log_probs=log_probs, old_log_probs=old_log_probs, advantages=advantages)
    ratio = jnp.exp(log_probs - old_log_probs)
    adv = jax.lax.stop_gradient(advantages)
    return -jnp.sum(jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - clip_eps, 1 + clip_eps) * adv))
