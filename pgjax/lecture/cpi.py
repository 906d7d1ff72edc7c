"""Conservative policy iteration (§11.11) on tabular policies ``pi [S, A]`` (rows are distributions).

CPI (Kakade & Langford 2002, "Approximately Optimal Approximate Reinforcement Learning", ICML)
replaces approximate policy iteration's jump to argmax Q̃ by a mixture: follow the old policy with
probability α and the greedy action with probability 1−α (§11.11). α = 0 is approximate policy
iteration.

Mixing conventions. The lecture's α is the weight on the OLD policy:
    π_new = α·π + (1−α)·greedy(Q̃).
Kakade & Langford write π_new = (1−α′)·π + α′·π′ with α′ the weight on the NEW policy π′; hence
    α′ = 1 − α.
``mixture_update(..., convention="kakade_langford")`` takes α′ directly; the bound functions
(``kl_lower_bound``, ``cpi_bound``) take α′.

Normalisation. K&L use η(π) = (1−γ)·p₀ᵀV_π with values, Q and advantages all scaled by (1−γ).
This module uses the unnormalised J(π) = p₀ᵀV_π, V = Σ_t γᵗ r_t, A_π = Q_π − V_π, and the
normalised discounted state distribution d_π = (1−γ) p₀ᵀ(I − γP_π)⁻¹. Theorem 4.1 is homogeneous
of degree one in the reward scale (ΔJ, 𝔸 and ε all carry the same factor 1/(1−γ) relative to
K&L's quantities), so it reads identically in either normalisation; see ``kl_lower_bound``.
"""
from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from pgjax.core import checks as ck
from pgjax.core.policies import Policy
from pgjax.lecture.exact import (
    TabularMDP,
    check_policy_table,
    table_advantages,
    table_return,
    table_state_distribution,
    table_values,
)




# ---------------------------------------------------------------------------------------------
# The update (§11.11)
# ---------------------------------------------------------------------------------------------

@jax.jit
def greedy_policy(q: jax.Array) -> jax.Array:
    """One-hot argmax_a q(s, a) per state (§11.11's argmax Q̃); ties go to the lowest action index.

    q: ``[S, A]``. Returns ``[S, A]`` with the dtype of ``q``.
    """
    ck.rank("greedy_policy", "q", q, 2)
    return jax.nn.one_hot(jnp.argmax(q, axis=1), q.shape[1], dtype=q.dtype)


@jax.jit
def kl_mixture(pi: jax.Array, pi_prime: jax.Array, alpha_kl) -> jax.Array:
    """Kakade–Langford mixture (1−α′)·π + α′·π′ (their Eq. 4.1 update); ``pi, pi_prime [S, A]``."""
    ck.rank("kl_mixture", "pi", pi, 2)
    ck.same_shape("kl_mixture", pi=pi, pi_prime=pi_prime)
    return (1 - alpha_kl) * pi + alpha_kl * pi_prime


@functools.partial(jax.jit, static_argnames=("convention",))
def mixture_update(pi: jax.Array, q_hat: jax.Array, alpha, convention: str = "lecture") -> jax.Array:
    """CPI step (§11.11): α·π + (1−α)·greedy(q̂) ("old policy w.p. α, argmax Q̃ w.p. 1−α").

    pi, q_hat: ``[S, A]``; alpha: scalar in [0, 1]. With ``convention="kakade_langford"`` alpha is
    K&L's α′ (weight on the greedy policy), i.e. the result is (1−α′)·π + α′·greedy(q̂); α′ = 1 − α.
    Kakade & Langford (2002), Sec. 4.
    """
    ck.rank("mixture_update", "pi", pi, 2)
    ck.same_shape("mixture_update", pi=pi, q_hat=q_hat)
    ck.one_of("mixture_update", "convention", convention, ("lecture", "kakade_langford"))
    alpha_kl = 1 - alpha if convention == "lecture" else alpha
    return kl_mixture(pi, greedy_policy(q_hat), alpha_kl)


