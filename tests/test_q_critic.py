"""The learned action-value critic (``q_actor_critic``, ``q_actor_critic_mc``; §11.8's policy
gradient theorem with Q_φ) against exact quantities of the tabular MDP (``pgjax.lecture.exact``): with the
policy frozen, the TD-fitted Q_φ matches the exact Q^π (linear solve) and the Monte Carlo one, at
γ = 0, the rewards; the policy gradient theorem evaluated with the fitted Q_φ (enumerating states
under the exact d_γ and actions under π) matches the exact ∇J_γ with or without the V baseline,
and the baseline lowers the exact per-sample variance; training with it improves J."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from pgjax.lecture import exact
from pgjax.registry import methods
from pgjax.registry import presets
from pgjax.agents.objectives import q_values, values
from pgjax.core.policies import gibbs
from pgjax.agents.train import default_optimizer, make_stages


def _frozen_policy(hp, total, anneal):
    """The default optimiser on the critics, zero steps on the policy: the critics fit a fixed π."""
    label = lambda p: {k: jax.tree.map(lambda _: "frozen" if k == "policy" else "fit", v) for k, v in p.items()}
    return optax.multi_transform({"frozen": optax.set_to_zero(), "fit": default_optimizer(hp, total, anneal)}, label)


def _fit(method, gamma, iterations=400):
    cfg = presets.make_config("tabular", method, gamma=gamma, lr=0.05, num_envs=64, num_iterations=iterations,
                              eval_every=iterations, anneal_lr=True, episode_length=10)
    cfg = dataclasses.replace(cfg, value_hidden=(), optimizer=_frozen_policy)   # linear critics: exact tables
    init, chunk, _ = make_stages(cfg)
    runner, _ = jax.jit(chunk)(jax.jit(init)(jax.random.PRNGKey(0), cfg.hparams), cfg.hparams)
    env = cfg.env.unwrapped
    S, A = env.mdp.r.shape
    obs = jax.tree.map(lambda x: jnp.repeat(x[:, None], A, 1), jax.vmap(env._obs)(jnp.arange(S)))
    q = q_values(runner.params, obs, jnp.tile(jnp.arange(A), (S, 1)))
    v = values(runner.params, obs)[:, 0]
    return env.mdp, runner.params["policy"], np.asarray(q), np.asarray(v)


def test_the_td_fitted_q_matches_the_exact_q_and_gives_the_exact_gradient_with_and_without_baseline():
    gamma = 0.9
    mdp, theta, q_fit, v_fit = _fit("q_actor_critic", gamma)
    pi = exact.policy_table(mdp, theta)
    v, q = exact.table_values(mdp, pi, gamma)
    assert np.max(np.abs(q_fit - np.asarray(q))) < 0.03          # |Q| ≈ 3–4 here; Monte Carlo + SGD noise
    assert np.max(np.abs(v_fit - np.asarray(v))) < 0.03
    d = exact.table_state_distribution(mdp, pi, gamma)
    A = mdp.r.shape[1]
    scores = jax.vmap(lambda f: jax.vmap(lambda a: gibbs.score(theta, f, a))(jnp.arange(A)))(mdp.features)
    g_exact = np.asarray(exact.policy_gradient_theorem(mdp, theta, gamma))
    second = {}
    for b in (0.0, 1.0):
        w = q_fit - b * v_fit[:, None]
        g = np.asarray(jnp.einsum("s,sa,sad,sa->d", d, pi, scores, w)) / (1 - gamma)
        assert np.linalg.norm(g - g_exact) < 0.05 * np.linalg.norm(g_exact), b
        second[b] = float(jnp.einsum("s,sa,sad,sa->", d, pi, scores ** 2, w ** 2))   # E‖score·ψ‖²
    assert second[1.0] < 0.2 * second[0.0]       # the V baseline: same mean, far smaller second moment


def test_monte_carlo_targets_fit_the_rewards_at_gamma_zero():
    mdp, theta, q_fit, _ = _fit("q_actor_critic_mc", 0.0, iterations=200)
    np.testing.assert_allclose(q_fit, mdp.r, atol=1e-3)                # Q^π = r when γ = 0


@pytest.mark.parametrize("method", ["q_actor_critic", "q_actor_critic_mc"])
def test_training_with_a_q_critic_improves_the_exact_return(method):
    cfg = presets.make_config("tabular", method, gamma=0.9, num_iterations=100, eval_every=100, lr=0.05)
    init, chunk, _ = make_stages(cfg)
    r0 = jax.jit(init)(jax.random.PRNGKey(1), cfg.hparams)
    r1, _ = jax.jit(chunk)(r0, cfg.hparams)
    mdp = cfg.env.unwrapped.mdp
    J = lambda th: float(exact.discounted_return(mdp, th, 0.9))
    pi = jnp.full(mdp.r.shape, 1.0 / mdp.r.shape[1])
    for _ in range(50):                                   # policy iteration: the optimal J*
        pi = jax.nn.one_hot(jnp.argmax(exact.table_values(mdp, pi, 0.9)[1], 1), mdp.r.shape[1])
    best = float(exact.table_return(mdp, pi, 0.9))
    j0, j1 = J(r0.params["policy"]), J(r1.params["policy"])
    assert j1 > j0 + 0.5 * (best - j0), (j0, j1, best)
    assert methods.method(method).objective.q_critic and "q" in r1.params


def test_q_baseline_is_a_checked_hyperparameter():
    with pytest.raises(presets.ConfigError, match="q_baseline must be in"):
        presets.make_config("tabular", "q_actor_critic", q_baseline=1.5)
    with pytest.raises(presets.ConfigError, match="q_baseline is not used by gae"):
        presets.make_config("tabular", "gae", q_baseline=0.5)


@pytest.mark.parametrize("method", ["q_actor_critic", "q_actor_critic_mc"])
def test_the_policy_weights_come_from_the_critics_that_collected_the_rollout(method):
    """``prepare`` fixes ψ = Q_φ − q_baseline·V_φ once per rollout: the policy's gradient of the loss
    does not move when the critics do (between epochs and minibatches they fit this sample's own
    actions, and ψ recomputed from them would make the baseline depend on the action)."""
    cfg = presets.make_config("tabular", method, gamma=0.9, q_baseline=1.0, num_envs=8, episode_length=10)
    init, _, _ = make_stages(cfg)
    runner = jax.jit(init)(jax.random.PRNGKey(0), cfg.hparams)
    from pgjax.agents.rollout import rollout
    _, traj = rollout(cfg.env, cfg.policy, runner.params["policy"], runner.env_state, jax.random.PRNGKey(1),
                      cfg.num_steps, cfg.action_to_env)
    obj, hp, params = cfg.objective, cfg.hparams, runner.params
    extras = obj.prepare(cfg.policy, params, traj, hp)
    moved = dict(params, q=jax.tree.map(lambda x: x + 0.5, params["q"]),
                 value=jax.tree.map(lambda x: x - 0.5, params["value"]))
    grad = lambda p: jax.grad(lambda th: obj.loss(cfg.policy, dict(p, policy=th), traj, extras, hp)[0])(
        p["policy"])
    np.testing.assert_allclose(grad(moved), grad(params), rtol=1e-6, atol=1e-7)
    # and the weights are the critics' at the old params
    w = q_values(params, traj.obs, traj.action) - values(params, traj.obs)
    np.testing.assert_allclose(extras["weights"], w, rtol=1e-6, atol=1e-6)


def test_several_epochs_and_minibatches_of_the_q_critic_train_and_locomotion_takes_one_epoch():
    cfg = presets.make_config("tabular", "q_actor_critic", gamma=0.9, num_iterations=100, eval_every=100,
                              lr=0.05, num_epochs=3, num_minibatches=4)
    assert (cfg.num_epochs, cfg.num_minibatches) == (3, 4)
    init, chunk, _ = make_stages(cfg)
    r0 = jax.jit(init)(jax.random.PRNGKey(1), cfg.hparams)
    r1, _ = jax.jit(chunk)(r0, cfg.hparams)
    mdp = cfg.env.unwrapped.mdp
    J = lambda th: float(exact.discounted_return(mdp, th, 0.9))
    assert J(r1.params["policy"]) > J(r0.params["policy"]) + 0.5
    assert presets.defaults("hopper", "q_actor_critic")["num_epochs"] == 1


def test_a_categorical_policys_action_enters_the_q_critic_one_hot():
    """On a gymnax task (categorical policy, integer actions, no per-action features) Q_φ sees the
    action one-hot, not its index as a magnitude: its input is obs + num_actions wide, and the
    critic of a one-hot input can tell actions 0 and 2 apart independently of action 1."""
    pytest.importorskip("gymnax")
    from pgjax.agents.objectives import action_input
    from pgjax.agents.train import make_parts
    np.testing.assert_array_equal(action_input(jnp.zeros(4), jnp.int32(2), 3), [0.0, 0.0, 1.0])
    np.testing.assert_array_equal(action_input(jnp.zeros(4), jnp.array([0.5, -1.0])), [0.5, -1.0])   # continuous
    cfg = presets.make_config("CartPole-v1", "q_actor_critic", num_envs=2, num_steps=4, num_iterations=1,
                              num_minibatches=1, eval_every=1, eval_envs=1)
    runner = jax.eval_shape(make_parts(cfg)[0], jax.random.PRNGKey(0), cfg.hparams)
    first = jax.tree.leaves(runner.params["q"])
    assert any(x.shape[0] == 4 + 2 for x in first if x.ndim == 2), [x.shape for x in first]
