"""Rows for §11.4–11.8: the Monte Carlo estimators and critics against the exact gradient of a tabular MDP."""
from __future__ import annotations

import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.core import estimators as est
from pgjax import envs
from pgjax.lecture import exact
from pgjax.studies import diagnostics
from pgjax.core.policies import gibbs
from pgjax.studies.reproduce.common import (_absorbing_problem, _episode_starts,
    _episodic_gradient, _reset_sequences, _rows, _sequence_gradient, _tabular_episode, _tabular_problem, _verdict)

QUOTED = ("−20.79",)
"""Numbers the rows' text quotes rather than computes: the lecture's −20.79 (§11.8's example)."""


def _fitted_baseline(mdp, theta, T: int, M: int, key):
    """V̂ ``[T, S]``: the least-squares fit of the reward-to-go (restarted at episode ends) on one-hot
    (t, s) features, i.e. its mean over the visits of s at step t in M auto-reset sequences drawn
    with ``key`` (0 where never visited); numpy, so the fit does not use the estimators it serves."""
    s, _, r, done = jax.jit(_reset_sequences, static_argnums=(2, 3))(mdp, theta, T, M, key)
    s, r, keep = np.asarray(s), np.asarray(r, np.float64), 1.0 - np.asarray(done, np.float64)
    g = np.zeros_like(r)
    for t in range(T - 1, -1, -1):
        g[:, t] = r[:, t] + (keep[:, t] * g[:, t + 1] if t + 1 < T else 0.0)
    S = mdp.p0.shape[0]
    total, count = np.zeros((T, S)), np.zeros((T, S))
    np.add.at(total, (np.broadcast_to(np.arange(T), s.shape), s), g)
    np.add.at(count, (np.broadcast_to(np.arange(T), s.shape), s), 1.0)
    return np.where(count > 0, total / np.maximum(count, 1.0), 0.0), count


ALPHA = 0.01   # the family-wise level of every bias test in these rows

UNBIASED = ("reinforce", "reward_to_go", "baseline", "time_baseline", "eligibility")


def _monte_carlo_estimates(mdp, theta, T: int, N: int, M: int, key, v_hat) -> dict:
    """``{name: [M, P]}``: each of ``UNBIASED`` from its own M batches of N auto-reset sequences
    (independent keys), ĝ = −(1/N) Σ_i ∇ loss_i with pgjax's losses (``pgjax.core.estimators``);
    ``baseline`` subtracts ``v_hat[t, s_t]``, ``time_baseline`` the leave-one-out batch mean of the
    reward-to-go at step t, ``eligibility`` is T × Alg. 21's Δ."""
    t = jnp.arange(T)
    v_hat = jnp.asarray(v_hat, mdp.r.dtype)
    rtg = jax.vmap(lambda r_, d_: est.reward_to_go(r_, 1.0 - d_))
    loss = {"reinforce": lambda lp, r, d, s, g: est.reinforce_loss(lp, r, d),
            "reward_to_go": lambda lp, r, d, s, g: est.reward_to_go_loss(lp, r, d),
            "baseline": lambda lp, r, d, s, g: est.baseline_loss(lp, r, d, v_hat[t, s]),
            "time_baseline": lambda lp, r, d, s, g: est.baseline_loss(lp, r, d, g),
            "eligibility": lambda lp, r, d, s, g: T * est.eligibility_trace_loss(lp, r, d, 1.0)}

    def batch(name, s, a, r, done):
        b = est.batch_mean_baseline(rtg(r, done)) if name == "time_baseline" else jnp.zeros_like(r)
        lps = lambda th: jax.vmap(jax.vmap(lambda s_, a_: gibbs.log_prob(th, mdp.features[s_], a_)))(s, a)
        return -jax.grad(lambda th: jnp.mean(jax.vmap(loss[name])(lps(th), r, done, s, b)))(theta)

    @jax.jit
    def all_estimates(key):
        out = {}
        for i, m in enumerate(UNBIASED):
            seqs = [x.reshape(M, N, T) for x in _reset_sequences(mdp, theta, T, M * N, jax.random.fold_in(key, i))]
            out[m] = jax.vmap(lambda *xs, m=m: batch(m, *xs))(*seqs)
        return out
    return {m: np.asarray(x, np.float64) for m, x in all_estimates(key).items()}


