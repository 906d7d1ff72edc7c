"""Training objectives: the estimators of ``pgjax.core.estimators`` applied to a time-major batch.

An ``Objective`` is a pair of pure functions:

* ``prepare(policy, params, traj, hp) -> extras`` — quantities fixed for the whole update
  (advantages, value targets, old log-probs), computed once per rollout at the old params;
* ``loss(policy, params, traj, extras, hp) -> (loss, aux)`` — a differentiable surrogate whose
  gradient is the estimator (plus the critic's regression and an entropy bonus).

``traj`` leaves are ``[T, B, ...]``; single-sequence estimators are mapped over B with
``jax.vmap(in_axes=1)``. Losses are means over the T·B steps (a 1/T rescaling of the lecture's
Σ_t, i.e. a learning-rate convention). The training loop never branches on names: it receives an
``Objective`` (``OBJECTIVES`` maps CLI names to them at the edge).
"""
from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from pgjax.core import estimators as est
from pgjax.core.networks import value_apply
from pgjax.core.policies import entropy_estimate, log_prob_and_entropy


class Objective(NamedTuple):
    """``prepare`` and ``loss`` of one estimator; ``needs_episodes``: Monte Carlo (whole-episode)
    estimator; ``q_critic``: the params carry an action-value critic ``params["q"]`` (Q_φ(s, a));
    ``normalises``: ``prepare`` standardises the advantages over the batch (a rescaling that
    ``pgjax diagnose`` names, since it shows up there as bias)."""
    prepare: Callable
    loss: Callable
    needs_episodes: bool
    uses_critic: bool
    q_critic: bool = False
    normalises: bool = False


def value_input(obs) -> jax.Array:
    """The flat critic input of one observation: ``obs["value_features"]`` if given, else the obs,
    else the concatenated float leaves of a dict observation."""
    if isinstance(obs, dict):
        if "value_features" in obs:
            return obs["value_features"]
        leaves = [jnp.ravel(x).astype(jnp.float32) for x in jax.tree.leaves(obs) if x.dtype != bool]
        return jnp.concatenate(leaves)
    return obs


def action_input(obs, action, num_actions=None) -> jax.Array:
    """The flat action input of Q_φ(s, a) for one step: the chosen action's features
    ``obs["features"][a]`` for per-action-feature observations (Gibbs policies), the one-hot of a
    discrete action given ``num_actions`` (categorical policies: an index is no magnitude), else the
    action itself (continuous)."""
    if isinstance(obs, dict) and "features" in obs:
        return obs["features"][action].astype(jnp.float32)
    if num_actions is not None:
        return jax.nn.one_hot(action, num_actions, dtype=jnp.float32)
    return jnp.ravel(action).astype(jnp.float32)


def q_action_count(policy, policy_params, obs_example):
    """``num_actions`` for ``action_input``: the logit count of a discrete policy whose
    observations carry no per-action features, else None."""
    if not policy.discrete or (isinstance(obs_example, dict) and "features" in obs_example):
        return None
    return int(jax.eval_shape(policy.dist, policy_params, obs_example).shape[-1])


def _map_tb(fn, *xs):
    return jax.vmap(jax.vmap(fn))(*xs)


def log_probs(policy, params, traj) -> jax.Array:
    """log π_θ(a_t|s_t) for every step of the batch, ``[T, B]``."""
    return _map_tb(lambda o, a: policy.log_prob(params["policy"], o, a), traj.obs, traj.action)


def values(params, obs) -> jax.Array:
    """V_φ(s) for every step, ``[T, B]``."""
    return _map_tb(lambda o: value_apply(params["value"], value_input(o)), obs)


def q_values(params, obs, action, num_actions=None) -> jax.Array:
    """Q_φ(s, a) for every step, ``[T, B]``: the critic ``params["q"]`` on [value input, action input]."""
    return _map_tb(lambda o, a: value_apply(params["q"], jnp.concatenate([value_input(o),
                                                                          action_input(o, a, num_actions)])),
                   obs, action)


def _q_of(policy, params, traj):
    one = jax.tree.map(lambda x: x[0, 0], traj.obs)
    return q_values(params, traj.obs, traj.action, q_action_count(policy, params["policy"], one))


def entropies(policy, params, traj) -> jax.Array:
    """The policy's entropy at every step, ``[T, B]`` (``policies.entropy_estimate``: estimated at
    the recorded action where it has no closed form)."""
    return _map_tb(lambda o, a: entropy_estimate(policy, params["policy"], o, a), traj.obs, traj.action)


def _seq(fn, *args):
    """vmap a single-sequence estimator over the batch axis 1 of ``[T, B]`` arrays.

    Sequence outputs come back ``[T, B]``, per-sequence scalars ``[B]``.
    """
    out = jax.vmap(fn, in_axes=1)(*args)
    return out.T if out.ndim == 2 else out


