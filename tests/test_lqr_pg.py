"""Likelihood-ratio gradients on the LQR env vs the exact finite-horizon gradient (Eqs. 11.4.3, 11.5.1).

The exact reference (``experiments/lqr_policy_gradient.py``: forward moment recursion with the
policy noise as process noise B σ² Bᵀ) is itself checked against ``pgjax.lqr``'s backward
closed form, central finite differences and a Monte Carlo of env returns; the estimators are then
tested statistically: z = (mean − exact)/SE with |z| < 4 per parameter (3 parameters: a false
alarm has probability ≈ 2·10⁻⁴ per estimator), and N·tr Cov of batch-N estimates equals the
single-trajectory tr Cov (variance ∝ 1/N) within ±30% (≈ 3 standard errors of the estimate).
"""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from pgjax import estimators as est
from pgjax import lqr
from pgjax.rollout import reset, rollout
from experiment_scripts import load_experiment

T = 10
M = 20000  # trajectories


def _experiment():
    return load_experiment("lqr_policy_gradient")


EXP = _experiment()


@functools.lru_cache(maxsize=None)
def _exact(gamma):
    """(J, ∇J flat [K00, K01, log_std]) in float64."""
    return EXP.exact_reference(T, gamma)


def test_exact_reference_matches_pgjax_lqr_and_finite_differences():
    with jax.enable_x64(True):
        A, B, Q, R, S0, W, K0 = (jnp.asarray(x) for x in EXP.system())
        params = {"K": K0 + 0.1, "log_std": jnp.log(jnp.array([0.7]))}
        sig2 = jnp.exp(2 * params["log_std"])
        J = EXP.exact_expected_return(params, A, B, Q, R, S0, W, T)
        prob = lqr.LQRProblem(A, B, Q, R, T, W=W + (B * sig2) @ B.T)
        J_ref = -(lqr.finite_horizon_policy_cost(prob, params["K"], S0) + T * R[0, 0] * sig2[0])
        np.testing.assert_allclose(J, J_ref, rtol=1e-12)
        g = EXP.exact_gradient(params, A, B, Q, R, S0, W, T)
        np.testing.assert_allclose(g["K"], -lqr.finite_horizon_policy_gradient(prob, params["K"], S0),
                                   rtol=1e-10)
        for gamma in (1.0, 0.9):
            flat, unravel = ravel_pytree(params)
            f = jax.jit(lambda v: EXP.exact_expected_return(unravel(v), A, B, Q, R, S0, W, T, gamma))
            fd = np.array([(f(flat + 1e-6 * e) - f(flat - 1e-6 * e)) / 2e-6 for e in np.eye(3)])
            g = ravel_pytree(EXP.exact_gradient(params, A, B, Q, R, S0, W, T, gamma))[0]
            np.testing.assert_allclose(g, fd, rtol=1e-6)


@pytest.fixture(scope="module")
def batch():
    """M fresh episodes of T steps (float32 env) at θ0 and their per-step log-prob function."""
    env, policy = EXP._env_policy(T)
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
