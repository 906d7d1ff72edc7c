"""Likelihood-ratio gradients on the LQR env vs the exact finite-horizon gradient (Eqs. 11.4.3, 11.5.1).

The exact reference (``pgjax.lecture.lqr.gaussian_policy_return`` / ``gaussian_policy_gradient``: forward
moment recursion with the policy noise as process noise B σ² Bᵀ) is itself checked against
``pgjax.lecture.lqr``'s backward closed form, central finite differences and a Monte Carlo of env returns;
the estimators are then tested statistically: z = (mean − exact)/SE with |z| < 4 per parameter
(3 parameters: a false alarm has probability ≈ 2·10⁻⁴ per estimator), and N·tr Cov of batch-N
estimates equals the single-trajectory tr Cov (variance ∝ 1/N) within ±30% (≈ 3 standard errors
of the estimate).
"""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from pgjax import envs
from pgjax.lecture import lqr
from pgjax.core import estimators as est
from pgjax.core.policies import linear_gaussian_policy
from pgjax.agents.rollout import reset, rollout

T = 10
M = 20000  # trajectories
SIGMA = 0.5
SYS = lqr.double_integrator()
W = 0.01 * np.eye(2)


def _problem(horizon=T, Qf=None):
    """float64 LQRProblem of the double integrator with process noise W (call under enable_x64)."""
    return lqr.LQRProblem(*(jnp.asarray(x) for x in (SYS.A, SYS.B, SYS.Q, SYS.R)), horizon,
                          Qf=None if Qf is None else jnp.asarray(Qf), W=jnp.asarray(W))


@functools.cache
def _exact(gamma):
    """(J, ∇J flat [K00, K01, log_std]) at θ0 = {K0, log σ} in float64."""
    with jax.enable_x64(True):
        params = {"K": jnp.asarray(SYS.K0), "log_std": jnp.log(jnp.full((1,), SIGMA))}
        S0 = jnp.asarray(SYS.sigma0)
        J = lqr.gaussian_policy_return(_problem(), params, S0, gamma)
        g = ravel_pytree(lqr.gaussian_policy_gradient(_problem(), params, S0, gamma))[0]
        return float(J), np.asarray(g)


def test_exact_reference_matches_pgjax_lqr_and_finite_differences():
    with jax.enable_x64(True):
        prob, S0 = _problem(), jnp.asarray(SYS.sigma0)
        B, R = prob.B, prob.R
        params = {"K": jnp.asarray(SYS.K0) + 0.1, "log_std": jnp.log(jnp.array([0.7]))}
        sig2 = jnp.exp(2 * params["log_std"])
        J = lqr.gaussian_policy_return(prob, params, S0)
        prob_noise = prob._replace(W=prob.W + (B * sig2) @ B.T)
        J_ref = -(lqr.finite_horizon_policy_cost(prob_noise, params["K"], S0) + T * R[0, 0] * sig2[0])
        np.testing.assert_allclose(J, J_ref, rtol=1e-12)
        g = lqr.gaussian_policy_gradient(prob, params, S0)
        np.testing.assert_allclose(g["K"], -lqr.finite_horizon_policy_gradient(prob_noise, params["K"], S0),
                                   rtol=1e-10)
        # with a terminal cost Q_f (γ = 1): the same closed-form identity
        Qf = 2.0 * np.eye(2)
        J_f = lqr.gaussian_policy_return(_problem(Qf=Qf), params, S0)
        J_f_ref = -(lqr.finite_horizon_policy_cost(prob_noise._replace(Qf=jnp.asarray(Qf)), params["K"], S0)
                    + T * R[0, 0] * sig2[0])
        np.testing.assert_allclose(J_f, J_f_ref, rtol=1e-12)
        flat, unravel = ravel_pytree(params)
        f = jax.jit(lambda v, gamma: lqr.gaussian_policy_return(prob, unravel(v), S0, gamma))
        for gamma in (1.0, 0.9):
            fd = np.array([(f(flat + 1e-6 * e, gamma) - f(flat - 1e-6 * e, gamma)) / 2e-6
                           for e in np.eye(3)])
            g = ravel_pytree(lqr.gaussian_policy_gradient(prob, params, S0, gamma))[0]
            np.testing.assert_allclose(g, fd, rtol=1e-6)