# ---------------------------------------------------------------------------------------------
# Exact evaluation of an explicit policy table: pgjax.lecture.exact (table_values, table_return,
# table_state_distribution, table_advantages), imported above
# ---------------------------------------------------------------------------------------------

@jax.jit
def policy_advantage(mdp: TabularMDP, pi: jax.Array, pi_new: jax.Array, gamma) -> jax.Array:
    """𝔸_π(π′) = E_{s~d_π}[Σ_a π′(a|s) A_π(s, a)] (K&L Def. 4.1, unnormalised A); scalar."""
    check_policy_table("policy_advantage", mdp, pi_new, "pi_new")
    a = jnp.sum(pi_new * table_advantages(mdp, pi, gamma), axis=1)
    return table_state_distribution(mdp, pi, gamma) @ a


def kl_lower_bound(policy_adv, eps, alpha_kl, gamma):
    """Kakade & Langford (2002) Theorem 4.1 lower bound on J(π_new) − J(π), π_new = (1−α′)π + α′π′.

        J(π_new) − J(π) ≥ α′/(1−γ) · ( 𝔸_π(π′) − 2α′γε / (1 − γ(1−α′)) ),
        ε = max_s |Σ_a π′(a|s) A_π(s, a)|.

    Derivation (unnormalised J = p₀ᵀV, d_π normalised): draw at every step "use π′" w.p. α′. Let
    ā(s) = E_{a~π′}A_π(s,a); since E_{a~π}A_π = 0, E_{a~π_new}A_π(s,a) = α′ā(s). Performance
    difference: J(π_new) − J(π) = Σ_t γᵗ α′ E_{π_new}[ā(s_t)]. With prob. ρ_t = (1−α′)ᵗ no π′ draw
    happened before t, and then s_t is distributed as under π, so E_{π_new}[ā(s_t)] − E_π[ā(s_t)]
    = (1−ρ_t)(E_rest − E_π) ≥ −2ε(1−ρ_t). Summing, Σ_t γᵗE_π[ā(s_t)] = 𝔸/(1−γ) and
    Σ_t γᵗ(1−ρ_t) = γα′/((1−γ)(1−γ(1−α′))), giving the bound. K&L state it for η = (1−γ)J with
    (1−γ)-scaled advantages: the factors cancel, so the same formula holds in both normalisations.
    All arguments are scalars (α′ is K&L's mixing weight = 1 − lecture α).
    """
    return alpha_kl / (1 - gamma) * (policy_adv - 2 * alpha_kl * gamma * eps / (1 - gamma * (1 - alpha_kl)))


@jax.jit
def cpi_bound(mdp: TabularMDP, pi: jax.Array, pi_prime: jax.Array, alpha_kl, gamma) -> jax.Array:
    """Theorem 4.1 bound (``kl_lower_bound``) for π_new = (1−α′)π + α′π′, computed exactly; scalar.

    pi, pi_prime: ``[S, A]``; alpha_kl: K&L's α′ (weight on π′). Kakade & Langford (2002).
    """
    check_policy_table("cpi_bound", mdp, pi)
    check_policy_table("cpi_bound", mdp, pi_prime, "pi_prime")
    adv = table_advantages(mdp, pi, gamma)
    a_bar = jnp.sum(pi_prime * adv, axis=1)
    big_a = table_state_distribution(mdp, pi, gamma) @ a_bar
    eps = jnp.max(jnp.abs(a_bar))
    return kl_lower_bound(big_a, eps, alpha_kl, gamma)


# ---------------------------------------------------------------------------------------------
# Q estimates and the CPI loop
# ---------------------------------------------------------------------------------------------

