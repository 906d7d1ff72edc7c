"""Rollout: shapes, auto-reset with the true next observation, termination vs truncation, determinism."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax import envs
from pgjax.core.policies import gaussian_mlp_policy, gibbs_policy
from pgjax.agents.rollout import clip_to_box, evaluate, evaluate_episodes, reset, rollout

roll = jax.jit(rollout, static_argnums=(0, 1, 5, 6))


def _tabular(ep_len=3):
    return envs.make("tabular", episode_length=ep_len, num_states=5, num_actions=2, seed=3)


def test_shapes_and_time_major_layout():
    env = _tabular()
    pol = gibbs_policy(10)
    st = reset(env, jax.random.PRNGKey(0), 6)
    _, tr = roll(env, pol, pol.init(None), st, jax.random.PRNGKey(1), 7)
    assert tr.obs["features"].shape == (7, 6, 2, 10)
    assert tr.action.shape == tr.reward.shape == tr.log_prob.shape == (7, 6)
    assert tr.terminated.shape == tr.truncated.shape == tr.time.shape == (7, 6)
    assert tr.next_obs["value_features"].shape == (7, 6, 5)


def test_auto_reset_keeps_true_next_obs_and_restarts_time():
    env = _tabular(ep_len=3)
    pol = gibbs_policy(10)
    st0 = reset(env, jax.random.PRNGKey(0), 4)
    _, tr = roll(env, pol, pol.init(None), st0, jax.random.PRNGKey(1), 9)
    s = np.asarray(jnp.argmax(tr.obs["value_features"], -1))
    ns = np.asarray(jnp.argmax(tr.next_obs["value_features"], -1))
    np.testing.assert_array_equal(np.asarray(tr.time[:, 0]), [0, 1, 2] * 3)
    np.testing.assert_array_equal(np.asarray(tr.truncated[:, 0]), [0, 0, 1] * 3)
    assert float(jnp.sum(tr.terminated)) == 0.0          # tabular env: no terminal states
    first = np.asarray(jnp.argmax(st0.obs["value_features"], -1))
    for t in range(8):
        if tr.truncated[t, 0]:
            np.testing.assert_array_equal(s[t + 1], first)   # reset to the episode's first state
        else:
            np.testing.assert_array_equal(s[t + 1], ns[t])   # otherwise next obs is the next state
    # the log-probs recorded are the policy's
    np.testing.assert_allclose(np.asarray(tr.log_prob), np.log(0.5), rtol=1e-6)


def test_rollout_is_deterministic_for_a_fixed_key():
    env = _tabular()
    pol = gibbs_policy(10)
    theta = jnp.linspace(-1, 1, 10)
    st = reset(env, jax.random.PRNGKey(0), 3)
    a = roll(env, pol, theta, st, jax.random.PRNGKey(5), 6)[1]
    b = roll(env, pol, theta, st, jax.random.PRNGKey(5), 6)[1]
    c = roll(env, pol, theta, st, jax.random.PRNGKey(6), 6)[1]
    jax.tree.map(np.testing.assert_array_equal, a, b)
    assert not np.array_equal(np.asarray(a.action), np.asarray(c.action))


def test_reset_rejects_nonpositive_batch():
    with pytest.raises(ValueError, match="num_envs"):
        reset(_tabular(), jax.random.PRNGKey(0), 0)


@pytest.mark.long   # ≈ 23 s cold (an MJX compile); make test keeps the wrappers' promise through the same
# wrap_for_training chain: test_gymnax.py::test_an_episode_truncated_at_the_limit_matches_gymnax and
# ::test_terminating_on_the_limit_step_is_termination_as_in_brax
def test_brax_inverted_pendulum_termination_vs_truncation():
    env = envs.make("inverted_pendulum", episode_length=20, backend="spring")  # the wrappers, not MJX, are tested
    pol = gaussian_mlp_policy(env.observation_size, env.action_size, (8,), init_log_std=-1.5)
    params = pol.init(jax.random.PRNGKey(0))
    st = reset(env, jax.random.PRNGKey(1), 16)
    _, tr = roll(env, pol, params, st, jax.random.PRNGKey(2), 64, clip_to_box)
    term, trunc = np.asarray(tr.terminated), np.asarray(tr.truncated)
    assert tr.obs.shape == (64, 16, 4) and tr.action.shape == (64, 16, 1)
    assert term.sum() > 0 and trunc.sum() > 0            # random actions topple some poles
    assert np.all(term * trunc == 0)
    assert np.all(np.asarray(tr.time)[trunc > 0] == 19)  # truncation exactly at the time limit
    # a terminated step's true next obs has the pole beyond Brax's 0.2 rad limit
    angles = np.abs(np.asarray(tr.next_obs)[..., 1])
    assert np.all(angles[term > 0] > 0.2)
    np.testing.assert_array_equal(np.isfinite(np.asarray(tr.reward)), True)


def test_evaluate_counts_only_the_first_episode():
    env = envs.make("two_action")
    pol = gibbs_policy(1)
    # θ = -1 prefers action 1 (feature 1 < 3) whose reward is 100; one-step episodes
    ret = jax.jit(evaluate, static_argnums=(0, 1, 4, 5))(env, pol, jnp.array([-1.0]), jax.random.PRNGKey(0), 3, 5)
    np.testing.assert_allclose(np.asarray(ret), [100.0] * 3)


def test_stochastic_evaluate_matches_closed_form():
    # Two-action bandit, θ = 0.3: π(a₀) = e^0.9 / (e^0.9 + e^0.3); E[r] = π(a₀)·1 + π(a₁)·100.
    env = envs.make("two_action")
    pol = gibbs_policy(1)
    theta, n = jnp.array([0.3]), 4000
    p0 = np.exp(0.9) / (np.exp(0.9) + np.exp(0.3))
    mean, sd = p0 * 1 + (1 - p0) * 100, 99 * np.sqrt(p0 * (1 - p0))
    ret = jax.jit(evaluate, static_argnums=(0, 1, 4, 5, 7))(env, pol, theta, jax.random.PRNGKey(3), n, 2, None, False)
    ep = jax.jit(evaluate_episodes, static_argnums=(0, 1, 4, 5, 6, 7, 8))(
        env, pol, theta, jax.random.PRNGKey(4), n, 5, 1, None, False)
    for r in (np.asarray(ret), np.asarray(ep.returns)):
        assert abs(r.mean() - mean) < 4 * sd / np.sqrt(n), (r.mean(), mean)
    np.testing.assert_array_equal(np.asarray(ep.lengths), 1.0)
    np.testing.assert_array_equal(np.asarray(ep.ended), 1.0)


def test_evaluate_episodes_stops_at_episode_end_or_limit():
    env = _tabular(ep_len=3)
    pol = gibbs_policy(10)
    theta = jax.random.normal(jax.random.PRNGKey(0), (10,))
    ev = jax.jit(evaluate_episodes, static_argnums=(0, 1, 4, 5, 6))
    full = ev(env, pol, theta, jax.random.PRNGKey(1), 5, 10, 4)       # 3-step episodes, chunks of 4
    ref = evaluate(env, pol, theta, jax.random.PRNGKey(1), 5, 10)
    np.testing.assert_allclose(np.asarray(full.returns), np.asarray(ref), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(full.lengths), 3.0)
    np.testing.assert_array_equal(np.asarray(full.ended), 1.0)
    cut = ev(env, pol, theta, jax.random.PRNGKey(1), 5, 2, 1)         # limit before the episode end
    np.testing.assert_array_equal(np.asarray(cut.lengths), 2.0)
    np.testing.assert_array_equal(np.asarray(cut.ended), 0.0)
    with pytest.raises(ValueError, match="max_steps"):
        evaluate_episodes(env, pol, theta, jax.random.PRNGKey(1), 5, 0)
