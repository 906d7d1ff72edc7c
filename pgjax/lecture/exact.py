"""Exact quantities of finite MDPs: J, ∇J, d_π and the Q/V tables (the ground truth of the tests).

Pure maths (no env, rollout or train imports): ``pgjax.lecture.cpi`` uses the policy-table functions,
``pgjax.envs.tabular`` wraps a ``TabularMDP`` as a Brax-protocol env and re-exports these names.

* Policy tables ``pi [S, A]`` (rows are distributions), infinite-horizon discounted:
  V = (I − γP_π)⁻¹ r_π by a linear solve, Q = r + γPV, J = p₀ᵀV, A = Q − V and the normalised
  discounted state distribution d_π = (1−γ) p₀ᵀ(I − γP_π)⁻¹ (Kakade & Langford 2002, §11.11).
* Gibbs policies over state-action features (θ ``[d]``, ``pgjax.core.policies.gibbs``): the same
  quantities at π_θ, the policy gradient theorem (Eq. 11.8.1)
  ∇J = (1−γ)⁻¹ Σ_s d_π(s) Σ_a π(a|s) ∇log π(a|s) Q(s,a), and the finite-horizon objective the
  sampled estimators target: d_{t+1}(s') = Σ_{s,a} d_t(s) π(a|s) P(s'|s,a), J(θ) = Σ_{t<T} γᵗ
  Σ_s d_t(s) Σ_a π(a|s) r(s,a) (§11.4), with ∇J by ``jax.grad`` of that exact computation.
* Episodes that end: ``absorbing_mdp`` has a terminal state (absorbing, zero reward), found by
  ``terminal_states``; on it the finite-horizon functions give the return until termination.

Arrays: ``P [S, A, S]`` (rows sum to 1), ``r [S, A]``, ``p0 [S]``, ``features [S, A, d]``.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from pgjax.core import checks as ck
from pgjax.core.policies import gibbs


class TabularMDP(NamedTuple):
    """A finite MDP: transitions ``P [S,A,S]``, rewards ``r [S,A]``, start ``p0 [S]``, features ``[S,A,d]``."""
    P: jax.Array
    r: jax.Array
    p0: jax.Array
    features: jax.Array


def random_mdp(key, num_states: int = 4, num_actions: int = 3, num_features: int | None = None,
               dtype=jnp.float32) -> TabularMDP:
    """A random MDP. Features are one-hot (s, a) (tabular softmax) unless ``num_features`` is given."""
    kP, kr, k0, kf = jax.random.split(key, 4)
    P = jax.random.dirichlet(kP, jnp.ones(num_states), (num_states, num_actions)).astype(dtype)
    r = jax.random.uniform(kr, (num_states, num_actions), dtype)
    p0 = jax.random.dirichlet(k0, jnp.ones(num_states)).astype(dtype)
    if num_features is None:
        features = jnp.eye(num_states * num_actions, dtype=dtype).reshape(num_states, num_actions, -1)
    else:
        features = jax.random.normal(kf, (num_states, num_actions, num_features), dtype)
    return TabularMDP(P, r, p0, features)


def absorbing_mdp(key, num_states: int = 5, num_actions: int = 3, max_termination: float = 0.6,
                  dtype=jnp.float32) -> TabularMDP:
    """A random MDP whose last state is terminal: absorbing under every action, zero reward and never
    a start state. From every other (s, a) it is entered with probability q(s, a) ~ U(0,
    ``max_termination``), the rest of P(·|s, a) a Dirichlet over the other states. Features are
    one-hot over the non-terminal (s, a) and zero at the terminal state, whose actions change nothing.
    ``finite_horizon_*`` then give the episodic objective: the return until termination or the horizon."""
    kP, kq, kr, k0 = jax.random.split(key, 4)
    S, A = num_states - 1, num_actions
    q = jax.random.uniform(kq, (S, A), dtype, 0.0, max_termination)
    P = jnp.zeros((num_states, A, num_states), dtype)
    P = P.at[:S, :, :S].set((1 - q)[..., None] * jax.random.dirichlet(kP, jnp.ones(S), (S, A)).astype(dtype))
    P = P.at[:S, :, S].set(q).at[S, :, S].set(1.0)
    r = jnp.zeros((num_states, A), dtype).at[:S].set(jax.random.uniform(kr, (S, A), dtype))
    p0 = jnp.zeros(num_states, dtype).at[:S].set(jax.random.dirichlet(k0, jnp.ones(S)).astype(dtype))
    features = jnp.zeros((num_states, A, S * A), dtype).at[:S].set(jnp.eye(S * A, dtype=dtype).reshape(S, A, -1))
    return TabularMDP(P, r, p0, features)


def terminal_states(mdp: TabularMDP) -> jax.Array:
    """``[S]`` bool: the absorbing zero-reward states (every action stays, no reward), where an episode ends."""
    S = mdp.r.shape[0]
    stays = mdp.P[jnp.arange(S), :, jnp.arange(S)]   # [S, A]: P(s | s, a)
    return jnp.all(stays == 1, axis=1) & jnp.all(mdp.r == 0, axis=1)


def check_policy_table(fn: str, mdp: TabularMDP, pi, name: str = "pi") -> None:
    """Raise ``ValueError`` worded ``"{fn}: {name} must …"`` unless ``pi`` is an ``[S, A]`` table of
    ``mdp``'s shape (a shape check: at trace time)."""
    ck.shape(fn, name, pi, tuple(mdp.r.shape), f"an [S, A] = {list(mdp.r.shape)} policy table (the MDP's r)")


# ---------------------------------------------------------------------------------------------
# Explicit policy tables pi [S, A], infinite-horizon discounted (linear solves)
# ---------------------------------------------------------------------------------------------