@functools.partial(jax.jit, static_argnames=("num_rollouts", "horizon"))
def mc_q_estimate(key, mdp: TabularMDP, pi: jax.Array, gamma, num_rollouts: int, horizon: int) -> jax.Array:
    """Monte-Carlo Q̂(s, a): mean of ``num_rollouts`` truncated returns Σ_{t<H} γᵗ r_t from every (s, a).

    The first action is a, then actions follow ``pi [S, A]``; returns ``[S, A]``. Bias ≤ γᴴ r_max/(1−γ).
    """
    check_policy_table("mc_q_estimate", mdp, pi)
    S, A = mdp.r.shape
    logp, logpi = jnp.log(mdp.P), jnp.log(pi)

    def one(key, s, a):
        def step(carry, k):
            s, a, disc, ret = carry
            k1, k2 = jax.random.split(k)
            ret = ret + disc * mdp.r[s, a]
            s = jax.random.categorical(k1, logp[s, a])
            a = jax.random.categorical(k2, logpi[s])
            return (s, a, disc * gamma, ret), None

        init = (s, a, jnp.ones((), mdp.r.dtype), jnp.zeros((), mdp.r.dtype))
        (_, _, _, ret), _ = jax.lax.scan(step, init, jax.random.split(key, horizon))
        return ret

    ss, aa = jnp.meshgrid(jnp.arange(S), jnp.arange(A), indexing="ij")
    keys = jax.random.split(key, S * A * num_rollouts).reshape(S, A, num_rollouts, -1)
    rets = jax.vmap(jax.vmap(jax.vmap(one, (0, None, None))))(keys, ss, aa)
    return jnp.mean(rets, axis=-1)


def exact_q(key, mdp: TabularMDP, pi: jax.Array, gamma, q: jax.Array) -> jax.Array:
    """The exact Q_π ``[S, A]`` as its own estimate (a ``run_cpi`` ``q_estimator``; ``key`` unused)."""
    return q


@functools.cache
def noisy_q(scale: float):
    """A ``run_cpi`` ``q_estimator``: Q̂ = Q_π + scale·N(0, I) ``[S, A]``, a stand-in for rollout estimates.

    ``scale`` is a python float; equal scales return the same function, so jit compiles once.
    """
    def estimate(key, mdp: TabularMDP, pi: jax.Array, gamma, q: jax.Array) -> jax.Array:
        return q + scale * jax.random.normal(key, q.shape, q.dtype)
    return estimate


@functools.cache
def monte_carlo_q(num_rollouts: int, horizon: int):
    """A ``run_cpi`` ``q_estimator``: ``mc_q_estimate`` with ``num_rollouts`` returns of ``horizon`` steps."""
    def estimate(key, mdp: TabularMDP, pi: jax.Array, gamma, q: jax.Array) -> jax.Array:
        return mc_q_estimate(key, mdp, pi, gamma, num_rollouts, horizon)
    return estimate


class CPIResult(NamedTuple):
    """Per-iteration traces of ``run_cpi`` (iteration axis first)."""
    J: jax.Array            # [num_iters + 1] exact J(π_k) = p₀ᵀV_{π_k}, k = 0..num_iters
    bound: jax.Array        # [num_iters] Theorem 4.1 bound for step k with π′ = greedy(Q̂_k)
    policy_adv: jax.Array   # [num_iters] exact 𝔸_{π_k}(greedy(Q̂_k))
    pi: jax.Array           # [S, A] final policy


def run_cpi(key, mdp: TabularMDP, pi0: jax.Array, alpha, gamma, num_iters: int,
            q_estimator: Callable = exact_q) -> CPIResult:
    """Conservative policy iteration (§11.11): π_{k+1} = α·π_k + (1−α)·greedy(Q̂_{π_k}), by lax.scan.

    ``q_estimator(key, mdp, pi, gamma, q) -> q̂ [S, A]`` gives Q̂ from the exact ``q = Q_π`` or by
    sampling: ``exact_q`` (default), ``noisy_q(scale)``, ``monte_carlo_q(num_rollouts, horizon)``
    or any such function (static under jit: pass the same object to reuse the compiled program).
    α is the lecture's weight on the old policy (α = 0 is approximate policy iteration); it may be
    traced, so ``jax.vmap`` over α works. pi0: ``[S, A]``. Kakade & Langford (2002).
    Jitted; ``num_iters`` and ``q_estimator`` are static.
    """
    check_policy_table("run_cpi", mdp, pi0, "pi0")
    ck.function("run_cpi", "q_estimator", q_estimator, "(key, mdp, pi, gamma, q) -> q_hat, e.g. noisy_q(0.3)")
    ck.python_int("run_cpi", "num_iters", num_iters)
    return _run_cpi(key, mdp, pi0, alpha, gamma, int(num_iters), q_estimator)