def test_exact_reference_rejects_malformed_params():
    with jax.enable_x64(True):
        prob, S0 = _problem(), jnp.asarray(SYS.sigma0)
        with pytest.raises(ValueError, match=r"^gaussian_policy_return: params\['K'\] must be"):
            lqr.gaussian_policy_return(prob, {"K": jnp.zeros((2, 1)), "log_std": jnp.zeros(1)}, S0)
        with pytest.raises(ValueError, match=r"^gaussian_policy_gradient: params\['log_std'\] must be"):
            lqr.gaussian_policy_gradient(prob, {"K": jnp.zeros((1, 2)), "log_std": jnp.zeros(2)}, S0)
        with pytest.raises(ValueError, match="^gaussian_policy_return: params must be"):
            lqr.gaussian_policy_return(prob, {"K": jnp.zeros((1, 2))}, S0)


def _env_policy(horizon):
    env = envs.make("lqr", episode_length=horizon, A=SYS.A, B=SYS.B, Q=SYS.Q, R=SYS.R,
                    sigma0=SYS.sigma0, noise_cov=W)
    return env, linear_gaussian_policy(jnp.asarray(SYS.K0, jnp.float32), SIGMA)


@pytest.fixture(scope="module")
def batch():
    """M fresh episodes of T steps (float32 env) at θ0 and their per-step log-prob function."""
    env, policy = _env_policy(T)
    params = policy.init(jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(42)
    traj = jax.jit(lambda k: rollout(env, policy, params, reset(env, k, M), jax.random.fold_in(k, 1),
                                     T)[1])(key)
    return policy, params, traj


def _estimates(policy, params, traj, loss_fn, n):
    """ĝ of batches of n consecutive trajectories: ``[M // n, 3]``, ĝ = −∇ mean_i loss_i."""
    def view(x):  # [T, M, ...] -> [M//n, T, n, ...]
        return jnp.swapaxes(x.reshape((T, M // n, n) + x.shape[2:]), 0, 1)

    def one(obs, act, rew, done, time):
        def loss(p):
            lp = jax.vmap(jax.vmap(policy.log_prob, (None, 0, 0)), (None, 0, 0))(p, obs, act)
            return jnp.mean(jax.vmap(loss_fn, in_axes=1)(lp, rew, done, time))
        return -ravel_pytree(jax.grad(loss)(params))[0]

    args = [view(x) for x in (traj.obs, traj.action, traj.reward, traj.done, traj.time)]
    return np.asarray(jax.jit(jax.vmap(one))(*args), np.float64)


def _rtg(gamma, weighted=True):
    def loss(lp, r, d, t):
        w = est.discount_weights(t, gamma) if weighted else None
        return est.reward_to_go_loss(lp, r, d, gamma, w)
    return loss


def test_env_return_matches_exact_objective(batch):
    _, _, traj = batch
    for gamma in (1.0, 0.9):
        ret = np.asarray(jnp.sum(traj.reward * gamma ** jnp.arange(T)[:, None], 0), np.float64)
        z = (ret.mean() - _exact(gamma)[0]) / (ret.std(ddof=1) / np.sqrt(M))
        assert abs(z) < 4, (gamma, z)


def test_reward_to_go_is_unbiased_for_exact_gradient(batch):
    """|z| < 4 for each parameter, γ = 1 and (with γᵗ weights) γ = 0.9; the test has power: the
    unweighted discounted reward-to-go (biased, Nota & Thomas 2020) is rejected."""
    policy, params, traj = batch
    for gamma, weighted, unbiased in ((1.0, True, True), (0.9, True, True), (0.9, False, False)):
        g = _estimates(policy, params, traj, _rtg(gamma, weighted), 1)
        z = (g.mean(0) - _exact(gamma)[1]) / (g.std(0, ddof=1) / np.sqrt(M))
        if unbiased:
            assert np.all(np.abs(z) < 4), (gamma, z)
        else:
            assert np.max(np.abs(z)) > 8, z


def test_reward_to_go_variance_falls_as_one_over_n(batch):
    policy, params, traj = batch
    loss = _rtg(1.0)
    tr1 = _estimates(policy, params, traj, loss, 1).var(0, ddof=1).sum()
    for n in (10, 100):
        g = _estimates(policy, params, traj, loss, n)
        ratio = n * g.var(0, ddof=1).sum() / tr1
        assert 0.7 < ratio < 1.3, (n, ratio)
