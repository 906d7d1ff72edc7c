"""Finite-horizon policy costs and gradients of u = K x: exact closed forms, and the "model-based"
gradient, ``jax.grad`` through a simulated rollout (§11.3, DDP paragraph); then the exact return and
policy gradient of a linear-Gaussian policy u = Kx + σε (§11.4 on LQR).

No stability is needed (the horizon is finite). The problem's arrays, the gain ``K [m, n]`` and
``sigma0 [n, n]`` ⪰ 0 are checked as in ``problem``.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from pgjax.core import checks as ck
from pgjax.lecture.lqr import problem as pb
from pgjax.lecture.lqr.problem import LQRProblem
from pgjax.lecture.lqr.problem import sym as _sym
from pgjax.lecture.lqr.problem import zeros_if_none as _zeros_if_none


@jax.jit
def _psd_sqrt(S):
    lam, U = jnp.linalg.eigh(_sym(S))
    return (U * jnp.sqrt(jnp.maximum(lam, 0.0))) @ U.T


def psd_sqrt(S: jax.Array) -> jax.Array:
    """Symmetric square root L of a PSD matrix (L Lᵀ = S), via eigh; tolerates singular S."""
    fn = "psd_sqrt"
    S = pb.array(fn, "S", S)
    ck.rank(fn, "S", S, 2)
    return _psd_sqrt(pb.square(fn, "S", S, S.shape[0]))


def _gain_args(fn, problem, K, sigma0):
    problem, n, m = pb.problem(fn, problem)
    return problem, pb.gain(fn, "K", K, n, m), pb.square(fn, "sigma0", sigma0, n)


@jax.jit
def _cost(problem: LQRProblem, K, sigma0):
    n = problem.A.shape[0]
    A_cl = problem.A + problem.B @ K
    S = problem.Q + K.T @ problem.R @ K
    W = _zeros_if_none(problem.W, n, K.dtype)

    def step(P, _):
        return S + A_cl.T @ P @ A_cl, jnp.trace(P @ W)

    P_T, noise = jax.lax.scan(step, _zeros_if_none(problem.Qf, n, K.dtype), None,
                              length=problem.horizon)
    return jnp.trace(P_T @ sigma0) + jnp.sum(noise)


def finite_horizon_policy_cost(problem: LQRProblem, K, sigma0) -> jax.Array:
    """Exact E Σ_{t<T} x_tᵀ(Q + KᵀRK)x_t (+ x_Tᵀ Q_f x_T) for u = K x, x0 ~ (0, Σ0), w_t ~ (0, W).

    Convention u = K x. With P_0 = Q_f (or 0), P_{s+1} = Q + KᵀRK + A_KᵀP_sA_K, the cost is
    tr(P_T Σ0) + Σ_{s<T} tr(P_s W). ``K [m, n]``, ``sigma0 [n, n]``; scalar. No stability needed.
    """
    return _cost(*_gain_args("finite_horizon_policy_cost", problem, K, sigma0))


@jax.jit
def _gradient(problem: LQRProblem, K, sigma0):
    n = problem.A.shape[0]
    A, B, R = problem.A, problem.B, problem.R
    A_cl = A + B @ K
    S = problem.Q + K.T @ R @ K
    W = _zeros_if_none(problem.W, n, K.dtype)

    def cost_to_go(P, _):  # P_s for s = 0..T−1
        return S + A_cl.T @ P @ A_cl, P

    _, Ps = jax.lax.scan(cost_to_go, _zeros_if_none(problem.Qf, n, K.dtype), None,
                         length=problem.horizon)

    def forward(Sigma, P_rem):  # time t uses P_{T−1−t}: scan Ps reversed
        E = (R + B.T @ P_rem @ B) @ K + B.T @ P_rem @ A
        return A_cl @ Sigma @ A_cl.T + W, 2.0 * E @ Sigma

    _, terms = jax.lax.scan(forward, sigma0, Ps[::-1])
    return jnp.sum(terms, axis=0)


def finite_horizon_policy_gradient(problem: LQRProblem, K, sigma0) -> jax.Array:
    """Exact gradient of ``finite_horizon_policy_cost`` in K (u = K x), from the closed form

        ∇C_T(K) = 2 Σ_{t<T} [(R + BᵀP_{T−1−t}B)K + BᵀP_{T−1−t}A] Σ_t,

    Σ_0 = Σ0, Σ_{t+1} = A_K Σ_t A_Kᵀ + W (the finite-horizon analogue of Fazel et al.'s Lemma 1:
    the derivative in the gain used at time t only, summed over t). ``K [m, n]`` → ``[m, n]``.
    """
    return _gradient(*_gain_args("finite_horizon_policy_gradient", problem, K, sigma0))


def _rollout_cost(problem: LQRProblem, K, x0, noise):
    def step(x, w):
        u = K @ x
        return problem.A @ x + problem.B @ u + w, x @ problem.Q @ x + u @ problem.R @ u

    x_T, costs = jax.lax.scan(step, x0, noise)
    return jnp.sum(costs) + (0.0 if problem.Qf is None else x_T @ problem.Qf @ x_T)


_rollout_cost_jit = jax.jit(_rollout_cost)


def rollout_cost(problem: LQRProblem, K, x0, noise=None) -> jax.Array:
    """Cost of one simulated closed-loop rollout of u = K x from ``x0 [n]`` (a differentiable model).

    Convention u = K x. x_{t+1} = A x_t + B K x_t + noise_t, ``noise [T, n]`` (None ≡ 0); returns
    Σ_{t<T} x_tᵀQx_t + u_tᵀRu_t (+ x_Tᵀ Q_f x_T). ``jax.grad`` in K back-propagates through the
    dynamics (§11.3: the model-based policy gradient).
    """
    fn = "rollout_cost"
    problem, n, m = pb.problem(fn, problem)
    K, x0 = pb.gain(fn, "K", K, n, m), pb.vector(fn, "x0", x0, n)
    noise = (jnp.zeros((problem.horizon, n), x0.dtype) if noise is None
             else pb.sequence(fn, "noise", noise, problem.horizon, n, "[T, n]"))
    return _rollout_cost_jit(problem, K, x0, noise)


@functools.partial(jax.jit, static_argnames=("num_samples",))
def _rollout_gradient(problem: LQRProblem, K, sigma0, key, num_samples):
    n = problem.A.shape[0]
    L0 = _psd_sqrt(sigma0)
    LW = None if problem.W is None else _psd_sqrt(problem.W)

    def one(k):
        k0, kw = jax.random.split(k)
        x0 = L0 @ jax.random.normal(k0, (n,), K.dtype)
        w = (jnp.zeros((problem.horizon, n), K.dtype) if LW is None
             else jax.random.normal(kw, (problem.horizon, n), K.dtype) @ LW.T)
        return jax.grad(_rollout_cost, argnums=1)(problem, K, x0, w)

    grads = jax.vmap(one)(jax.random.split(key, num_samples))
    return jnp.mean(grads, axis=0), jnp.std(grads, axis=0, ddof=1) / jnp.sqrt(num_samples)


def rollout_policy_gradient(problem: LQRProblem, K, sigma0, key: jax.Array, num_samples: int):
    """Monte-Carlo model-based gradient: mean of ∇_K rollout_cost over reparameterised samples.

    Convention u = K x. x0 = Σ0^{1/2} ε0 and w_t = W^{1/2} ε_t with ε ~ N(0, I), so each sample is
    a deterministic, differentiable function of K; its expectation is the exact
    ``finite_horizon_policy_gradient`` and, for a long horizon (W = Q_f = None), ≈ ∇C(K).
    Returns ``(mean [m, n], standard_error [m, n])`` over ``num_samples`` rollouts.
    """
    fn = "rollout_policy_gradient"
    problem, K, sigma0 = _gain_args(fn, problem, K, sigma0)
    key = ck.prng_key(fn, "key", key)
    return _rollout_gradient(problem, K, sigma0, key, ck.python_int(fn, "num_samples", num_samples))


# ----------------------------------------------------------------------------- u = Kx + σε (§11.4)

def _gaussian_args(fn, problem, params, sigma0, gamma):
    problem, n, m = pb.problem(fn, problem)
    ck.layout(fn, "params", params, ("K", "log_std"), "{'K': [m, n], 'log_std': [m]} (linear_gaussian_policy's)",
              exact=True)
    log_std = pb.array(fn, "params['log_std']", params["log_std"])
    ck.shape(fn, "params['log_std']", log_std, (m,), f"[m] = [{m}]")
    params = {"K": pb.gain(fn, "params['K']", params["K"], n, m), "log_std": log_std}
    return problem, params, pb.square(fn, "sigma0", sigma0, n), ck.unit_interval(fn, "gamma", gamma)


@jax.jit
def _gaussian_return(problem: LQRProblem, params, sigma0, gamma):
    A, B, R = problem.A, problem.B, problem.R
    K, sig2 = params["K"], jnp.exp(2.0 * params["log_std"])
    n = A.shape[0]
    A_cl = A + B @ K
    S = problem.Q + K.T @ R @ K
    W_eff = _zeros_if_none(problem.W, n, K.dtype) + (B * sig2) @ B.T
    action_noise_cost = jnp.sum(jnp.diag(R) * sig2)

    def step(Sigma, t):
        cost = jnp.trace(S @ Sigma) + action_noise_cost
        return A_cl @ Sigma @ A_cl.T + W_eff, gamma ** t * cost

    Sigma_T, costs = jax.lax.scan(step, sigma0, jnp.arange(problem.horizon, dtype=sigma0.dtype))
    terminal = 0.0 if problem.Qf is None else gamma ** problem.horizon * jnp.trace(problem.Qf @ Sigma_T)
    return -(jnp.sum(costs) + terminal)


_gaussian_gradient = jax.jit(jax.grad(_gaussian_return, argnums=1))


def gaussian_policy_return(problem: LQRProblem, params, sigma0, gamma=1.0) -> jax.Array:
    """Exact J(θ) = E Σ_{t<T} γᵗ r_t of u = Kx + σε, r_t = −(x_tᵀQx_t + u_tᵀRu_t), x0 ~ (0, Σ0).

    §11.4's J (its gradient is Eq. 11.4.1) on the LQR problem of Eq. 11.3.1 with noise w_t ~ (0, W),
    by the forward moment recursion Σ_{t+1} = A_K Σ_t A_Kᵀ + W + B diag σ² Bᵀ (A_K = A + BK):
    J = −Σ_{t<T} γᵗ [tr((Q + KᵀRK)Σ_t) + tr(R diag σ²)] (− γᵀ tr(Q_f Σ_T)). Convention u = K x.
    ``params = {"K": [m, n], "log_std": [m]}`` (``linear_gaussian_policy``'s), ``sigma0 [n, n]``,
    scalar ``gamma`` in [0, 1]; returns a scalar. σ = 0, γ = 1: −C_T(K) of Fazel et al. (2018).
    """
    return _gaussian_return(*_gaussian_args("gaussian_policy_return", problem, params, sigma0, gamma))


def gaussian_policy_gradient(problem: LQRProblem, params, sigma0, gamma=1.0):
    """Exact ∇θ J (Eq. 11.4.1) of ``gaussian_policy_return``, θ = (K, log σ), u = Kx + σε.

    ``jax.grad`` of the closed form; the arguments of ``gaussian_policy_return``; returns a pytree
    like ``params`` (``K [m, n]``, ``log_std [m]``). Convention u = K x. At γ = 1 the K part is
    −``finite_horizon_policy_gradient`` with W + B diag σ² Bᵀ (Fazel et al. 2018, Lemma 1).
    """
    return _gaussian_gradient(*_gaussian_args("gaussian_policy_gradient", problem, params, sigma0, gamma))
