"""Rows for §11.4–11.8: the Monte Carlo estimators and critics against the exact gradient of a tabular MDP."""
from __future__ import annotations

import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.core import estimators as est
from pgjax.envs import bandit_exact_gradient, make
from pgjax.lecture import exact
from pgjax.studies import diagnostics
from pgjax.studies.reproduce.common import FAILS, ERRATUM, _verdict, _rows, MC, _tabular_episode, _tabular_problem


def unbiased_estimators(fast: bool, out: str = "") -> dict:
    """REINFORCE, reward-to-go, a learned-V baseline, the time baseline and Alg. 21 (×T) are
    unbiased for ∇J of the finite-horizon tabular MDP (γ = 1)."""
    M = 400 if fast else 2000
    rows = _rows("tabular", MC, (4,), M)
    z = {m: rows[m, 4]["bias_max_z"] for m in MC}
    bound = rows[MC[0], 4]["z_bound"]
    return dict(reference=f"exact ∇J (pgjax.lecture.exact, finite horizon T = 10); "
                          f"Bonferroni bound |z| < {bound:.2f} (α = 0.01)",
                measured="max |z| at N = 4, " + f"M = {M}: " + ", ".join(f"{m} {v:.2f}" for m, v in z.items()),
                verdict=_verdict(all(rows[m, 4]["unbiased"] for m in MC)))


def variance_ordering(fast: bool, out: str = "") -> dict:
    """Reward-to-go has less variance than the total return, and a baseline less than reward-to-go."""
    M = 400 if fast else 2000
    rows = _rows("tabular", ("reinforce", "reward_to_go", "time_baseline"), (4,), M)
    v = {m: rows[m, 4]["var_trace"] for m in ("reinforce", "reward_to_go", "time_baseline")}
    se = 2 * math.sqrt(2 / (M - 1))   # relative s.e. of a variance estimate, ×2: a loose band
    ok = v["reinforce"] > v["reward_to_go"] * (1 + se) and v["reward_to_go"] > v["time_baseline"] * (1 + se)
    return dict(reference="§11.5's ordering: tr Cov(total) > tr Cov(reward-to-go) > tr Cov(baseline)",
                measured=", ".join(f"{m} {x:.3g}" for m, x in v.items())
                         + f" (N = 4, M = {M}; ±{100 * se / 2:.0f}% s.e.)",
                verdict=_verdict(ok))


def worked_example(fast: bool, out: str = "") -> dict:
    """§11.8's two-action example: at θ = 1 the gradient is ≈ −20.79."""
    M = 2000 if fast else 20000
    r = _rows("two_action", ("reinforce",), (1,), M, policy_params=jnp.ones(1))["reinforce", 1]
    g = float(bandit_exact_gradient(make("two_action", episode_length=1).unwrapped, jnp.ones(1), 1, 1.0)[0])
    return dict(reference="the lecture's −20.79",
                measured=f"exact {g:.4f}; REINFORCE from {M} one-step episodes: bias |z| {r['bias_max_z']:.2f}, "
                         f"relative bias {r['bias_rel']:.3f} ± {math.sqrt(r['var_trace'] / M) / abs(g):.3f}",
                verdict=_verdict(abs(g + 20.79) < 0.01 and r["unbiased"]))


def discounted_reward_to_go_bias(fast: bool, out: str = "") -> dict:
    """With γ < 1 the common Σ_t ∇log π_t G_t is biased for ∇J_γ; weighting by γᵗ removes it."""
    M = 600 if fast else 3000
    listed = diagnostics.diagnose("tabular", ["reinforce", "reward_to_go"], (2, 8, 32), M, gamma=0.5)
    rows = {(diagnostics.label(r), r["N"]): r for r in listed}
    c, w = rows["reward_to_go", 8], rows["reward_to_go (γᵗ)", 8]
    figure = None
    if out:
        figure = "gamma_t_bias.png"
        diagnostics.plot(listed, os.path.join(out, figure), f"tabular, γ = 0.5, {M} estimates per N")
    return dict(reference="Nota & Thomas (2020): the common estimator is not the gradient of any objective",
                measured=f"γ = 0.5, N = 8, M = {M}: common max |z| {c['bias_max_z']:.1f}, relative bias "
                         f"{c['bias_rel']:.2f}; γᵗ-weighted max |z| {w['bias_max_z']:.2f} (bound {w['z_bound']:.2f})",
                verdict=_verdict(not c["unbiased"] and w["unbiased"]), figure=figure)