def unbiased_estimators(fast: bool, out: str = "") -> dict:
    """REINFORCE, reward-to-go, a fitted-V baseline, the time baseline and Alg. 21 (×T) are unbiased
    for the policy gradient on sequences where episodes end (γ = 1): each estimator from its own
    sequences, against the exact gradient of the absorbing MDP (``_episodic_gradient``)."""
    mdp, theta, T = _absorbing_problem()
    N, M = 4, (400 if fast else 2000)
    key = jax.random.PRNGKey(1)
    v_hat, count = _fitted_baseline(mdp, theta, T, N * M, jax.random.fold_in(key, 100))

    @jax.jit
    def exact_parts(th):   # one compilation for the exact side
        return (_episodic_gradient(mdp, th, T), _sequence_gradient(mdp, th, T), _episode_starts(mdp, th, T),
                exact.finite_horizon_values(mdp, th, T)[1])
    g, g_seq, starts, v_exact = exact_parts(theta)
    gap = float(jnp.linalg.norm(g_seq - g) / jnp.linalg.norm(g))
    ends = float(jnp.sum(starts[1:]))
    v_err = float(np.max(np.abs(v_hat - np.asarray(v_exact))[count > 0]))
    ests = _monte_carlo_estimates(mdp, theta, T, N, M, key, v_hat)
    alpha = ALPHA / len(UNBIASED)   # Bonferroni over every component of the five, tested together
    rows = {m: diagnostics.summarise(ests[m], g, alpha) for m in UNBIASED}
    return dict(reference=f"exact Σ_t Pr(an episode starts at t)·∇J_(T−t), the gradient each episode's share "
                          f"targets (pgjax.lecture.exact: absorbing terminal state; sequences of T = {T} steps "
                          f"with auto-reset); Bonferroni over the five, |t| < {rows[UNBIASED[0]]['z_bound']:.2f} "
                          f"(α = {ALPHA})",
                measured=f"N = {N}, M = {M} batches per estimator, {ends:.2f} episode ends per sequence "
                         f"(exact): max |t| " + ", ".join(f"{m} {r['bias_max_z']:.2f}" for m, r in rows.items())
                         + f"; tr Cov reward-to-go {rows['reward_to_go']['var_trace']:.3g}, fitted baseline "
                         f"{rows['baseline']['var_trace']:.3g}",
                verdict=_verdict(all(r["unbiased"] for r in rows.values())),
                note=f"The baseline V̂(t, s) is the mean reward-to-go at (t, s) over {N * M} separate sequences "
                     f"(max |V̂ − V_t| {v_err:.3f} against the exact V_t "
                     f"where visited). Ignoring episode ends would estimate the gradient of the whole "
                     f"sequence's return, {gap:.2f} × ‖∇‖ away (exact): the check sees the done flags.")


def variance_ordering(fast: bool, out: str = "") -> dict:
    """Reward-to-go has less variance than the total return, and a baseline less than reward-to-go."""
    M, N = (400 if fast else 2000), 4
    rows = _rows("tabular", ("reinforce", "reward_to_go", "time_baseline"), (N,), M)
    v = {m: rows[m, N]["var_trace"] for m in ("reinforce", "reward_to_go", "time_baseline")}
    se = 2 * math.sqrt(2 / (M - 1))   # relative s.e. of a variance estimate, ×2: a loose band
    ok = v["reinforce"] > v["reward_to_go"] * (1 + se) and v["reward_to_go"] > v["time_baseline"] * (1 + se)
    return dict(reference="§11.5's ordering: tr Cov(total) > tr Cov(reward-to-go) > tr Cov(baseline)",
                measured=", ".join(f"{m} {x:.3g}" for m, x in v.items())
                         + f" (N = {N}, M = {M}; ±{100 * se / 2:.0f}% s.e.)",
                verdict=_verdict(ok))


