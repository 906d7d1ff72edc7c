"""Estimators against independent references: closed forms, brute-force enumeration of every
trajectory of a tiny MDP, and statistical tests of unbiasedness against the exact ∇J."""
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax import envs
from pgjax.core import estimators as est
from pgjax.envs import tabular
from pgjax.core.networks import value_init
from pgjax.agents.objectives import OBJECTIVES
from pgjax.core.policies import gibbs
from pgjax.agents.rollout import Trajectory, reset, rollout
from pgjax.agents.train import HParams
from pgjax.core.policies import gibbs_policy

# ---------------------------------------------------------------- closed forms and relations ----

def test_reward_to_go_matches_python_loop():
    r = np.array([1.0, -2.0, 0.5, 3.0, 1.5], np.float32)
    g, ref = 0.9, np.zeros(5)
    acc = 0.0
    for t in reversed(range(5)):
        acc = r[t] + g * acc
        ref[t] = acc
    np.testing.assert_allclose(est.reward_to_go(jnp.asarray(r), g), ref, rtol=1e-6)


def test_reward_to_go_stops_at_episode_ends_and_episode_returns():
    r = jnp.array([1.0, 2.0, 3.0, 4.0, 5.0])
    done = jnp.array([0.0, 1.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(est.reward_to_go(r, 1.0 * (1 - done)), [3, 2, 12, 9, 5])
    np.testing.assert_allclose(est.episode_returns(r, done), [3, 3, 12, 12, 12])


def _gae_ref(r, v, nv, term, trunc, gamma, lam):
    adv, a = np.zeros_like(r), 0.0
    for t in reversed(range(len(r))):
        delta = r[t] + gamma * (1 - term[t]) * nv[t] - v[t]
        a = delta + gamma * lam * (1 - term[t]) * (1 - trunc[t]) * a
        adv[t] = a
    return adv


def test_gae_lambda_one_is_returns_minus_values_and_lambda_zero_is_td():
    rng = np.random.default_rng(0)
    r, v = rng.normal(size=6).astype(np.float32), rng.normal(size=6).astype(np.float32)
    nv = np.concatenate([v[1:], rng.normal(size=1)]).astype(np.float32)
    z = np.zeros(6, np.float32)
    gamma = 0.9
    a1 = est.gae_advantages(*map(jnp.asarray, (r, v, nv, z, z)), gamma, 1.0)
    # λ=1: discounted return bootstrapped with V at the sequence end, minus V
    boot = np.array([sum(gamma**(k - t) * r[k] for k in range(t, 6)) + gamma**(6 - t) * nv[-1]
                     for t in range(6)])
    np.testing.assert_allclose(a1, boot - v, rtol=1e-5, atol=1e-5)
    a0 = est.gae_advantages(*map(jnp.asarray, (r, v, nv, z, z)), gamma, 0.0)
    np.testing.assert_allclose(a0, r + gamma * nv - v, rtol=1e-5, atol=1e-6)


def test_gae_truncation_bootstraps_termination_does_not():
    r = jnp.array([1.0, 1.0, 1.0, 1.0])
    v = jnp.array([0.5, 0.4, 0.3, 0.2])
    nv = jnp.array([0.4, 7.0, 0.2, 9.0])    # s_2 is a reset state: V(true next of step 1) = 7
    gamma, lam = 0.9, 0.8
    z = jnp.zeros(4)
    trunc = jnp.array([0.0, 1.0, 0.0, 0.0])
    term = jnp.array([0.0, 0.0, 0.0, 1.0])
    got = est.gae_advantages(r, v, nv, term, trunc, gamma, lam)
    ref = _gae_ref(*map(np.asarray, (r, v, nv, term, trunc)), gamma, lam)
    np.testing.assert_allclose(got, ref, rtol=1e-6)
    # truncated step: δ uses V(true next) = 7, and no credit flows back from step 2
    np.testing.assert_allclose(got[1], 1.0 + gamma * 7.0 - 0.4, rtol=1e-6)
    # terminated step: no bootstrap from 9
    np.testing.assert_allclose(got[3], 1.0 - 0.2, rtol=1e-6)
    # termination treated as truncation would be wrong here:
    wrong = est.gae_advantages(r, v, nv, z, trunc + term, gamma, lam)
    assert abs(float(wrong[3] - got[3])) > 1.0


def test_eligibility_trace_equals_reward_to_go_over_T():
    """Alg. 21's Δ_T·T = Σ_t ∇log π_t Σ_{t'≥t} γ^{t'−t} r_t' on the same trajectory."""
    key = jax.random.PRNGKey(0)
    T, A, d = 7, 3, 4
    theta = jax.random.normal(key, (d,))
    feats = jax.random.normal(jax.random.PRNGKey(1), (T, A, d))
    acts = jax.random.randint(jax.random.PRNGKey(2), (T,), 0, A)
    rew = jax.random.normal(jax.random.PRNGKey(3), (T,))
    gamma = 0.9
    scores = jax.vmap(gibbs.score, in_axes=(None, 0, 0))(theta, feats, acts)
    done = jnp.zeros(T)
    delta = est.eligibility_trace_gradient(scores, rew, done, gamma)
    lp = lambda th: jax.vmap(gibbs.log_prob, in_axes=(None, 0, 0))(th, feats, acts)
    rtg = -jax.grad(lambda th: est.reward_to_go_loss(lp(th), rew, done, gamma))(theta)
    np.testing.assert_allclose(delta * T, rtg, rtol=1e-4, atol=1e-5)
    via_scan = -jax.grad(lambda th: est.eligibility_trace_loss(lp(th), rew, done, gamma))(theta)
    np.testing.assert_allclose(via_scan, delta, rtol=1e-4, atol=1e-6)


@jax.jit
def _alg21_and_reward_to_go(theta, feats, acts, rew, done, gamma):
    """∇ of reward_to_go_loss, ∇ of T·eligibility_trace_loss, and −T·eligibility_trace_gradient."""
    T = rew.shape[0]
    lp = lambda th: jax.vmap(gibbs.log_prob, in_axes=(None, 0, 0))(th, feats, acts)
    scores = jax.vmap(gibbs.score, in_axes=(None, 0, 0))(theta, feats, acts)
    rtg = jax.grad(lambda th: est.reward_to_go_loss(lp(th), rew, done, gamma))(theta)
    alg21 = jax.grad(lambda th: T * est.eligibility_trace_loss(lp(th), rew, done, gamma))(theta)
    literal = -T * est.eligibility_trace_gradient(scores, rew, done, gamma)
    return rtg, alg21, literal


def _assert_alg21_matches_reward_to_go(seed, done, gamma, A=3, d=4):
    T = done.shape[0]
    k = jax.random.split(jax.random.PRNGKey(seed), 4)
    theta = jax.random.normal(k[0], (d,))
    feats = jax.random.normal(k[1], (T, A, d))
    acts = jax.random.randint(k[2], (T,), 0, A)
    rew = jax.random.normal(k[3], (T,))
    rtg, alg21, literal = _alg21_and_reward_to_go(theta, feats, acts, rew, done, gamma)
    np.testing.assert_allclose(alg21, rtg, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(literal, rtg, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("gamma", [0.9, 1.0])
def test_eligibility_trace_restarts_after_an_episode_end(gamma):
    """T = 6, episode end after step 2: T·Alg. 21 = reward-to-go with the same done (the trace and
    the return both restart at t = 3; the running average keeps counting to T)."""
    done = jnp.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    _assert_alg21_matches_reward_to_go(0, done, gamma)


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
@pytest.mark.parametrize("gamma", [0.7, 1.0])
def test_eligibility_trace_matches_reward_to_go_over_many_episodes(seed, gamma):
    T = 12
    done = jax.random.bernoulli(jax.random.PRNGKey(100 + seed), 0.3, (T,)).astype(jnp.float32)
    done = done.at[T // 3].set(1.0).at[2 * T // 3].set(1.0)  # at least two ends inside
    _assert_alg21_matches_reward_to_go(seed, done, gamma)


def test_bad_shapes_name_the_argument():
    with pytest.raises(ValueError, match="values"):
        est.gae_advantages(jnp.zeros(5), jnp.zeros(4), jnp.zeros(5), jnp.zeros(5), jnp.zeros(5), 0.9, 0.9)
    with pytest.raises(ValueError, match="rewards"):
        est.reward_to_go_loss(jnp.zeros(5), jnp.zeros((5, 2)), jnp.zeros(5))
    with pytest.raises(ValueError, match="rewards"):
        est.reward_to_go(jnp.zeros((3, 2)), 0.9)


# ------------------------------------------------------------ exact enumeration (tiny MDP) ------

def _tiny_mdp():
    mdp = tabular.random_mdp(jax.random.PRNGKey(7), num_states=2, num_actions=2, num_features=3)
    theta = jnp.array([0.3, -0.5, 0.8])
    return mdp, theta


def _enumerate(mdp, theta, T):
    """All (s_0, a_0, ..., s_{T-1}, a_{T-1}) with probabilities and ∇log p(ξ|θ)."""
    P, r, p0 = map(np.asarray, (mdp.P, mdp.r, mdp.p0))
    S, A = r.shape
    for states in itertools.product(range(S), repeat=T):
        for actions in itertools.product(range(A), repeat=T):
            def logp(th):
                lp = jnp.log(p0[states[0]])
                for t in range(T):
                    lp = lp + gibbs.log_prob(th, mdp.features[states[t]], actions[t])
                    if t + 1 < T:
                        lp = lp + jnp.log(P[states[t], actions[t], states[t + 1]])
                return lp
            yield states, actions, float(jnp.exp(logp(theta))), jax.grad(logp)(theta)


def test_exact_gradient_matches_trajectory_enumeration_and_baseline_has_zero_mean():
    """Eq. 11.4.1 by brute force equals ∇J from state-distribution propagation; Eq. 11.5.2: E[∇log p·b] = 0."""
    mdp, theta = _tiny_mdp()
    T = 3
    grad_enum, base_term, total_p = 0.0, 0.0, 0.0
    r = np.asarray(mdp.r)
    for states, actions, p, glogp in _enumerate(mdp, theta, T):
        R = sum(r[s, a] for s, a in zip(states, actions))
        grad_enum = grad_enum + p * glogp * R
        base_term = base_term + p * glogp * 3.7  # a constant baseline b
        total_p += p
    np.testing.assert_allclose(total_p, 1.0, rtol=1e-5)
    np.testing.assert_allclose(grad_enum, tabular.finite_horizon_gradient(mdp, theta, T), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(base_term, np.zeros(3), atol=1e-5)


def test_policy_gradient_theorem_matches_autodiff_of_exact_discounted_value():
    with jax.enable_x64(True):
        mdp = tabular.random_mdp(jax.random.PRNGKey(3), 5, 3, num_features=4, dtype=jnp.float64)
        theta = jnp.array([0.2, -0.4, 0.7, 0.1])
        pgt = tabular.policy_gradient_theorem(mdp, theta, 0.9)
        auto = jax.grad(tabular.discounted_return, argnums=1)(mdp, theta, 0.9)
        np.testing.assert_allclose(pgt, auto, rtol=1e-10)
        # and finite differences of J
        eps, fd = 1e-6, []
        for i in range(4):
            e = jnp.zeros(4).at[i].set(eps)
            fd.append((tabular.discounted_return(mdp, theta + e, 0.9)
                       - tabular.discounted_return(mdp, theta - e, 0.9)) / (2 * eps))
        np.testing.assert_allclose(pgt, fd, rtol=1e-6)


# ------------------------------------------- statistical unbiasedness on a random tabular MDP ---

T_H = 4        # horizon
N_TRAJ = 40000


@pytest.fixture(scope="module")
def sampled():
    """N_TRAJ episodes of a seeded 3-state, 2-action MDP with random features, collected by the rollout."""
    env = envs.make("tabular", episode_length=T_H, num_states=3, num_actions=2, num_features=3, seed=11)
    mdp = env.unwrapped.mdp
    theta = jnp.array([0.4, -0.3, 0.6])
    policy = gibbs_policy(3)
    state = reset(env, jax.random.PRNGKey(0), N_TRAJ)
    _, traj = jax.jit(rollout, static_argnums=(0, 1, 5))(env, policy, theta, state, jax.random.PRNGKey(1), T_H)
    to_bt = lambda x: jnp.swapaxes(x, 0, 1)
    data = {"features": to_bt(traj.obs["features"]), "action": to_bt(traj.action),
            "reward": to_bt(traj.reward), "done": to_bt(traj.done),
            "state": to_bt(jnp.argmax(traj.obs["value_features"], -1)),
            "next_state": to_bt(jnp.argmax(traj.next_obs["value_features"], -1)),
            "time": to_bt(traj.time)}
    return mdp, theta, data


def _per_traj_grads(theta, data, seq_loss):
    """−∇θ of a per-sequence surrogate, for every trajectory: ``[N, d]``."""
    def one(f, a, r, d, s, ns, t):
        lp = lambda th: jax.vmap(gibbs.log_prob, in_axes=(None, 0, 0))(th, f, a)
        return -jax.grad(lambda th: seq_loss(lp(th), r, d, s, ns, t))(theta)
    keys = ("features", "action", "reward", "done", "state", "next_state", "time")
    return jax.jit(jax.vmap(one))(*(data[k] for k in keys))


def _assert_unbiased(g, exact, z=4.5):
    mean = np.asarray(g.mean(0))
    se = np.asarray(g.std(0)) / np.sqrt(g.shape[0])
    assert np.all(np.abs(mean - exact) <= z * se + 1e-6), (mean, exact, se)




def test_estimators_are_unbiased_for_the_exact_gradient(sampled):
    mdp, theta, data = sampled
    exact = np.asarray(tabular.finite_horizon_gradient(mdp, theta, T_H))
    q, v = tabular.finite_horizon_values(mdp, theta, T_H)
    v_next = jnp.concatenate([v[1:], jnp.zeros((1, v.shape[1]))])

    def ac_loss(lp, r, d, s, ns, t, a):
        return est.q_actor_critic_loss(lp, q[t, s, a])

    ests = {
        "total_return": lambda lp, r, d, s, ns, t: est.reinforce_loss(lp, r, d),
        "reward_to_go": lambda lp, r, d, s, ns, t: est.reward_to_go_loss(lp, r, d),
        "baseline_exact_v": lambda lp, r, d, s, ns, t: est.baseline_loss(lp, r, d, v[t, s]),
        "alg21_times_T": lambda lp, r, d, s, ns, t: T_H * est.eligibility_trace_loss(lp, r, d, 1.0),
        "gae_lambda1_exact_v": lambda lp, r, d, s, ns, t: est.actor_critic_loss(
            lp, est.gae_advantages(r, v[t, s], v_next[t, ns], jnp.zeros_like(r), d, 1.0, 1.0)),
    }
    grads = {name: _per_traj_grads(theta, data, fn) for name, fn in ests.items()}

    def one_ac(f, a, r, d, s, ns, t):
        lp = lambda th: jax.vmap(gibbs.log_prob, in_axes=(None, 0, 0))(th, f, a)
        return -jax.grad(lambda th: ac_loss(lp(th), r, d, s, ns, t, a))(theta)
    keys = ("features", "action", "reward", "done", "state", "next_state", "time")
    grads["actor_critic_exact_q"] = jax.jit(jax.vmap(one_ac))(*(data[k] for k in keys))

    # leave-one-out time-dependent baseline (a batch statistic, so computed over all trajectories)
    g_rtg = jax.vmap(lambda r, d: est.reward_to_go(r, 1.0 - d))(data["reward"], data["done"])
    b_time = est.batch_mean_baseline(g_rtg, leave_one_out=True)

    def one_tb(f, a, r, d, b):
        lp = lambda th: jax.vmap(gibbs.log_prob, in_axes=(None, 0, 0))(th, f, a)
        return -jax.grad(lambda th: est.baseline_loss(lp(th), r, d, b))(theta)
    grads["time_baseline_loo"] = jax.jit(jax.vmap(one_tb))(
        data["features"], data["action"], data["reward"], data["done"], b_time)

    for name, g in grads.items():
        _assert_unbiased(np.asarray(g), exact), name

    # variance ordering (trace of the per-trajectory covariance), as §11.5 argues
    var = {k: float(np.trace(np.cov(np.asarray(g).T))) for k, g in grads.items()}
    assert var["total_return"] >= var["reward_to_go"] >= var["baseline_exact_v"], var
    assert var["reward_to_go"] >= var["time_baseline_loo"], var


def test_statistical_test_has_power(sampled):
    """An action-dependent 'baseline' (b = r_t) is biased; the same test must reject it."""
    mdp, theta, data = sampled
    exact = np.asarray(tabular.finite_horizon_gradient(mdp, theta, T_H))
    g = _per_traj_grads(theta, data, lambda lp, r, d, s, ns, t: est.baseline_loss(lp, r, d, r))
    with pytest.raises(AssertionError):
        _assert_unbiased(np.asarray(g), exact)


def test_discounted_reward_to_go_is_biased_without_gamma_t(sampled):
    """For γ<1, Σ_t ∇log π_t G^γ_t is not ∇J_γ (Nota & Thomas 2020); weighting by γᵗ fixes it."""
    mdp, theta, data = sampled
    gamma = 0.5
    exact = np.asarray(tabular.finite_horizon_gradient(mdp, theta, T_H, gamma))
    common = np.asarray(_per_traj_grads(
        theta, data, lambda lp, r, d, s, ns, t: est.reward_to_go_loss(lp, r, d, gamma)))
    weighted = np.asarray(_per_traj_grads(
        theta, data, lambda lp, r, d, s, ns, t: est.reward_to_go_loss(
            lp, r, d, gamma, step_weights=est.discount_weights(t, gamma))))
    _assert_unbiased(weighted, exact)
    bias = common.mean(0) - exact
    se = common.std(0) / np.sqrt(common.shape[0])
    assert np.max(np.abs(bias) / se) > 8, (bias, se)
    # the bias is what γᵗ-weighting removes: the undiscounted-state-weighting gradient
    print("bias of the common discounted estimator:", bias, "exact:", exact)


# ------------------------------------------------------- objectives over [T, B] batches ----------

def _gibbs_batch(T, B, done, seed=0, A=3, d=4, k=2):
    """A Gibbs-policy Trajectory ``[T, B]`` with random features/rewards and params with a critic."""
    ks = jax.random.split(jax.random.PRNGKey(seed), 6)
    theta = jax.random.normal(ks[0], (d,))
    obs = {"features": jax.random.normal(ks[1], (T, B, A, d)),
           "value_features": jax.random.normal(ks[2], (T, B, k))}
    action = jax.random.randint(ks[3], (T, B), 0, A)
    params = {"policy": theta, "value": value_init(ks[4], k, (8,))}
    policy = gibbs_policy(d)
    lp = jax.vmap(jax.vmap(lambda o, a: policy.log_prob(theta, o, a)))(obs, action)
    traj = Trajectory(obs=obs, action=action, reward=jax.random.normal(ks[5], (T, B)), log_prob=lp,
                      terminated=done, truncated=jnp.zeros((T, B)), next_obs=obs,
                      time=jnp.zeros((T, B), jnp.int32))
    return policy, params, traj


def _policy_grad(name, policy, params, traj, hp):
    obj = OBJECTIVES[name]
    extras = obj.prepare(policy, params, traj, hp)
    grads = jax.grad(lambda p: obj.loss(policy, p, traj, extras, hp)[0])(params)
    return np.asarray(grads["policy"])


@pytest.mark.parametrize("name", ["gae", "ppo"])
def test_single_sample_batch_is_not_normalised_to_zero(name):
    """T·B = 1: advantage normalisation would make (A − mean)/std = 0 and the policy loss exactly 0."""
    policy, params, traj = _gibbs_batch(1, 1, jnp.zeros((1, 1)))
    g = _policy_grad(name, policy, params, traj, HParams(gamma=0.9, lam=0.95))
    assert np.all(np.isfinite(g)) and np.linalg.norm(g) > 1e-3, g


def test_objective_surrogates_agree_where_the_lecture_says_they_must():
    """Eligibility (Alg. 21 ×T, trace restarting at done) = reward-to-go, on a batch with episode ends
    inside the sequences; PPO-clip at the collection params (ratio 1) = the plain GAE surrogate."""
    T, B = 6, 3
    done = jnp.zeros((T, B)).at[2, 0].set(1.0).at[1, 1].set(1.0).at[4, 1].set(1.0)
    policy, params, traj = _gibbs_batch(T, B, done, seed=3)
    hp = HParams(gamma=0.9, lam=0.8, ent_coef=0.0)
    np.testing.assert_allclose(_policy_grad("eligibility", policy, params, traj, hp),
                               _policy_grad("reward_to_go", policy, params, traj, hp),
                               rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(_policy_grad("ppo", policy, params, traj, hp),
                               _policy_grad("gae", policy, params, traj, hp), rtol=1e-5, atol=1e-6)