def _transition(mdp: TabularMDP, pi):
    return jnp.einsum("sa,sax->sx", pi, mdp.P)


@jax.jit
def table_values(mdp: TabularMDP, pi: jax.Array, gamma):
    """``V [S]`` = (I − γP_π)⁻¹ r_π and ``Q [S, A]`` = r + γ P V for a policy table ``pi [S, A]``."""
    check_policy_table("table_values", mdp, pi)
    S = mdp.r.shape[0]
    v = jnp.linalg.solve(jnp.eye(S, dtype=pi.dtype) - gamma * _transition(mdp, pi),
                         jnp.sum(pi * mdp.r, axis=1))
    q = mdp.r + gamma * jnp.einsum("sax,x->sa", mdp.P, v)
    return v, q


@jax.jit
def table_return(mdp: TabularMDP, pi: jax.Array, gamma) -> jax.Array:
    """J(π) = p₀ᵀV_π, scalar (unnormalised; Kakade & Langford's η = (1−γ)·J)."""
    return mdp.p0 @ table_values(mdp, pi, gamma)[0]


@jax.jit
def table_state_distribution(mdp: TabularMDP, pi: jax.Array, gamma) -> jax.Array:
    """d_π(s) = (1−γ) Σ_t γᵗ Pr(s_t = s | p₀, π), ``[S]`` (sums to 1), by a linear solve."""
    check_policy_table("table_state_distribution", mdp, pi)
    S = mdp.r.shape[0]
    return (1 - gamma) * jnp.linalg.solve((jnp.eye(S, dtype=pi.dtype) - gamma * _transition(mdp, pi)).T,
                                          mdp.p0)


@jax.jit
def table_advantages(mdp: TabularMDP, pi: jax.Array, gamma) -> jax.Array:
    """A_π(s, a) = Q_π(s, a) − V_π(s), ``[S, A]``."""
    v, q = table_values(mdp, pi, gamma)
    return q - v[:, None]


# ---------------------------------------------------------------------------------------------
# Gibbs policies π_θ(a|s) ∝ exp θᵀφ(s, a)
# ---------------------------------------------------------------------------------------------

def policy_table(mdp: TabularMDP, theta) -> jax.Array:
    """π_θ(a|s) for every state, ``[S, A]``; ``theta [d]``."""
    return jax.vmap(lambda f: gibbs.probs(theta, f))(mdp.features)


def finite_horizon_return(mdp: TabularMDP, theta, horizon: int, gamma=1.0) -> jax.Array:
    """Exact J(θ) = E[Σ_{t<T} γᵗ r_t] by propagating the state distribution (§11.4's J); scalar."""
    pi = policy_table(mdp, theta)
    r_pi = jnp.sum(pi * mdp.r, axis=1)
    P_pi = _transition(mdp, pi)

    def step(d, t):
        return d @ P_pi, (gamma ** t) * (d @ r_pi)

    _, per_step = jax.lax.scan(step, mdp.p0, jnp.arange(horizon, dtype=r_pi.dtype))
    return jnp.sum(per_step)


def finite_horizon_gradient(mdp: TabularMDP, theta, horizon: int, gamma=1.0) -> jax.Array:
    """Exact ∇θ J (Eq. 11.4.1) of the finite-horizon objective, by ``jax.grad`` of the exact J; ``[d]``."""
    return jax.grad(finite_horizon_return, argnums=1)(mdp, theta, horizon, gamma)


def finite_horizon_values(mdp: TabularMDP, theta, horizon: int, gamma=1.0):
    """Exact time-indexed ``Q [T, S, A]`` and ``V [T, S]`` of the reward-to-go Σ_{t'≥t} γ^{t'−t} r."""
    pi = policy_table(mdp, theta)

    def back(v_next, _):
        q = mdp.r + gamma * jnp.einsum("sax,x->sa", mdp.P, v_next)
        v = jnp.sum(pi * q, axis=1)
        return v, (q, v)

    _, (q, v) = jax.lax.scan(back, jnp.zeros(mdp.r.shape[0], mdp.r.dtype), None, length=horizon,
                             reverse=True)
    return q, v


def discounted_values(mdp: TabularMDP, theta, gamma):
    """Infinite-horizon ``V [S]`` and ``Q [S, A]`` of π_θ (``table_values`` at ``policy_table``)."""
    return table_values(mdp, policy_table(mdp, theta), gamma)


def discounted_return(mdp: TabularMDP, theta, gamma) -> jax.Array:
    """J_γ(θ) = p₀ᵀ V_γ, scalar."""
    return table_return(mdp, policy_table(mdp, theta), gamma)


def discounted_state_distribution(mdp: TabularMDP, theta, gamma) -> jax.Array:
    """d_γ(s) = (1−γ) Σ_t γᵗ Pr(s_t = s) under π_θ, ``[S]``, by a linear solve."""
    return table_state_distribution(mdp, policy_table(mdp, theta), gamma)


def policy_gradient_theorem(mdp: TabularMDP, theta, gamma) -> jax.Array:
    """∇J_γ by the policy gradient theorem (Eq. 11.8.1) with exact Q and d_γ; ``theta [d]`` → ``[d]``."""
    ck.rank("policy_gradient_theorem", "theta", theta, 1)
    pi = policy_table(mdp, theta)
    _, q = table_values(mdp, pi, gamma)
    d = table_state_distribution(mdp, pi, gamma)
    A = mdp.r.shape[1]
    scores = jax.vmap(lambda f: jax.vmap(lambda a: gibbs.score(theta, f, a))(jnp.arange(A)))(mdp.features)
    return jnp.einsum("s,sa,sad,sa->d", d, pi, scores, q) / (1 - gamma)