def worked_example(fast: bool, out: str = "") -> dict:
    """§11.8's two-action example: at θ = 1 the gradient is ≈ −20.79."""
    M = 20000 if fast else 200000   # one-step episodes are cheap: enough to see a 10 % bias
    r = _rows("two_action", ("reinforce",), (1,), M, policy_params=jnp.ones(1))["reinforce", 1]
    g = float(envs.bandit_exact_gradient(envs.make("two_action", episode_length=1).unwrapped, jnp.ones(1), 1, 1.0)[0])
    return dict(reference="the lecture's −20.79",
                measured=f"exact {g:.4f}; REINFORCE from {M} one-step episodes: bias |t| {r['bias_max_z']:.2f} "
                         f"(bound {r['z_bound']:.2f}), relative bias {r['bias_rel']:.3f} ± "
                         f"{math.sqrt(r['var_trace'] / M) / abs(g):.3f}",
                verdict=_verdict(abs(g + 20.79) < 0.01 and r["unbiased"]))


def discounted_reward_to_go_bias(fast: bool, out: str = "") -> dict:
    """With γ < 1 the common Σ_t ∇log π_t G_t is biased for ∇J_γ, J_γ = E Σ_t γᵗ r_t; weighting step t
    by γᵗ removes the bias (what is measured: both biases against the exact ∇J_γ)."""
    M, N, gamma = (600 if fast else 3000), 8, 0.5
    ns = (N,) if fast else (2, N, 32)   # the verdict reads N; the others draw the figure's trend
    listed = diagnostics.diagnose("tabular", ["reinforce", "reward_to_go"], ns, M, gamma=gamma)
    rows = {(diagnostics.label(r), r["N"]): r for r in listed}
    c, w = rows["reward_to_go", N], rows["reward_to_go (γᵗ)", N]
    figure = None
    if out:
        figure = "gamma_t_bias.png"
        diagnostics.plot(listed, os.path.join(out, figure), f"tabular, γ = {gamma:g}, {M} estimates per N")
    return dict(reference="exact ∇J_γ of J_γ = E Σ_t γᵗ r_t (pgjax.lecture.exact); the γᵗ weight of Thomas's "
                          "and of Sutton & Barto's episodic REINFORCE",
                measured=f"γ = {gamma:g}, N = {N}, M = {M}: common max |t| {c['bias_max_z']:.1f}, relative bias "
                         f"{c['bias_rel']:.2f}; γᵗ-weighted max |t| {w['bias_max_z']:.2f} (bound {w['z_bound']:.2f})",
                verdict=_verdict(not c["unbiased"] and w["unbiased"]), figure=figure,
                note="The row measures the bias of the common estimator for ∇J_γ and its absence with γᵗ. "
                     "Nota & Thomas show further that the common update is the gradient of no objective at "
                     "all; that is not measured here.")


