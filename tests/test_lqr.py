"""Tests for pgjax.lecture.lqr and pgjax.envs.lqr (float64 via `with jax.enable_x64(True)`).

References are independent: plain-numpy Riccati, scipy's DARE and Lyapunov solvers, jax.grad,
central finite differences, numpy policy iteration and statistical (Monte-Carlo) tests.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla

from pgjax.lecture import lqr
from experiment_scripts import load_experiment

SYSTEMS = (lqr.double_integrator(), lqr.random_stable_system())
IDS = [s.name for s in SYSTEMS]


@pytest.fixture(autouse=True)
def _x64():
    with jax.enable_x64(True):
        yield


def _arrays(system):
    return tuple(jnp.asarray(x) for x in system[1:])  # A, B, Q, R, sigma0, K0


def _numpy_riccati(A, B, Q, R, T, Qf=None):
    """Plain-numpy backward recursion, written independently of pgjax.lecture.lqr."""
    A, B, Q, R = (np.asarray(x, np.float64) for x in (A, B, Q, R))
    V = np.zeros_like(Q) if Qf is None else np.asarray(Qf, np.float64)
    Ks, Vs = [], []
    for _ in range(T):
        K = -np.linalg.inv(R + B.T @ V @ B) @ B.T @ V @ A
        V = Q + A.T @ V @ A + A.T @ V @ B @ K  # the "standard form" Q + AᵀVA − AᵀVB(R+BᵀVB)⁻¹BᵀVA
        Ks.append(K)
        Vs.append(V)
    return np.stack(Ks[::-1]), np.stack(Vs[::-1])


def _numpy_pe(A, B, Q, R, K, S0):
    """Policy evaluation with scipy: P_K, Σ_K for u = K x."""
    A, B, Q, R, K, S0 = (np.asarray(x, np.float64) for x in (A, B, Q, R, K, S0))
    Acl = A + B @ K
    P = sla.solve_discrete_lyapunov(Acl.T, Q + K.T @ R @ K)
    Sigma = sla.solve_discrete_lyapunov(Acl, S0)
    return P, Sigma


# ---------------------------------------------------------------------------------------------
# Riccati
# ---------------------------------------------------------------------------------------------

RICCATI_CASES = [(SYSTEMS[0], False), (SYSTEMS[1], False), (SYSTEMS[1], True)]


@pytest.mark.parametrize("system,terminal", RICCATI_CASES,
                         ids=[f"{s.name}-{'Qf' if t else 'lecture'}" for s, t in RICCATI_CASES])
def test_riccati_via_grad_equals_closed_form_numpy_and_dare(system, terminal):
    A, B, Q, R, _, _ = _arrays(system)
    T = 200  # long enough for V_0 to reach the stationary (DARE) solution
    Qf = 3.0 * jnp.eye(A.shape[0]) if terminal else None
    args = (A, B, Q, R, T) + ((Qf,) if terminal else ())
    K_g, V_g = lqr.riccati_via_grad(*args)
    K_c, V_c = lqr.riccati(*args)
    K_n, V_n = _numpy_riccati(A, B, Q, R, T, Qf)
    assert K_g.shape == (T, B.shape[1], A.shape[0]) and V_g.shape == (T, A.shape[0], A.shape[0])
    for got in ((K_g, V_g), (K_c, V_c)):
        np.testing.assert_allclose(got[0], K_n, rtol=0, atol=1e-10)
        np.testing.assert_allclose(got[1], V_n, rtol=1e-10, atol=1e-10)
    if not terminal:  # lecture indexing, Eqs. 11.3.7–11.3.8
        np.testing.assert_array_equal(K_g[-1], np.zeros_like(K_g[-1]))
        np.testing.assert_allclose(V_g[-1], Q, atol=1e-14)
    P_ref = sla.solve_discrete_are(*(np.asarray(x) for x in (A, B, Q, R)))
    np.testing.assert_allclose(V_g[0], P_ref, rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("system", SYSTEMS, ids=IDS)
def test_infinite_horizon_equals_scipy_dare(system):
    A, B, Q, R, _, _ = _arrays(system)
    K, P = lqr.infinite_horizon(A, B, Q, R)
    P_ref = sla.solve_discrete_are(*(np.asarray(x) for x in (A, B, Q, R)))
    np.testing.assert_allclose(P, P_ref, rtol=1e-8, atol=1e-8)
    An, Bn, Rn = np.asarray(A), np.asarray(B), np.asarray(R)
    K_ref = -np.linalg.solve(Rn + Bn.T @ P_ref @ Bn, Bn.T @ P_ref @ An)  # textbook gain
    np.testing.assert_allclose(K, K_ref, rtol=1e-8, atol=1e-8)


def test_infinite_horizon_not_stabilisable_raises_or_flags():
    A, B, Q, R = 2.0 * jnp.eye(2), jnp.zeros((2, 1)), jnp.eye(2), jnp.eye(1)
    with pytest.raises(ValueError, match="^infinite_horizon: \\(A, B\\) must be stabilisable.*did not converge"):
        lqr.infinite_horizon(A, B, Q, R, max_iter=50)
    K, P = jax.jit(lambda *a: lqr.infinite_horizon(*a, max_iter=50))(A, B, Q, R)
    assert np.all(np.isposinf(K)) and np.all(np.isposinf(P))
    with jax.enable_x64(False), pytest.raises(ValueError, match="^infinite_horizon: A, B, Q and R must be float64"):
        lqr.infinite_horizon(jnp.eye(2), jnp.ones((2, 1)), jnp.eye(2), jnp.eye(1))


# ---------------------------------------------------------------------------------------------
# Open loop: adjoint recursion and policy search on the controls
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("terminal", [False, True])
def test_adjoint_recursion_equals_jax_grad(terminal):
    A, B, Q, R, _, _ = _arrays(SYSTEMS[1])
    problem = lqr.LQRProblem(A, B, Q, R, 12, Qf=jnp.eye(3) if terminal else None)
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    x0 = jax.random.normal(k1, (3,), jnp.float64)
    u = jax.random.normal(k2, (12, 2), jnp.float64)
    g_adj = lqr.open_loop_adjoint_grad(problem, x0, u)
    g_ad = lqr.open_loop_grad(problem, x0, u)  # jax.grad of the cost
    np.testing.assert_allclose(g_adj, g_ad, rtol=1e-12, atol=1e-12)
    # the cost itself against a plain python loop
    An, Bn, Qn, Rn, un = (np.asarray(a) for a in (A, B, Q, R, u))
    x, J = np.asarray(x0), 0.0
    for t in range(12):
        J += x @ Qn @ x + un[t] @ Rn @ un[t]
        x = An @ x + Bn @ un[t]
    J += x @ x if terminal else 0.0
    np.testing.assert_allclose(lqr.open_loop_cost(problem, x0, u), J, rtol=1e-12)


def test_open_loop_gradient_descent_reaches_riccati_cost():
    A, B, Q, R, _, _ = _arrays(SYSTEMS[1])
    T = 20
    problem = lqr.LQRProblem(A, B, Q, R, T)
    x0 = jnp.array([1.0, -1.0, 0.5])
    _, V = _numpy_riccati(A, B, Q, R, T)
    J_star = float(x0 @ V[0] @ x0)
    u, costs = lqr.optimise_open_loop(problem, x0, 1000)
    assert abs(float(costs[-1]) - J_star) <= 1e-6 * J_star
    assert np.all(np.diff(np.asarray(costs)) <= 1e-12)  # 1/L steps never increase a quadratic
    # and the controls are the Riccati controller's closed-loop ones
    K, _ = lqr.riccati(A, B, Q, R, T)
    x, u_ref = np.asarray(x0), []
    for t in range(T):
        u_ref.append(np.asarray(K[t]) @ x)
        x = np.asarray(A) @ x + np.asarray(B) @ u_ref[-1]
    np.testing.assert_allclose(u, np.stack(u_ref), atol=1e-3)


# ---------------------------------------------------------------------------------------------
# Exact policy gradients (u = K x)
# ---------------------------------------------------------------------------------------------

def _perturbed_gain(system):
    A, B, Q, R, S0, K0 = _arrays(system)
    K_star, _ = lqr.infinite_horizon(A, B, Q, R)
    return 0.5 * (K0 + K_star)  # not optimal; stabilising here (the eager functions raise otherwise)


@pytest.mark.parametrize("system", SYSTEMS, ids=IDS)
def test_policy_cost_and_gradient_match_scipy_finite_differences_and_autodiff(system):
    A, B, Q, R, S0, _ = _arrays(system)
    K = _perturbed_gain(system)
    P_ref, Sigma_ref = _numpy_pe(A, B, Q, R, K, S0)
    ev = lqr.evaluate_policy(A, B, Q, R, K, S0)
    np.testing.assert_allclose(ev.P, P_ref, rtol=1e-10)
    np.testing.assert_allclose(ev.Sigma, Sigma_ref, rtol=1e-10)
    np.testing.assert_allclose(ev.cost, np.trace(P_ref @ np.asarray(S0)), rtol=1e-10)
    M, S = np.array([[0.5, 0.2], [-0.3, 0.1]]), np.array([[1.0, 2.0], [0.0, 1.0]])
    np.testing.assert_allclose(lqr.solve_discrete_lyapunov(jnp.asarray(M), jnp.asarray(S)),
                               sla.solve_discrete_lyapunov(M, S), rtol=1e-12)
    g = lqr.policy_gradient(A, B, Q, R, K, S0)
    h = 1e-6
    fd = np.zeros(K.shape)
    for idx in np.ndindex(*K.shape):
        dK = jnp.zeros_like(K).at[idx].set(h)
        fd[idx] = (lqr.policy_cost(A, B, Q, R, K + dK, S0)
                   - lqr.policy_cost(A, B, Q, R, K - dK, S0)) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(jax.jit(jax.grad(lqr.policy_cost, argnums=4))(A, B, Q, R, K, S0), g,
                               rtol=1e-9, atol=1e-10)
    K_star, _ = lqr.infinite_horizon(A, B, Q, R)
    np.testing.assert_allclose(lqr.policy_gradient(A, B, Q, R, K_star, S0), 0.0, atol=1e-9)


@pytest.mark.parametrize("system", SYSTEMS, ids=IDS)
def test_natural_gradient_and_gauss_newton_step(system):
    A, B, Q, R, S0, _ = _arrays(system)
    K = _perturbed_gain(system)
    An, Bn, Rn, Kn = (np.asarray(x) for x in (A, B, R, K))
    P, Sigma = _numpy_pe(A, B, Q, R, K, S0)
    E = (Rn + Bn.T @ P @ Bn) @ Kn + Bn.T @ P @ An
    ng = lqr.natural_policy_gradient(A, B, Q, R, K, S0)
    np.testing.assert_allclose(ng, 2.0 * E, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(ng, np.asarray(lqr.policy_gradient(A, B, Q, R, K, S0))
                               @ np.linalg.inv(Sigma), rtol=1e-8, atol=1e-9)
    # Gauss–Newton full step = policy iteration: evaluate K (scipy), then act greedily on P_K.
    K_pi = -np.linalg.solve(Rn + Bn.T @ P @ Bn, Bn.T @ P @ An)
    np.testing.assert_allclose(K - lqr.gauss_newton_step(A, B, Q, R, K, S0), K_pi,
                               rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("system", SYSTEMS, ids=IDS)
def test_policy_optimisation_iteration_counts(system):
    """Documented goal: Gauss–Newton (step 1) ≤ 10 and natural gradient ≤ 50 iterations to 1e-8."""
    A, B, Q, R, S0, K0 = _arrays(system)
    K_star, _ = lqr.infinite_horizon(A, B, Q, R)
    _, errs_gn = lqr.optimise_policy(lqr.gauss_newton_step, A, B, Q, R, K0, S0, 1.0, 60, K_star)
    _, errs_ng = lqr.optimise_policy(lqr.natural_policy_gradient, A, B, Q, R, K0, S0,
                                     lqr.natural_step_size, 60, K_star)
    gn, ng = (lqr.iterations_to_tolerance(e, 1e-8) for e in (errs_gn, errs_ng))
    assert np.all(np.isfinite(errs_gn)) and np.all(np.isfinite(errs_ng))
    assert 0 < gn <= 10 and 0 < ng <= 50 and gn <= ng, (gn, ng)
    # Policy iteration decreases the cost monotonically (Hewer 1971), here checked eagerly.
    costs, K = [], K0
    for _ in range(4):
        costs.append(float(lqr.policy_cost(A, B, Q, R, K, S0)))
        K = K - lqr.gauss_newton_step(A, B, Q, R, K, S0)
    assert np.all(np.diff(costs) <= 1e-12)


def test_unstable_gain_raises_eagerly_and_is_inf_under_jit():
    A, B, Q, R, S0, K0 = _arrays(SYSTEMS[0])
    K_bad = jnp.array([[0.5, 0.5]])  # A + BK = [[1.25, 1.25], [0.5, 1.5]], ρ = 2.1754
    np.testing.assert_allclose(lqr.spectral_radius(A, B, K_bad),
                               np.max(np.abs(np.linalg.eigvals(np.asarray(A + B @ K_bad)))))
    for fn in (lqr.policy_cost, lqr.policy_gradient, lqr.natural_policy_gradient,
               lqr.gauss_newton_step, lqr.evaluate_policy):
        with pytest.raises(ValueError, match="K must be stabilising.*spectral radius of A \\+ B K is 2.175"):
            fn(A, B, Q, R, K_bad, S0)
    fns = (lqr.policy_cost, lqr.policy_gradient, lqr.gauss_newton_step, lqr.natural_step_size,
           jax.grad(lqr.policy_cost, argnums=4))

    @jax.jit
    def everything(K):
        return lqr.is_stabilising(A, B, K), [f(A, B, Q, R, K, S0) for f in fns]

    K_marg = jnp.array([[0.0, -1.0]])  # A + BK = [[1, 0.5], [0, 0]]: eigenvalue exactly 1
    for K in (K_bad, K_marg):
        stable, outs = everything(K)
        assert not bool(stable)
        for f, out in zip(fns[:-1], outs[:-1]):
            assert np.all(np.isposinf(out)), f.__name__
        assert not np.any(np.isnan(outs[-1]))  # the gradient of the masked cost is NaN-free
    stable, outs = everything(K0)
    assert bool(stable) and np.all(np.isfinite(outs[0]))
    # A step size too large: the optimiser keeps the last stabilising K and reports inf errors.
    K_star, _ = lqr.infinite_horizon(A, B, Q, R)
    K, errs = lqr.optimise_policy(lqr.policy_gradient, A, B, Q, R, K0, S0, 10.0, 3, K_star)
    assert np.all(np.isposinf(errs[1:])) and np.array_equal(K, K0)


def test_argument_checks():
    A, B, Q, R, S0, K0 = _arrays(SYSTEMS[0])
    with pytest.raises(ValueError, match="^policy_cost: K must be"):
        lqr.policy_cost(A, B, Q, R, K0.T, S0)
    with pytest.raises(ValueError, match="^riccati: R must be"):
        lqr.riccati(A, B, Q, jnp.eye(2), 5)
    with pytest.raises(ValueError, match="^riccati_via_grad: horizon must be"):
        lqr.riccati_via_grad(A, B, Q, R, 0)
    with pytest.raises(ValueError, match="^policy_gradient: sigma0 must be"):
        lqr.policy_gradient(A, B, Q, R, K0, jnp.eye(3))


# ---------------------------------------------------------------------------------------------
# Model-based gradient through a simulated rollout
# ---------------------------------------------------------------------------------------------

def test_finite_horizon_gradient_formula_and_long_horizon_limit():
    A, B, Q, R, S0, K0 = _arrays(SYSTEMS[1])
    K = _perturbed_gain(SYSTEMS[1])
    problem = lqr.LQRProblem(A, B, Q, R, 15, Qf=jnp.eye(3), W=0.1 * jnp.eye(3))
    np.testing.assert_allclose(lqr.finite_horizon_policy_gradient(problem, K, S0),
                               jax.grad(lqr.finite_horizon_policy_cost, argnums=1)(problem, K, S0),
                               rtol=1e-10, atol=1e-12)
    long = lqr.LQRProblem(A, B, Q, R, 300)
    np.testing.assert_allclose(lqr.finite_horizon_policy_cost(long, K, S0),
                               lqr.policy_cost(A, B, Q, R, K, S0), rtol=1e-10)
    np.testing.assert_allclose(lqr.finite_horizon_policy_gradient(long, K, S0),
                               lqr.policy_gradient(A, B, Q, R, K, S0), rtol=1e-9, atol=1e-10)


def test_rollout_gradient_is_unbiased():
    """Statistical test: each entry of the Monte-Carlo mean is within 4 standard errors."""
    A, B, Q, R, S0, K0 = _arrays(SYSTEMS[0])
    problem = lqr.LQRProblem(A, B, Q, R, 20)  # x0 ~ N(0, Σ0) reparameterised, no process noise
    K = K0
    exact = lqr.finite_horizon_policy_gradient(problem, K, S0)
    mean, se = lqr.rollout_policy_gradient(problem, K, S0, jax.random.PRNGKey(0), 16384)
    z = np.abs(np.asarray(mean - exact)) / np.asarray(se)
    assert np.all(z < 4.0), (mean, exact, se)
    # not vacuous: a bias of a tenth of the gradient would be detected
    assert np.all(4.0 * np.asarray(se) < 0.1 * np.abs(np.asarray(exact))), (se, exact)


# ---------------------------------------------------------------------------------------------
# The environment
# ---------------------------------------------------------------------------------------------

def test_lqr_env_step_reward_and_noise():
    from pgjax.envs.lqr import LQREnv
    s = SYSTEMS[1]
    with jax.enable_x64(False):
        env = LQREnv(s.A, s.B, s.Q, s.R, s.sigma0)
        state = env.reset(jax.random.PRNGKey(0))
        assert env.observation_size == 3 and env.action_size == 2 and env.backend == "pgjax"
        u = jnp.array([0.3, -0.7], jnp.float32)
        nxt = jax.jit(env.step)(state, u)
        x = np.asarray(state.obs, np.float64)
        np.testing.assert_allclose(nxt.obs, s.A @ x + s.B @ np.asarray(u), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(nxt.reward, -(x @ s.Q @ x + np.asarray(u) @ s.R @ np.asarray(u)),
                                   rtol=1e-5)
        assert nxt.done == 0.0 and nxt.reward.dtype == jnp.float32
        np.testing.assert_array_equal(nxt.pipeline_state, nxt.obs)
        with pytest.raises(ValueError, match="B must"):
            LQREnv(s.A, np.ones(3), s.Q, s.R, s.sigma0)

        # Statistics (4 standard errors): x0 ~ N(0, Σ0) and, with noise, the step residual ~ N(0, W).
        W = np.diag([0.1, 0.2, 0.3])
        noisy = LQREnv(s.A, s.B, s.Q, s.R, np.diag([1.0, 2.0, 0.5]), noise_cov=W)
        keys = jax.random.split(jax.random.PRNGKey(1), 20000)
        states = jax.vmap(noisy.reset)(keys)
        zero_u = jnp.zeros((20000, 2), jnp.float32)
        nexts = jax.vmap(noisy.step)(states, zero_u)
        x0 = np.asarray(states.obs, np.float64)
        resid = np.asarray(nexts.obs, np.float64) - x0 @ s.A.T
        for sample, cov in ((x0, np.diag([1.0, 2.0, 0.5])), (resid, W)):
            var = sample.var(axis=0)
            se = np.sqrt(2.0 / len(sample)) * np.diag(cov)  # SE of a Gaussian variance estimate
            assert np.all(np.abs(var - np.diag(cov)) < 4 * se), (var, np.diag(cov))
            assert np.all(np.abs(sample.mean(axis=0)) < 4 * np.sqrt(np.diag(cov) / len(sample)))
        # the key advances in info["rng"], so consecutive steps get fresh noise
        assert not np.array_equal(nexts.info["rng"], states.info["rng"])


def test_lqr_env_return_matches_exact_finite_horizon_cost():
    """Mean T-step return of u = K x under Brax's wrappers equals −E cost (within 4 SE)."""
    from brax.envs.wrappers.training import AutoResetWrapper, EpisodeWrapper
    from pgjax.envs.lqr import LQREnv
    s, T, N = SYSTEMS[0], 10, 4000
    W = 0.05 * np.eye(2)
    exact = float(lqr.finite_horizon_policy_cost(
        lqr.LQRProblem(*(jnp.asarray(x) for x in (s.A, s.B, s.Q, s.R)), T, W=jnp.asarray(W)),
        jnp.asarray(s.K0), jnp.asarray(s.sigma0)))
    with jax.enable_x64(False):
        env = AutoResetWrapper(EpisodeWrapper(LQREnv(s.A, s.B, s.Q, s.R, s.sigma0, W), T, 1))
        K0 = jnp.asarray(s.K0, jnp.float32)

        def episode(key):
            def step(state, _):
                state = env.step(state, K0 @ state.obs)
                return state, (state.reward, state.done)
            _, (r, d) = jax.lax.scan(step, env.reset(key), None, length=T)
            return jnp.sum(r), d

        returns, dones = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(2), N))
    np.testing.assert_array_equal(dones[:, -1], 1.0)  # time limit from EpisodeWrapper only
    assert np.all(np.asarray(dones[:, :-1]) == 0.0)
    returns = np.asarray(returns, np.float64)
    se = returns.std(ddof=1) / np.sqrt(N)
    assert abs(returns.mean() + exact) < 4 * se, (returns.mean(), -exact, se)


def test_lqr_riccati_experiment_fast(tmp_path):
    mod = load_experiment("lqr_riccati")
    results = mod.main(["--fast", "--out", str(tmp_path)])
    assert (tmp_path / "lqr_convergence.png").exists()
    assert results["iterations"]["double_integrator"]["gauss_newton"] <= 10