@functools.partial(jax.jit, static_argnames=("num_iters", "q_estimator"))
def _run_cpi(key, mdp, pi0, alpha, gamma, num_iters, q_estimator):
    alpha_kl = 1 - alpha

    def step(pi, k):
        v, q = table_values(mdp, pi, gamma)
        pi_prime = greedy_policy(q_estimator(k, mdp, pi, gamma, q))
        # Bound statistics from the same v, q (one solve each for V and d_π per iteration).
        a_bar = jnp.sum(pi_prime * (q - v[:, None]), axis=1)
        big_a = table_state_distribution(mdp, pi, gamma) @ a_bar
        bound = kl_lower_bound(big_a, jnp.max(jnp.abs(a_bar)), alpha_kl, gamma)
        return kl_mixture(pi, pi_prime, alpha_kl), (mdp.p0 @ v, bound, big_a)

    pi_final, (J, bound, adv) = jax.lax.scan(step, pi0, jax.random.split(key, num_iters))
    J = jnp.concatenate([J, table_return(mdp, pi_final, gamma)[None]])
    return CPIResult(J=J, bound=bound, policy_adv=adv, pi=pi_final)


# ---------------------------------------------------------------------------------------------
# CPI with features: a mixture of greedy linear-Q policies (for large MDPs such as Tetris)
# ---------------------------------------------------------------------------------------------

class GreedyMixture(NamedTuple):
    """CPI's policy after k updates: π_k = c₀·π₀ + Σ_j c_{j+1}·greedy(w_j) (§11.11), as a pytree.

    base     params of the base (stochastic) policy π₀
    weights  ``[K, d]`` linear Q̂ weights of the greedy components (row j used once count > j)
    coef     ``[K + 1]`` mixture coefficients, coef[0] on π₀; sums to 1
    count    int32 scalar, greedy components in use (≤ K)
    """
    base: object
    weights: jax.Array
    coef: jax.Array
    count: jax.Array


def greedy_mixture_init(base_params, num_features: int, max_components: int) -> GreedyMixture:
    """π₀ alone: room for ``max_components`` greedy components of ``num_features`` weights each."""
    ck.python_int("greedy_mixture_init", "num_features", num_features)
    ck.python_int("greedy_mixture_init", "max_components", max_components)
    coef = jnp.zeros((max_components + 1,), jnp.float32).at[0].set(1.0)
    return GreedyMixture(base_params, jnp.zeros((max_components, num_features), jnp.float32), coef,
                         jnp.zeros((), jnp.int32))


def add_greedy_component(mix: GreedyMixture, w: jax.Array, alpha) -> GreedyMixture:
    """CPI update π ← α·π + (1−α)·greedy(w) (§11.11, lecture convention: α on the old policy).

    ``w [d]`` are the weights of Q̂(s, a) = wᵀφ(s, a). α = 0 (approximate policy iteration) drops
    every earlier component. Requires a free slot (count < K); under jit a full mixture keeps its
    last slot overwritten, so size ``max_components`` to the number of updates.
    """
    d = mix.weights.shape[1]
    ck.shape("add_greedy_component", "w", w, (d,), f"[d] = [{d}] (the mixture's weight width)")
    k = jnp.minimum(mix.count, mix.weights.shape[0] - 1)
    coef = (alpha * mix.coef).at[k + 1].add(1.0 - alpha)
    return GreedyMixture(mix.base, mix.weights.at[k].set(w.astype(mix.weights.dtype)), coef,
                         jnp.minimum(mix.count + 1, mix.weights.shape[0]))