def _normalise(x, on):
    """(x − mean) / std over the whole batch; skipped for fewer than 2 samples (it would give 0)."""
    if not on or x.size < 2:
        return x
    return (x - jnp.mean(x)) / (jnp.std(x) + 1e-8)


# --- per-sequence surrogates: (log_probs [T], seq {name: [T]}, hp) -> scalar; jax.grad = −estimate --

def _plain_surrogate(lp, seq, hp):
    """−Σ_t log π_t · sg(ψ_t) (Eq. 11.4.3 with the weights ψ = ``seq["weights"]``)."""
    return est.policy_gradient_loss(lp, seq["weights"])


def _ppo_clip_surrogate(lp, seq, hp):
    """PPO's clipped ratio surrogate against ``seq["old_log_probs"]``."""
    return est.ppo_clip_loss(lp, seq["old_log_probs"], seq["weights"], hp.clip_eps)


def _eligibility_surrogate(lp, seq, hp):
    """T · Alg. 21's −Δ_T (so that, like the others, it is a Σ_t that ``_assemble`` divides by T)."""
    return lp.shape[0] * est.eligibility_trace_loss(lp, seq["reward"], seq["done"], hp.gamma)


def _assemble(policy, params, traj, hp, surrogate, seq, value_targets=None):
    """mean_b surrogate(log π [T], seq_b, hp) / T + vf_coef · critic loss − ent_coef · H.

    ``surrogate`` is a per-sequence function (``_plain_surrogate``, ``_ppo_clip_surrogate``, ...);
    ``seq`` is a dict of ``[T, B]`` arrays handed to it one sequence (``[T]``) at a time.
    """
    lp, ent_t = _map_tb(lambda o, a: log_prob_and_entropy(policy, params["policy"], o, a),
                        traj.obs, traj.action)   # one policy pass for both (``Policy.log_prob_entropy``)
    T = lp.shape[0]
    if "weights" in seq:   # γᵗ-weighting (hp.discount_weighting = 1; exactly 1 at 0, bit for bit)
        seq = dict(seq, weights=seq["weights"] * discount_weights(traj, hp))
    pg = jnp.mean(_seq(lambda lp_, s: surrogate(lp_, s, hp), lp, seq)) / T
    ent = jnp.mean(ent_t)
    loss = pg - hp.ent_coef * ent
    aux = {"policy_loss": pg, "entropy": ent, "value_loss": jnp.zeros(())}
    if value_targets is not None:
        v = values(params, traj.obs)
        vl = jnp.mean(_seq(est.value_loss, v, value_targets)) / T
        loss = loss + hp.vf_coef * vl
        aux["value_loss"] = vl
    return loss, aux


def discount_weights(traj, hp) -> jax.Array:
    """``[T, B]`` step weights γ^(t·w), t = ``traj.time`` (steps since the episode began) and
    w = ``hp.discount_weighting``: w = 1 makes Σ_t γᵗ ∇log π_t ψ_t unbiased for the discounted
    objective J_γ (Thomas 2014; Sutton & Barto's episodic REINFORCE; §11.5's G_t estimates γ⁻ᵗ of its
    share otherwise), w = 0 gives weights 1 (the common form, biased for γ < 1)."""
    return jax.lax.stop_gradient(hp.gamma ** (traj.time.astype(jnp.float32) * hp.discount_weighting))


def _weighted(policy, params, traj, weights, hp, value_targets=None):
    """``_assemble`` with the plain surrogate and per-step weights ψ ``[T, B]``."""
    return _assemble(policy, params, traj, hp, _plain_surrogate, {"weights": weights}, value_targets)


def _no_extras(policy, params, traj, hp):
    return {}


def _returns_to_go(traj, hp):
    return _seq(lambda r, d: est.reward_to_go(r, hp.gamma * (1.0 - d)), traj.reward, traj.done)


# --- Monte Carlo estimators (whole episodes; the rollout resets every iteration) -------------------

def _reinforce_loss(policy, params, traj, extras, hp):
    """The total discounted return weights every step: already unbiased for J_γ (no γᵗ-weighting)."""
    w = _seq(lambda r, d: est.episode_returns(r, d, hp.gamma), traj.reward, traj.done)
    return _weighted(policy, params, traj, w, hp._replace(discount_weighting=0.0))


def _rtg_loss(policy, params, traj, extras, hp):
    return _weighted(policy, params, traj, _returns_to_go(traj, hp), hp)


def _baseline_loss(policy, params, traj, extras, hp):
    g = _returns_to_go(traj, hp)
    b = jax.lax.stop_gradient(values(params, traj.obs))
    return _weighted(policy, params, traj, g - b, hp, value_targets=g)


def _time_baseline_loss(policy, params, traj, extras, hp):
    g = _returns_to_go(traj, hp)
    b = est.batch_mean_baseline(g.T, leave_one_out=True).T
    return _weighted(policy, params, traj, g - b, hp)


