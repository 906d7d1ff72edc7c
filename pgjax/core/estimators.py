"""Policy-gradient estimators as single-sequence functions over ``[T]`` arrays (batch with ``jax.vmap``).

Every estimator comes in two forms: the per-step weights ψ_t (returns, reward-to-go, advantages),
and a *surrogate loss* ``−Σ_t log π(a_t|s_t) · stop_gradient(ψ_t)`` whose ``jax.grad`` with respect
to the policy parameters is the estimate (negated, so optimisers minimise). A loss over a batch is
the mean over sequences of the per-sequence loss, so its gradient is (1/N) Σ_i of Eq. 11.4.3-style
sums. Episode boundaries inside a sequence are given by ``done`` (terminated or truncated) flags;
``done[t] = 1`` means the episode ended after step t.

Arguments are checked at the door (``pgjax.core.checks``): ranks and lengths, γ and λ in [0, 1], 0/1
flags (values only when concrete, so jit/vmap are unaffected); integer inputs are promoted to floats.

Which objective each estimator is unbiased for (tested in ``tests/test_estimators.py``):
* γ = 1, finite horizon: total-return REINFORCE (Eq. 11.4.3), reward-to-go (Eq. 11.5.1), any
  baseline that does not depend on a_t (Eq. 11.5.4), Alg. 21 (×T), GAE(λ=1) with exact V, and
  Q actor-critic with exact Q (Eq. 11.8.8) are all unbiased for ∇J.
* γ < 1: the common "discounted reward-to-go" Σ_t ∇log π_t G^γ_t is **not** the gradient of the
  discounted objective J_γ = E[Σ γᵗ r_t]; weighting each term by γᵗ (``discount_weights``; Thomas
  2014, Sutton & Barto's episodic REINFORCE) gives the unbiased estimator. Nota & Thomas (2020)
  show further that the common form is the gradient of no objective.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from pgjax.core import checks as ck

Array = jax.Array


def _seq_floats(fn, optional=("step_weights",), **arrays):
    """Float ``[T]`` sequences of one length (None kept for the ``optional`` ones, a TypeError naming
    any other); returns them in order."""
    out = {k: None if v is None and k in optional else ck.floating(fn, k, v, rank=1) for k, v in arrays.items()}
    ck.same_length(fn, **out)
    return tuple(out.values())


def _discount(fn, discount, like: Array, name="discount") -> Array:
    """A scalar γ or a ``[T]`` array γ_t in [0, 1], as a ``[T]`` array of ``like``'s dtype."""
    discount = ck.unit_interval(fn, name, discount, rank=(0, 1))
    discount = jnp.asarray(discount, like.dtype)
    if discount.ndim == 1:
        ck.same_length(fn, **{name: discount, "rewards": like})
    return jnp.broadcast_to(discount, like.shape)


def _reward_to_go(rewards: Array, disc: Array) -> Array:
    def back(g_next, x):
        r, d = x
        g = r + d * g_next
        return g, g

    _, g = jax.lax.scan(back, jnp.zeros((), rewards.dtype), (rewards, disc), reverse=True)
    return g


def reward_to_go(rewards: Array, discount) -> Array:
    """Discounted reward-to-go G_t = Σ_{t'≥t} γ^{t'−t} r_{t'} (Eq. 11.5.1); ``[T]``.

    ``discount`` is a scalar γ or a ``[T]`` array γ_t (use γ·(1 − done_t) to stop at episode ends):
    G_t = r_t + γ_t G_{t+1}, G_T = 0.
    """
    (rewards,) = _seq_floats("reward_to_go", rewards=rewards)
    return _reward_to_go(rewards, _discount("reward_to_go", discount, rewards))


def _episode_discount(fn, rewards, done, discount) -> Array:
    """γ_t (1 − done_t) after checking ``done`` (0/1 flags) and ``discount``."""
    done = ck.flags(fn, "done", done)
    ck.same_length(fn, rewards=rewards, done=done)
    return _discount(fn, discount, rewards) * (1.0 - done.astype(rewards.dtype)), done


def episode_returns(rewards: Array, done: Array, discount=1.0) -> Array:
    """Each step's total (discounted) episode return R(ξ) (§11.4), broadcast over its episode; ``[T]``.

    An episode starts at t = 0 or after a ``done``; R(ξ) = Σ_t γ^{t−start} r_t over that episode.
    """
    (rewards,) = _seq_floats("episode_returns", rewards=rewards)
    disc, done = _episode_discount("episode_returns", rewards, done, discount)
    return _episode_returns(rewards, done, disc)


def _episode_returns(rewards, done, disc):
    g = _reward_to_go(rewards, disc)
    start = jnp.concatenate([jnp.ones((1,), done.dtype), done[:-1]])

    def fwd(r_prev, x):
        g_t, s_t = x
        r_t = jnp.where(s_t > 0, g_t, r_prev)
        return r_t, r_t

    _, r = jax.lax.scan(fwd, g[0], (g, start))
    return r