def eligibility_trace_scale(fast: bool, out: str = "") -> dict:
    """Alg. 21 as printed: its Δ estimates ∇J / T, not ∇J."""
    T, M = 10, (2000 if fast else 20000)
    mdp = exact.random_mdp(jax.random.PRNGKey(0))
    theta = jnp.zeros(mdp.features.shape[-1])

    def one(k):
        _, _, r, _, lp = _tabular_episode(mdp, theta, T, k)
        return -jax.grad(lambda th: est.eligibility_trace_loss(lp(th), r, jnp.zeros(T), 1.0))(theta)
    d = np.asarray(jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(1), M)), np.float64)
    g = np.asarray(exact.finite_horizon_gradient(mdp, theta, T), np.float64)
    proj = d @ g / (g @ g)       # each Δ projected on ∇J: mean 1/T if E[Δ] = ∇J/T
    ratio, se = float(proj.mean()), float(proj.std(ddof=1) / math.sqrt(M))
    return dict(reference="exact ∇J of the tabular MDP (T = 10); the lecture reads Δ as ∇J",
                measured=f"E[Δ]·∇J/‖∇J‖² = {ratio:.4f} ± {se:.4f} (1/T = {1 / T:.4f}; 1 if Δ estimated ∇J), M = {M}",
                verdict=ERRATUM if abs(ratio - 1 / T) < 3 * se and abs(ratio - 1) > 10 * se else FAILS,
                note="Alg. 21's update Δ ← Δ + (r_t·e − Δ)/(t + 1) keeps the running mean (1/T) Σ_t r_t e_t, "
                     "so E[Δ] = ∇J/T; Σ_t r_t e_t (T·Δ) is the unbiased estimate. pgjax's `eligibility` "
                     "objective multiplies Δ by T (the `unbiased` row).")


def exact_critics_unbiased(fast: bool, out: str = "") -> dict:
    """GAE(λ = 1) with the exact V_t and actor-critic with the exact Q_t are unbiased for ∇J."""
    mdp, theta, T = _tabular_problem()
    M = 10000 if fast else 40000
    q, v = exact.finite_horizon_values(mdp, theta, T)

    def one(k):
        s, a, r, s2, lp = _tabular_episode(mdp, theta, T, k)
        t = jnp.arange(T)
        v_t = v[t, s]
        v_next = jnp.where(t < T - 1, v[jnp.minimum(t + 1, T - 1), s2], 0.0)
        adv = est.gae_advantages(r, v_t, v_next, jnp.zeros(T), jnp.zeros(T).at[-1].set(1.0), 1.0, 1.0)
        g_gae = -jax.grad(lambda th: est.actor_critic_loss(lp(th), adv))(theta)
        g_q = -jax.grad(lambda th: est.q_actor_critic_loss(lp(th), q[t, s, a]))(theta)
        return g_gae, g_q
    g_gae, g_q = jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(4), M))
    g = exact.finite_horizon_gradient(mdp, theta, T)
    a, b = diagnostics.summarise(g_gae, g), diagnostics.summarise(g_q, g)
    return dict(reference=f"exact ∇J (T = 10); Bonferroni bound |z| < {a['z_bound']:.2f}",
                measured=f"M = {M} episodes: GAE(λ = 1, exact V_t) max |z| {a['bias_max_z']:.2f}, tr Cov "
                         f"{a['var_trace']:.3g}; actor-critic (exact Q_t) max |z| {b['bias_max_z']:.2f}, "
                         f"tr Cov {b['var_trace']:.3g}",
                verdict=_verdict(a["unbiased"] and b["unbiased"]))