def _eligibility_loss(policy, params, traj, extras, hp):
    return _assemble(policy, params, traj, hp, _eligibility_surrogate,
                     {"reward": traj.reward, "done": traj.done})


# --- critic-based estimators (bootstrapped; rollouts continue across iterations) -----------------

def _gae_extras(policy, params, traj, hp, lam=None, normalise=True):
    v = values(params, traj.obs)
    nv = values(params, traj.next_obs)
    lam = hp.lam if lam is None else lam
    adv = _seq(lambda r, v_, nv_, te, tr: est.gae_advantages(r, v_, nv_, te, tr, hp.gamma, lam),
               traj.reward, v, nv, traj.terminated, traj.truncated)
    return {"advantages": _normalise(adv, normalise), "targets": adv + v,
            "old_log_probs": traj.log_prob}


def _gae_prepare(policy, params, traj, hp):
    return _gae_extras(policy, params, traj, hp)


def _td_prepare(policy, params, traj, hp):
    return _gae_extras(policy, params, traj, hp, lam=0.0, normalise=False)


def _critic_loss(policy, params, traj, extras, hp):
    return _weighted(policy, params, traj, extras["advantages"], hp, value_targets=extras["targets"])


def _ppo_loss(policy, params, traj, extras, hp):
    seq = {"weights": extras["advantages"], "old_log_probs": extras["old_log_probs"]}
    return _assemble(policy, params, traj, hp, _ppo_clip_surrogate, seq,
                     value_targets=extras["targets"])


# --- a learned action-value critic (§11.8: the policy gradient theorem with Q_φ) ------------------

def _q_td_prepare(policy, params, traj, hp):
    """TD targets y_t = r_t + γ(1 − terminated_t)·V_φ(s_{t+1}) at the old params (s_{t+1} the true
    next state, also at a time limit): E[y | s, a] = Q^π(s, a) when V_φ = V^π, so Q_φ and V_φ both
    regress on y (V_φ's is the TD(0) target of ``actor_critic``)."""
    nv = values(params, traj.next_obs)
    return {"targets": traj.reward + hp.gamma * (1.0 - traj.terminated) * nv,
            "weights": _q_weights(policy, params, traj, hp)}


def _q_mc_prepare(policy, params, traj, hp):
    """Monte Carlo targets: the discounted reward-to-go G_t of each (whole) episode."""
    return {"targets": _returns_to_go(traj, hp), "weights": _q_weights(policy, params, traj, hp)}


def _q_weights(policy, params, traj, hp):
    """ψ_t = Q_φ(s_t, a_t) − q_baseline·V_φ(s_t) from the critics that collected the rollout, fixed
    for all its epochs and minibatches: recomputed after the critics have fitted this sample's own
    actions, the baseline would depend on the action (as GAE's advantages, once per rollout)."""
    q = _q_of(policy, params, traj)
    return jax.lax.stop_gradient(q - hp.q_baseline * values(params, traj.obs))


def _q_loss(policy, params, traj, extras, hp):
    """Policy weights ``extras["weights"]`` (``_q_weights`` at the old params), plus both critics'
    regressions on the targets, each weighted by vf_coef."""
    q = _q_of(policy, params, traj)
    loss, aux = _weighted(policy, params, traj, extras["weights"], hp, value_targets=extras["targets"])
    ql = jnp.mean(_seq(est.value_loss, q, extras["targets"])) / q.shape[0]
    aux["q_loss"] = ql
    return loss + hp.vf_coef * ql, aux


OBJECTIVES: dict[str, Objective] = {
    "reinforce": Objective(_no_extras, _reinforce_loss, True, False),
    "reward_to_go": Objective(_no_extras, _rtg_loss, True, False),
    "baseline": Objective(_no_extras, _baseline_loss, True, True),
    "time_baseline": Objective(_no_extras, _time_baseline_loss, True, False),
    "eligibility": Objective(_no_extras, _eligibility_loss, True, False),
    "actor_critic": Objective(_td_prepare, _critic_loss, False, True),
    "gae": Objective(_gae_prepare, _critic_loss, False, True, normalises=True),
    "ppo": Objective(_gae_prepare, _ppo_loss, False, True, normalises=True),
    "q_actor_critic": Objective(_q_td_prepare, _q_loss, False, True, q_critic=True),
    "q_actor_critic_mc": Objective(_q_mc_prepare, _q_loss, True, True, q_critic=True),
}
"""Estimator names (the CLI's ``--estimator``) → objectives. Lecture equations: reinforce 11.4.3 /
Alg. 20; reward_to_go 11.5.1; baseline (learned V) and time_baseline 11.5.4; eligibility Alg. 21;
actor_critic 11.8.8 with a TD(0) critic; gae Schulman et al. 2016; ppo Schulman et al. 2017;
q_actor_critic / q_actor_critic_mc 11.8.1–11.8.2 with a fitted Q_φ (TD / Monte Carlo targets)."""