def discount_weights(time: Array, gamma) -> Array:
    """γᵗ with t the step index within the episode: the factor that makes discounted estimators unbiased
    for J_γ (Thomas 2014); ``[T]``."""
    time = ck.floating("discount_weights", "time", time, rank=1)
    ck.positive("discount_weights", "time", time, strict=False, rank=1)
    gamma = ck.unit_interval("discount_weights", "gamma", gamma)
    return jnp.power(jnp.asarray(gamma, time.dtype), time)


def _pg_loss(log_probs, weights, step_weights=None):
    psi = jax.lax.stop_gradient(weights)
    if step_weights is not None:
        psi = psi * jax.lax.stop_gradient(step_weights)
    return -jnp.sum(log_probs * psi)


def policy_gradient_loss(log_probs: Array, weights: Array, step_weights: Array | None = None) -> Array:
    """Surrogate −Σ_t log π(a_t|s_t) · sg(ψ_t) [· w_t]; ``jax.grad`` of it is −Σ_t ∇log π_t ψ_t w_t."""
    return _pg_loss(*_seq_floats("policy_gradient_loss", log_probs=log_probs, weights=weights,
                                 step_weights=step_weights))


def reinforce_loss(log_probs: Array, rewards: Array, done: Array, discount=1.0) -> Array:
    """REINFORCE with the total return (Eq. 11.4.3, Alg. 20): −Σ_t log π_t · R(ξ)."""
    log_probs, rewards = _seq_floats("reinforce_loss", log_probs=log_probs, rewards=rewards)
    disc, done = _episode_discount("reinforce_loss", rewards, done, discount)
    return _pg_loss(log_probs, _episode_returns(rewards, done, disc))


def reward_to_go_loss(log_probs: Array, rewards: Array, done: Array, discount=1.0,
                      step_weights: Array | None = None) -> Array:
    """Reward-to-go REINFORCE (Eq. 11.5.1): −Σ_t log π_t · G_t (G restarts at episode ends)."""
    log_probs, rewards, step_weights = _seq_floats("reward_to_go_loss", log_probs=log_probs,
                                                   rewards=rewards, step_weights=step_weights)
    disc, _ = _episode_discount("reward_to_go_loss", rewards, done, discount)
    return _pg_loss(log_probs, _reward_to_go(rewards, disc), step_weights)


def baseline_loss(log_probs: Array, rewards: Array, done: Array, baseline: Array, discount=1.0,
                  step_weights: Array | None = None) -> Array:
    """Reward-to-go with a baseline b(s_t) (Eq. 11.5.4): −Σ_t log π_t · (G_t − b_t).

    ``baseline [T]`` may be a constant, a time-dependent mean (``batch_mean_baseline``) or a learned
    V(s_t); it must not depend on a_t (Eq. 11.5.2 then makes its expected contribution zero).
    """
    log_probs, rewards, baseline, step_weights = _seq_floats(
        "baseline_loss", log_probs=log_probs, rewards=rewards, baseline=baseline,
        step_weights=step_weights)
    disc, _ = _episode_discount("baseline_loss", rewards, done, discount)
    return _pg_loss(log_probs, _reward_to_go(rewards, disc) - baseline, step_weights)


def batch_mean_baseline(returns: Array, leave_one_out: bool = True) -> Array:
    """Time-dependent baseline b_t = mean over the batch of the returns at step t, ``[N, T] -> [N, T]``.

    With ``leave_one_out`` each sequence's baseline excludes itself, so b is independent of that
    sequence's actions and the estimator stays exactly unbiased (the plain batch mean has O(1/N)
    bias). A *constant* baseline is this applied to ``returns`` averaged over t as well.
    """
    returns = ck.floating("batch_mean_baseline", "returns", returns, rank=2)
    n = returns.shape[0]
    total = jnp.sum(returns, axis=0, keepdims=True)
    if leave_one_out:
        ck.min_size("batch_mean_baseline", "returns", returns, 0, 2,
                    "hold at least 2 sequences [N >= 2, T] for leave_one_out")
        return (total - returns) / (n - 1)
    return jnp.broadcast_to(total / n, returns.shape)


def _trace_discounts(done: Array, gamma, like: Array) -> Array:
    """γ(1 − done_{t−1}) for t = 0..T−1 (done_{−1} = 0): the factor on e before adding step t's score."""
    prev = jnp.concatenate([jnp.zeros((1,), like.dtype), done[:-1].astype(like.dtype)])
    return jnp.asarray(gamma, like.dtype) * (1.0 - prev)