def _masked_argmax(z, mask):
    return jnp.argmax(z if mask is None else jnp.where(mask, z, -jnp.inf))


def greedy_mixture_policy(base: Policy, feature_scale=None) -> Policy:
    """A ``Policy`` over Gibbs-style obs ``{"features": [A, d], "mask": [A]}`` whose params are a ``GreedyMixture``.

    Per state (Kakade & Langford's per-state mixture), component j is drawn with probability
    coef[j]: j = 0 acts by ``base``; j ≥ 1 takes argmax_a w_{j−1}ᵀ D f(s, a) over allowed actions
    (D = diag(feature_scale), default I). ``log_prob`` is log Σ_j coef_j π_j(a|s); ``mode`` is the
    mixture's most probable action; ``dist`` gives the mixture's log-probabilities ``[A]``.
    """
    scale = None if feature_scale is None else jnp.asarray(feature_scale, jnp.float32)

    def feats(obs):
        f = obs["features"]
        return f if scale is None else f * scale

    def greedy_actions(mix, obs):                     # [K] argmax action of every component
        z = feats(obs) @ mix.weights.T                # [A, K]
        return jax.vmap(lambda col: _masked_argmax(col, obs.get("mask")), in_axes=1)(z)

    def log_probs(mix, obs):                          # [A] log π_mix(·|s)
        num_actions = obs["features"].shape[0]
        base_logp = jax.vmap(lambda a: base.log_prob(mix.base, obs, a))(jnp.arange(num_actions))
        greedy_p = jax.nn.one_hot(greedy_actions(mix, obs), num_actions)      # [K, A]
        p = mix.coef[0] * jnp.exp(base_logp) + mix.coef[1:] @ greedy_p
        return jnp.log(jnp.maximum(p, 1e-38))

    def sample(mix, obs, key):
        k_comp, k_base = jax.random.split(key)
        j = jax.random.categorical(k_comp, jnp.log(jnp.maximum(mix.coef, 1e-38)))
        j = jnp.where(mix.coef[j] > 0, j, 0)
        greedy = greedy_actions(mix, obs)[jnp.maximum(j - 1, 0)]
        return jnp.where(j == 0, base.sample(mix.base, obs, k_base), greedy).astype(jnp.int32)

    def entropy(mix, obs):
        lp = log_probs(mix, obs)
        p = jnp.exp(lp)
        return -jnp.sum(jnp.where(p > 1e-30, p * lp, 0.0))

    return Policy(init=lambda key: None, log_prob=lambda mix, obs, a: log_probs(mix, obs)[a],
                  sample=sample, entropy=entropy,
                  mode=lambda mix, obs: jnp.argmax(log_probs(mix, obs)).astype(jnp.int32),
                  dist=log_probs, discrete=True)


def fit_linear_q(features: jax.Array, targets: jax.Array, weights: jax.Array, ridge=1e-3) -> jax.Array:
    """Weighted ridge regression Q̂(s, a) = wᵀφ(s, a): argmin Σ_n u_n (wᵀφ_n − G_n)² + ridge·N_u·‖w‖².

    features ``[N, d]`` (φ of the visited pairs), targets ``[N]`` (Monte-Carlo returns G),
    weights ``[N]`` (u_n ≥ 0, 0 excludes a sample); N_u = Σ u. Returns ``w [d]``.
    """
    fn = "fit_linear_q"
    ck.rank(fn, "features", features, 2)
    n = features.shape[0]
    ck.shape(fn, "targets", targets, (n,), f"[N] = [{n}] (one per row of features)")
    ck.shape(fn, "weights", weights, (n,), f"[N] = [{n}] (one per row of features)")
    n_u = jnp.maximum(jnp.sum(weights), 1.0)
    fw = features * weights[:, None]
    gram = fw.T @ features / n_u + ridge * jnp.eye(features.shape[1], dtype=features.dtype)
    return jnp.linalg.solve(gram, fw.T @ targets / n_u)
