"""The estimator rows of ``pgjax reproduce`` can fail: each test checks a row's real verdict and
plants a defect in the pgjax code the row checks (monkeypatched), and the verdict turns to FAILS.
The statistical rows use fixed seeds, so each planted bias is sized to be seen at the fast-mode M."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax import envs
from pgjax.agents import objectives
from pgjax.core import estimators as est
from pgjax.lecture import exact
from pgjax.studies import reproduce
from pgjax.studies.reproduce import common


def test_the_absorbing_mdp_ends_episodes_and_its_episode_starts_match_sampling():
    """The `unbiased` row's problem: one terminal state (absorbing, zero reward, never a start), and
    the exact episode-start probabilities of its auto-reset sequences agree with sampled done flags."""
    mdp, theta, T = common._absorbing_problem()
    term = np.asarray(exact.terminal_states(mdp))
    assert term.tolist() == [False] * (len(term) - 1) + [True]
    assert float(mdp.p0[-1]) == 0.0 and float(jnp.abs(mdp.r[-1]).max()) == 0.0
    assert np.allclose(np.asarray(mdp.P.sum(-1)), 1.0, atol=1e-6)
    n = 20000
    s, _, _, done = jax.jit(common._reset_sequences, static_argnums=(2, 3))(mdp, theta, T, n, jax.random.PRNGKey(0))
    assert not np.any(np.asarray(s) == len(term) - 1)          # the terminal state is never acted in
    starts = np.asarray(jax.jit(common._episode_starts, static_argnums=2)(mdp, theta, T))
    sampled = np.concatenate([[1.0], np.asarray(done)[:, :-1].mean(0)])
    se = np.sqrt(starts * (1 - starts) / n) + 1e-12
    assert starts[1:].sum() > 1.0 and np.all(np.abs(sampled - starts) < 4.5 * se), (sampled, starts)
    v = exact.finite_horizon_values(mdp, theta, T)[1]       # the reference reads J_(T−t) as p0ᵀV_t
    for t in (0, T // 2, T - 1):
        assert abs(float(v[t] @ mdp.p0 - exact.finite_horizon_return(mdp, theta, T - t))) < 1e-5


@pytest.mark.long   # four runs of the row: 7 s measured warm, 45 s on busy shared cores
def test_unbiased_holds_and_fails_when_an_estimator_mishandles_episode_ends(monkeypatch):
    assert reproduce.unbiased_estimators(True)["verdict"] == reproduce.HOLDS
    elig = est.eligibility_trace_loss
    monkeypatch.setattr(est, "eligibility_trace_loss", lambda lp, r, d, g: elig(lp, r, jnp.zeros_like(d), g))
    assert reproduce.unbiased_estimators(True)["verdict"] == reproduce.FAILS   # Alg. 21's trace not restarted
    monkeypatch.setattr(est, "eligibility_trace_loss", elig)
    rtg = est.reward_to_go_loss
    monkeypatch.setattr(est, "reward_to_go_loss", lambda lp, r, d, *a, **k: rtg(lp, r, jnp.zeros_like(d), *a, **k))
    assert reproduce.unbiased_estimators(True)["verdict"] == reproduce.FAILS   # G_t runs past the episode end
    monkeypatch.setattr(est, "reward_to_go_loss", rtg)
    mean = est.batch_mean_baseline
    monkeypatch.setattr(est, "batch_mean_baseline", lambda g, leave_one_out=True: mean(g, leave_one_out=False))
    assert reproduce.unbiased_estimators(True)["verdict"] == reproduce.FAILS   # b_t includes the sequence itself


@pytest.mark.long   # two runs of the row through `diagnose`: 8 s measured warm, 75 s on busy shared cores
def test_variance_holds_and_fails_when_the_time_baseline_is_lost(monkeypatch):
    assert reproduce.variance_ordering(True)["verdict"] == reproduce.HOLDS
    monkeypatch.setattr(est, "batch_mean_baseline", lambda g, leave_one_out=True: jnp.zeros_like(g))
    assert reproduce.variance_ordering(True)["verdict"] == reproduce.FAILS


def test_worked_example_fails_on_a_wrong_exact_gradient_or_a_biased_reinforce(monkeypatch):
    """The real verdict is checked by test_reproduce's cheap-claims test; here the exact bandit
    gradient 1 % off, and REINFORCE's returns 20 % too large (seen at M = 20000 one-step episodes)."""
    grad = envs.bandit_exact_gradient
    monkeypatch.setattr(envs, "bandit_exact_gradient", lambda *a: 1.01 * grad(*a))
    assert reproduce.worked_example(True)["verdict"] == reproduce.FAILS
    monkeypatch.setattr(envs, "bandit_exact_gradient", grad)
    returns = est.episode_returns
    monkeypatch.setattr(est, "episode_returns", lambda *a, **k: 1.2 * returns(*a, **k))
    assert reproduce.worked_example(True)["verdict"] == reproduce.FAILS


@pytest.mark.long   # two runs of the row through `diagnose`: 9 s measured warm, 90 s on busy shared cores
def test_gamma_t_bias_holds_and_fails_when_the_gamma_t_weight_is_lost(monkeypatch):
    assert reproduce.discounted_reward_to_go_bias(True)["verdict"] == reproduce.HOLDS
    monkeypatch.setattr(objectives, "discount_weights", lambda traj, hp: jnp.ones_like(traj.reward))
    assert reproduce.discounted_reward_to_go_bias(True)["verdict"] == reproduce.FAILS


def test_alg21_scale_fails_when_delta_is_a_sum_or_the_exact_gradient_is_off(monkeypatch):
    """The real verdict (holds) is checked by test_reproduce's cheap-claims test. Δ planted as the
    running sum (T × the mean: it would estimate ∇J, as the lecture reads it), and the exact ∇J
    planted 1.5× too large (the scale along ∇J sees it; the components alone did not)."""
    elig = est.eligibility_trace_loss
    monkeypatch.setattr(est, "eligibility_trace_loss", lambda lp, *a: lp.shape[0] * elig(lp, *a))
    assert reproduce.eligibility_trace_scale(True)["verdict"] == reproduce.FAILS
    monkeypatch.setattr(est, "eligibility_trace_loss", elig)
    grad = exact.finite_horizon_gradient
    monkeypatch.setattr(exact, "finite_horizon_gradient", lambda *a: 1.5 * grad(*a))
    assert reproduce.eligibility_trace_scale(True)["verdict"] == reproduce.FAILS


@pytest.mark.long   # 40,000 episodes twice; ≈ 14 s cold
def test_exact_critics_holds_and_fails_on_a_gae_that_loses_the_last_reward_or_a_scaled_q(monkeypatch):
    assert reproduce.exact_critics_unbiased(True)["verdict"] == reproduce.HOLDS
    gae = est.gae_advantages
    monkeypatch.setattr(est, "gae_advantages", lambda r, *a: gae(r.at[-1].set(0.0), *a))
    assert reproduce.exact_critics_unbiased(True)["verdict"] == reproduce.FAILS
    monkeypatch.setattr(est, "gae_advantages", gae)
    q_loss = est.q_actor_critic_loss
    monkeypatch.setattr(est, "q_actor_critic_loss", lambda lp, q, b=None: q_loss(lp, 1.2 * q, b))
    assert reproduce.exact_critics_unbiased(True)["verdict"] == reproduce.FAILS