def eligibility_trace_loss(log_probs: Array, rewards: Array, done: Array, gamma) -> Array:
    """Alg. 21 (REINFORCE with an eligibility trace) as a scan whose ``jax.grad`` is −Δ_T.

    e ← γ(1 − done_{t−1}) e + log π_t (a scalar trace of log-probs, restarted after each episode end;
    its gradient is Alg. 21's vector trace e ← γe + ∇log π_t by linearity) and
    Δ ← Δ + (r_t e − Δ)/(t+1), the running average counting over the whole sequence. T·Δ_T equals
    ``reward_to_go_loss`` with the same ``done`` and discount γ (the running average's 1/T).
    """
    fn = "eligibility_trace_loss"
    log_probs, rewards = _seq_floats(fn, log_probs=log_probs, rewards=rewards)
    done = ck.flags(fn, "done", done)
    ck.same_length(fn, rewards=rewards, done=done)
    gamma = ck.unit_interval(fn, "gamma", gamma)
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
    fn = "eligibility_trace_gradient"
    (rewards,) = _seq_floats(fn, rewards=rewards)
    done = ck.flags(fn, "done", done)
    ck.same_length(fn, rewards=rewards, done=done)
    gamma = ck.unit_interval(fn, "gamma", gamma)
    ck.float_tree(fn, "scores", scores)
    for path, s in jax.tree_util.tree_flatten_with_path(scores)[0]:
        ck.shape(fn, f"scores{jax.tree_util.keystr(path)}", s, (rewards.shape[0], ...),
                 f"[T, ...] with T = {rewards.shape[0]} (a leading time axis)")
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


def _td_args(fn, rewards, values, next_values, terminated, gamma):
    rewards, values, next_values = _seq_floats(fn, rewards=rewards, values=values,
                                               next_values=next_values)
    terminated = ck.flags(fn, "terminated", terminated)
    ck.same_length(fn, rewards=rewards, terminated=terminated)
    gamma = ck.unit_interval(fn, "gamma", gamma)
    return rewards, values, next_values, terminated, gamma


def _td_errors(rewards, values, next_values, terminated, gamma):
    return rewards + gamma * (1.0 - terminated) * next_values - values


def td_errors(rewards: Array, values: Array, next_values: Array, terminated: Array, gamma) -> Array:
    """TD residuals δ_t = r_t + γ(1 − terminated_t) V(s_{t+1}) − V(s_t); ``[T]``."""
    return _td_errors(*_td_args("td_errors", rewards, values, next_values, terminated, gamma))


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
    fn = "gae_advantages"
    args = _td_args(fn, rewards, values, next_values, terminated, gamma)
    truncated = ck.flags(fn, "truncated", truncated)
    ck.same_length(fn, rewards=args[0], truncated=truncated)
    lam = ck.unit_interval(fn, "lam", lam)
    delta = _td_errors(*args)
    terminated, gamma = args[3], args[4]
    # A_t = δ_t + c_t A_{t+1} is the reward-to-go recursion with δ as rewards and c as discounts
    return _reward_to_go(delta, gamma * lam * (1.0 - terminated) * (1.0 - truncated))


def actor_critic_loss(log_probs: Array, advantages: Array, step_weights: Array | None = None) -> Array:
    """Actor-critic surrogate with critic advantages A_φ(s_t, a_t) (Eq. 11.8.8): −Σ_t log π_t · sg(A_t)."""
    return _pg_loss(*_seq_floats("actor_critic_loss", log_probs=log_probs, advantages=advantages,
                                 step_weights=step_weights))


def q_actor_critic_loss(log_probs: Array, q_values: Array, baseline: Array | None = None) -> Array:
    """Policy-gradient-theorem surrogate with a critic Q (Eq. 11.8.1/11.8.3): −Σ_t log π_t (Q_t − b_t)."""
    log_probs, q_values, baseline = _seq_floats("q_actor_critic_loss", ("baseline",), log_probs=log_probs,
                                                q_values=q_values, baseline=baseline)
    return _pg_loss(log_probs, q_values if baseline is None else q_values - baseline)


def value_loss(values: Array, targets: Array) -> Array:
    """Critic regression ½ Σ_t (V(s_t) − sg(target_t))²."""
    values, targets = _seq_floats("value_loss", values=values, targets=targets)
    return 0.5 * jnp.sum(jnp.square(values - jax.lax.stop_gradient(targets)))


def ppo_clip_loss(log_probs: Array, old_log_probs: Array, advantages: Array, clip_eps) -> Array:
    """PPO's clipped surrogate (Schulman et al. 2017; beyond the lecture): −Σ_t min(ρA, clip(ρ)A)."""
    log_probs, old_log_probs, advantages = _seq_floats(
        "ppo_clip_loss", log_probs=log_probs, old_log_probs=old_log_probs, advantages=advantages)
    clip_eps = ck.positive("ppo_clip_loss", "clip_eps", clip_eps, strict=False)
    ratio = jnp.exp(log_probs - old_log_probs)
    adv = jax.lax.stop_gradient(advantages)
    return -jnp.sum(jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - clip_eps, 1 + clip_eps) * adv))
