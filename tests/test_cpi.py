"""Tests for pgjax.lecture.cpi (§11.11, Kakade & Langford 2002) and the policy-table functions of
pgjax.lecture.exact it uses, against independent numpy references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from experiment_scripts import load_experiment

from pgjax.lecture import cpi
from pgjax.lecture import exact

# Jitted once: eager Dirichlet sampling compiles op by op and is slow on a loaded CPU.
random_mdp = jax.jit(exact.random_mdp, static_argnums=(1, 2, 3, 4))

GAMMA = 0.9
S, A = 5, 3  # one shape everywhere so jit caches are shared across tests
ITERS = 30


def _np_values(P, r, pi, gamma):
    S = r.shape[0]
    P_pi = np.einsum("sa,sax->sx", pi, P)
    v = np.linalg.solve(np.eye(S) - gamma * P_pi, (pi * r).sum(1))
    return v, r + gamma * P @ v


def _np_value_iteration(P, r, gamma, tol=1e-13):
    v = np.zeros(r.shape[0])
    while True:
        q = r + gamma * P @ v
        v_new = q.max(1)
        if np.max(np.abs(v_new - v)) < tol:
            return v_new, q
        v = v_new


@jax.jit
def _dirichlet_table(key):
    return jax.random.dirichlet(key, jnp.ones(A, jnp.float64), (S,))


def _random_policy(key, S_, A_):
    assert (S_, A_) == (S, A)
    return _dirichlet_table(key)


def test_mixture_is_distribution():
    with jax.enable_x64(True):
        for seed in range(5):
            k1, k2, k3 = jax.random.split(jax.random.PRNGKey(seed), 3)
            pi = _random_policy(k1, S, A)
            q = jax.random.normal(k2, (S, A), jnp.float64)
            for alpha in jax.random.uniform(k3, (4,), jnp.float64).tolist() + [0.0, 1.0]:
                for conv in ("lecture", "kakade_langford"):
                    new = np.asarray(cpi.mixture_update(pi, q, alpha, convention=conv))
                    assert np.all(new >= 0)
                    np.testing.assert_allclose(new.sum(1), 1.0, atol=1e-12)
                lec = cpi.mixture_update(pi, q, alpha)
                kl = cpi.mixture_update(pi, q, 1 - alpha, convention="kakade_langford")
                np.testing.assert_allclose(lec, kl, atol=1e-12)
                g = np.zeros((S, A))
                g[np.arange(S), np.asarray(q).argmax(1)] = 1
                np.testing.assert_allclose(lec, alpha * np.asarray(pi) + (1 - alpha) * g, atol=1e-12)


def test_greedy_ties_and_errors():
    q = jnp.array([[1.0, 1.0, 0.0], [0.0, 2.0, 2.0]])
    np.testing.assert_array_equal(cpi.greedy_policy(q), [[1, 0, 0], [0, 1, 0]])
    with pytest.raises(ValueError, match="q"):
        cpi.greedy_policy(jnp.ones(3))
    with pytest.raises(ValueError, match="convention"):
        cpi.mixture_update(jnp.ones((2, 3)) / 3, q, 0.5, convention="nope")


def test_table_values_match_numpy():
    with jax.enable_x64(True):
        for seed in range(4):
            k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
            mdp = random_mdp(k1, S, A, dtype=jnp.float64)
            pi = _random_policy(k2, S, A)
            v, q = exact.table_values(mdp, pi, GAMMA)
            v_np, q_np = _np_values(np.asarray(mdp.P), np.asarray(mdp.r), np.asarray(pi), GAMMA)
            np.testing.assert_allclose(v, v_np, rtol=1e-10)
            np.testing.assert_allclose(q, q_np, rtol=1e-10)
            # d_π by summing the discounted state occupancy explicitly.
            P_pi = np.einsum("sa,sax->sx", np.asarray(pi), np.asarray(mdp.P))
            d, p = np.zeros(S), np.asarray(mdp.p0)
            for t in range(400):
                d += (1 - GAMMA) * GAMMA ** t * p
                p = p @ P_pi
            np.testing.assert_allclose(exact.table_state_distribution(mdp, pi, GAMMA), d, atol=1e-12)
            np.testing.assert_allclose(exact.table_return(mdp, pi, GAMMA), np.asarray(mdp.p0) @ v_np, rtol=1e-10)


def test_performance_difference_identity():
    # J(π′) − J(π) = 𝔸-type identity with d_{π′}: (1−γ)⁻¹ E_{s~d_π′} E_{a~π′} A_π(s,a).
    with jax.enable_x64(True):
        k1, k2, k3 = jax.random.split(jax.random.PRNGKey(7), 3)
        mdp = random_mdp(k1, S, A, dtype=jnp.float64)
        pi, pi2 = _random_policy(k2, S, A), _random_policy(k3, S, A)
        lhs = exact.table_return(mdp, pi2, GAMMA) - exact.table_return(mdp, pi, GAMMA)
        a_bar = jnp.sum(pi2 * exact.table_advantages(mdp, pi, GAMMA), 1)
        rhs = exact.table_state_distribution(mdp, pi2, GAMMA) @ a_bar / (1 - GAMMA)
        np.testing.assert_allclose(lhs, rhs, rtol=1e-10)


@pytest.mark.parametrize("alpha", [0.0, 0.5, 0.9, 0.99])
def test_exact_cpi_monotone(alpha):
    with jax.enable_x64(True):
        for seed in range(4):
            k1, k2, k3 = jax.random.split(jax.random.PRNGKey(100 + seed), 3)
            mdp = random_mdp(k1, S, A, dtype=jnp.float64)
            res = cpi.run_cpi(k3, mdp, _random_policy(k2, S, A), alpha, GAMMA, ITERS)
            assert np.all(np.diff(np.asarray(res.J)) >= -1e-10), res.J


def test_improvement_exceeds_kl_bound():
    with jax.enable_x64(True):
        checked = 0
        for seed in range(6):
            k1, k2, k3 = jax.random.split(jax.random.PRNGKey(200 + seed), 3)
            mdp = random_mdp(k1, S, A, dtype=jnp.float64)
            pi = _random_policy(k2, S, A)
            # π′: the exact greedy policy, and an arbitrary random policy (the theorem holds for any π′).
            for pi_prime in (cpi.greedy_policy(exact.table_values(mdp, pi, GAMMA)[1]), _random_policy(k3, S, A)):
                for a_kl in np.linspace(0.0, 1.0, 11):
                    new = cpi.kl_mixture(pi, pi_prime, a_kl)
                    gain = exact.table_return(mdp, new, GAMMA) - exact.table_return(mdp, pi, GAMMA)
                    bound = cpi.cpi_bound(mdp, pi, pi_prime, a_kl, GAMMA)
                    assert gain >= bound - 1e-10, (seed, a_kl, gain, bound)
                    checked += 1
            # Bound is first-order tight: gain/α′ and bound/α′ → 𝔸/(1−γ) as α′ → 0.
            a = 1e-5
            pi_g = cpi.greedy_policy(exact.table_values(mdp, pi, GAMMA)[1])
            gain = exact.table_return(mdp, cpi.kl_mixture(pi, pi_g, a), GAMMA) - exact.table_return(mdp, pi, GAMMA)
            lin = cpi.policy_advantage(mdp, pi, pi_g, GAMMA) / (1 - GAMMA)
            np.testing.assert_allclose(gain / a, lin, rtol=1e-3)
        assert checked == 6 * 2 * 11


def test_kl_bound_formula_independent():
    # Recompute the bound from numpy quantities.
    with jax.enable_x64(True):
        k1, k2, k3 = jax.random.split(jax.random.PRNGKey(3), 3)
        mdp = random_mdp(k1, S, A, dtype=jnp.float64)
        pi, pi2 = np.asarray(_random_policy(k2, S, A)), np.asarray(_random_policy(k3, S, A))
        P, r, p0 = map(np.asarray, (mdp.P, mdp.r, mdp.p0))
        v, q = _np_values(P, r, pi, GAMMA)
        P_pi = np.einsum("sa,sax->sx", pi, P)
        d = (1 - GAMMA) * np.linalg.solve((np.eye(S) - GAMMA * P_pi).T, p0)
        abar = (pi2 * (q - v[:, None])).sum(1)
        adv, eps, a = d @ abar, np.abs(abar).max(), 0.3
        expect = a / (1 - GAMMA) * (adv - 2 * a * GAMMA * eps / (1 - GAMMA * (1 - a)))
        np.testing.assert_allclose(cpi.cpi_bound(mdp, jnp.asarray(pi), jnp.asarray(pi2), a, GAMMA), expect,
                                   rtol=1e-10)
        np.testing.assert_allclose(cpi.policy_advantage(mdp, jnp.asarray(pi), jnp.asarray(pi2), GAMMA), adv,
                                   rtol=1e-10)


def test_policy_iteration_reaches_optimum():
    with jax.enable_x64(True):
        for seed in range(4):
            k1, k2, k3 = jax.random.split(jax.random.PRNGKey(300 + seed), 3)
            mdp = random_mdp(k1, S, A, dtype=jnp.float64)
            res = cpi.run_cpi(k3, mdp, _random_policy(k2, S, A), 0.0, GAMMA, ITERS)
            v_star, q_star = _np_value_iteration(np.asarray(mdp.P), np.asarray(mdp.r), GAMMA)
            np.testing.assert_array_equal(np.asarray(res.pi).argmax(1), q_star.argmax(1))
            np.testing.assert_allclose(res.J[-1], np.asarray(mdp.p0) @ v_star, rtol=1e-9)


def test_mc_q_estimate_statistical():
    # Mean of 400 truncated rollouts vs exact Q; rewards in [0,1] so per-rollout sd ≤ 1/(1−γ);
    # tolerance = 5 standard errors + truncation bias γ^H/(1−γ).
    with jax.enable_x64(True):
        gamma, H, n = 0.7, 30, 400
        k1, k2, k3 = jax.random.split(jax.random.PRNGKey(11), 3)
        mdp = random_mdp(k1, S, A, dtype=jnp.float64)
        pi = _random_policy(k2, S, A)
        q_hat = cpi.mc_q_estimate(k3, mdp, pi, gamma, n, H)
        _, q = _np_values(np.asarray(mdp.P), np.asarray(mdp.r), np.asarray(pi), gamma)
        tol = 5 / (1 - gamma) / np.sqrt(n) + gamma ** H / (1 - gamma)
        assert np.max(np.abs(np.asarray(q_hat) - q)) < tol


def test_vmap_over_alpha_and_input_checks():
    with jax.enable_x64(True):
        k1, k2, k3 = jax.random.split(jax.random.PRNGKey(5), 3)
        mdp = random_mdp(k1, S, A, dtype=jnp.float64)
        pi0 = _random_policy(k2, S, A)
        alphas = jnp.array([0.0, 0.5, 0.9])
        noisy = cpi.noisy_q(0.1)
        assert cpi.noisy_q(0.1) is noisy  # one function per scale: one compiled program
        Js = jax.vmap(lambda a: cpi.run_cpi(k3, mdp, pi0, a, GAMMA, ITERS, noisy).J)(alphas)
        for i, a in enumerate(alphas.tolist()):
            np.testing.assert_allclose(Js[i], cpi.run_cpi(k3, mdp, pi0, a, GAMMA, ITERS, noisy).J, rtol=1e-10)
        with pytest.raises(ValueError, match="pi0"):
            cpi.run_cpi(k3, mdp, pi0[:2], 0.5, GAMMA, 5)
        with pytest.raises(TypeError, match="q_estimator"):
            cpi.run_cpi(k3, mdp, pi0, 0.5, GAMMA, 5, q_estimator=0.1)


def test_q_estimator_is_a_function():
    """run_cpi calls q_estimator(key, mdp, pi, gamma, Q_π): a hand-written one sees the exact Q
    (J matches the default exact_q run) and any function of that signature plugs in."""
    with jax.enable_x64(True):
        k1, k2, k3 = jax.random.split(jax.random.PRNGKey(9), 3)
        mdp = random_mdp(k1, S, A, dtype=jnp.float64)
        pi0 = _random_policy(k2, S, A)
        seen = []

        def spy(key, mdp_, pi, gamma, q):
            seen.append(q.shape)
            return q

        res = cpi.run_cpi(k3, mdp, pi0, 0.5, GAMMA, 5, spy)
        np.testing.assert_allclose(res.J, cpi.run_cpi(k3, mdp, pi0, 0.5, GAMMA, 5).J, rtol=1e-12)
        assert seen == [(S, A)]  # traced once, inside the scan
        mc = cpi.run_cpi(k3, mdp, pi0, 0.5, GAMMA, 3, cpi.monte_carlo_q(2, 10))
        assert np.all(np.isfinite(np.asarray(mc.J)))


def test_theta_functions_are_the_table_functions_at_pi_theta():
    with jax.enable_x64(True):
        mdp = exact.random_mdp(jax.random.PRNGKey(4), 4, 3, num_features=5, dtype=jnp.float64)
        theta = jax.random.normal(jax.random.PRNGKey(5), (5,), jnp.float64)
        pi = exact.policy_table(mdp, theta)
        q = exact.table_values(mdp, pi, GAMMA)[1]
        v_np, q_np = _np_values(np.asarray(mdp.P), np.asarray(mdp.r), np.asarray(pi), GAMMA)
        np.testing.assert_allclose(exact.discounted_values(mdp, theta, GAMMA)[0], v_np, rtol=1e-10)
        np.testing.assert_allclose(q, q_np, rtol=1e-10)
        np.testing.assert_allclose(exact.discounted_return(mdp, theta, GAMMA), np.asarray(mdp.p0) @ v_np,
                                   rtol=1e-10)


def test_experiment_fast(tmp_path):
    mod = load_experiment("cpi")
    mod.main(["--fast", "--out", str(tmp_path)])
    assert (tmp_path / "cpi.png").exists()


# --- CPI with features: greedy mixtures (used on Tetris) ----------------------------------------

def _mixture_case():
    from pgjax.core.policies import gibbs_policy
    k1, k2, k3, k4 = jax.random.split(jax.random.PRNGKey(11), 4)
    A_, d = 6, 4
    obs = {"features": jax.random.normal(k1, (A_, d)), "mask": jnp.array([1, 1, 0, 1, 1, 1], bool)}
    theta0 = jax.random.normal(k2, (d,))
    w1, w2 = jax.random.normal(k3, (d,)), jax.random.normal(k4, (d,))
    base = gibbs_policy(d)
    mix = cpi.greedy_mixture_init(theta0, d, 3)
    mix = cpi.add_greedy_component(mix, w1, 0.6)
    mix = cpi.add_greedy_component(mix, w2, 0.6)
    # Independent reference: numpy softmax and argmax over the allowed actions.
    f, m = np.asarray(obs["features"]), np.asarray(obs["mask"])
    z = np.where(m, f @ np.asarray(theta0), -np.inf)
    p_base = np.exp(z - z.max()) / np.exp(z - z.max()).sum()
    onehot = lambda w: np.eye(A_)[np.argmax(np.where(m, f @ np.asarray(w), -np.inf))]
    p_ref = 0.36 * p_base + 0.24 * onehot(w1) + 0.4 * onehot(w2)
    return cpi.greedy_mixture_policy(base), mix, obs, p_ref


def test_greedy_mixture_is_the_cpi_mixture():
    pol, mix, obs, p_ref = _mixture_case()
    np.testing.assert_allclose(np.asarray(mix.coef), [0.36, 0.24, 0.4, 0.0], atol=1e-6)
    assert int(mix.count) == 2
    p = np.exp(np.asarray(pol.dist(mix, obs)))
    np.testing.assert_allclose(p, p_ref, atol=1e-6)
    assert p[2] < 1e-30                                          # the masked action
    np.testing.assert_allclose(float(pol.log_prob(mix, obs, 4)), np.log(p_ref[4]), rtol=1e-5)
    assert int(pol.mode(mix, obs)) == int(np.argmax(p_ref))
    # Sampling frequencies match p_ref (chi-square, 5 dof, 0.1 % critical value 20.5).
    n = 20_000
    acts = np.asarray(jax.jit(jax.vmap(pol.sample, in_axes=(None, None, 0)))(
        mix, obs, jax.random.split(jax.random.PRNGKey(0), n)))
    counts = np.bincount(acts, minlength=6)
    assert counts[2] == 0
    allowed = p_ref > 0
    chi2 = np.sum((counts[allowed] - n * p_ref[allowed]) ** 2 / (n * p_ref[allowed]))
    assert chi2 < 20.5, (counts, n * p_ref)


def test_api_keeps_only_the_newest_greedy_policy():
    pol, mix, obs, _ = _mixture_case()
    w3 = jnp.array([0.5, -1.0, 2.0, 0.1])
    api = cpi.add_greedy_component(mix, w3, 0.0)
    np.testing.assert_allclose(np.asarray(api.coef), [0, 0, 0, 1.0], atol=1e-7)
    f, m = np.asarray(obs["features"]), np.asarray(obs["mask"])
    greedy = int(np.argmax(np.where(m, f @ np.asarray(w3), -np.inf)))
    np.testing.assert_allclose(np.exp(np.asarray(pol.dist(api, obs)))[greedy], 1.0, atol=1e-6)


def test_fit_linear_q_is_weighted_ridge():
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(2), 3)
    X = np.asarray(jax.random.normal(k1, (200, 5)))
    y = np.asarray(jax.random.normal(k2, (200,)))
    u = np.asarray(jax.random.bernoulli(k3, 0.7, (200,)), np.float64)
    ridge = 0.1
    # Reference: ordinary least squares on rows scaled by sqrt(u), augmented with sqrt(ridge·N_u)·I.
    lam = np.sqrt(ridge * u.sum())
    Xa = np.vstack([X * np.sqrt(u)[:, None], lam * np.eye(5)])
    ya = np.concatenate([y * np.sqrt(u), np.zeros(5)])
    w_ref = np.linalg.lstsq(Xa, ya, rcond=None)[0]
    w = cpi.fit_linear_q(jnp.asarray(X, jnp.float32), jnp.asarray(y, jnp.float32), jnp.asarray(u, jnp.float32), ridge)
    np.testing.assert_allclose(np.asarray(w), w_ref, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="fit_linear_q: targets must be"):
        cpi.fit_linear_q(jnp.zeros((10, 3)), jnp.zeros((9,)), jnp.ones((10,)))


@pytest.mark.long   # the experiment script's fast mode; CPI's library code is tested above
def test_tetris_experiment_fast(tmp_path):
    res = load_experiment("cpi_tetris").main(["--fast", "--out", str(tmp_path)])
    assert (tmp_path / "cpi_tetris.png").exists()
    J = np.asarray(res["J"])
    assert J.shape == (4, 4) and np.all(np.isfinite(J)) and np.all(J >= 0)