def eligibility_trace_scale(fast: bool, out: str = "") -> dict:
    """Alg. 21's running average Δ estimates ∇J/T, the gradient of the average reward per step
    (GPOMDP): holds when the Student-t check of E[Δ] = ∇J/T passes and the one of E[Δ] = ∇J rejects
    (else the sample could not tell the two apart)."""
    T, M = 10, (5000 if fast else 50000)
    mdp = exact.random_mdp(jax.random.PRNGKey(0))
    theta = jnp.zeros(mdp.features.shape[-1])

    def one(k):
        _, _, r, _, lp = _tabular_episode(mdp, theta, T, k)
        return -jax.grad(lambda th: est.eligibility_trace_loss(lp(th), r, jnp.zeros(T), 1.0))(theta)
    d = np.asarray(jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(1), M)), np.float64)
    g = np.asarray(exact.finite_horizon_gradient(mdp, theta, T), np.float64)
    avg, full = diagnostics.summarise(d, g / T, ALPHA), diagnostics.summarise(d, g, ALPHA)
    proj = d @ g / (g @ g)       # each Δ projected on ∇J: mean 1/T if E[Δ] = ∇J/T, 1 if E[Δ] = ∇J
    ratio, se = float(proj.mean()), float(proj.std(ddof=1) / math.sqrt(M))
    q = diagnostics.z_bound(1, M, ALPHA)   # the two-sided t quantile for the scale
    scale_ok = abs(ratio - 1 / T) < q * se and abs(ratio - 1) > q * se
    return dict(reference=f"exact ∇J of the tabular MDP (T = {T}), ∇J/T the average-reward gradient; "
                          f"Bonferroni bound |t| < {avg['z_bound']:.2f} over components, |t| < {q:.2f} for the "
                          f"scale (α = {ALPHA} each)",
                measured=f"M = {M} episodes: max |t| of E[Δ] − ∇J/T {avg['bias_max_z']:.2f}, of E[Δ] − ∇J "
                         f"{full['bias_max_z']:.1f}; scale E[Δ]·∇J/‖∇J‖² = {ratio:.4f} ± {se:.4f} "
                         f"(1/T = {1 / T:.4f})",
                verdict=_verdict(avg["unbiased"] and not full["unbiased"] and scale_ok),
                note="Alg. 21 is GPOMDP (Baxter & Bartlett): Δ ← Δ + (r_t·e − Δ)/(t + 1) keeps the running mean "
                     "(1/T) Σ_t r_t e_t, whose expectation is ∇(J/T), the gradient of the average reward that "
                     "§11.8 speaks of; the row measures E[Δ] against ∇J/T and ∇J, and its scale along ∇J. "
                     "pgjax's `eligibility` objective multiplies Δ by T, a step-size convention that makes it "
                     "estimate ∇J (the `unbiased` row).")


def exact_critics_unbiased(fast: bool, out: str = "") -> dict:
    """GAE(λ = 1) with the exact V_t and actor-critic with the exact Q_t are unbiased for ∇J."""
    mdp, theta, T = _tabular_problem()
    M = 10000 if fast else 40000
    gamma, lam = 1.0, 1.0   # the finite-horizon J; λ = 1: GAE's advantage is the reward-to-go minus V_t
    q, v = exact.finite_horizon_values(mdp, theta, T)

    def one(k):
        s, a, r, s2, lp = _tabular_episode(mdp, theta, T, k)
        t = jnp.arange(T)
        v_t = v[t, s]
        v_next = jnp.where(t < T - 1, v[jnp.minimum(t + 1, T - 1), s2], 0.0)
        adv = est.gae_advantages(r, v_t, v_next, jnp.zeros(T), jnp.zeros(T).at[-1].set(1.0), gamma, lam)
        g_gae = -jax.grad(lambda th: est.actor_critic_loss(lp(th), adv))(theta)
        g_q = -jax.grad(lambda th: est.q_actor_critic_loss(lp(th), q[t, s, a]))(theta)
        return g_gae, g_q
    g_gae, g_q = jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(4), M))
    g = exact.finite_horizon_gradient(mdp, theta, T)
    a, b = diagnostics.summarise(g_gae, g, ALPHA), diagnostics.summarise(g_q, g, ALPHA)
    return dict(reference=f"exact ∇J (T = {T}); Bonferroni bound |t| < {a['z_bound']:.2f} (α = {ALPHA})",
                measured=f"M = {M} episodes: GAE(λ = {lam:g}, γ = {gamma:g}, exact V_t) max |t| "
                         f"{a['bias_max_z']:.2f}, tr Cov "
                         f"{a['var_trace']:.3g}; actor-critic (exact Q_t) max |t| {b['bias_max_z']:.2f}, "
                         f"tr Cov {b['var_trace']:.3g}",
                verdict=_verdict(a["unbiased"] and b["unbiased"]))

