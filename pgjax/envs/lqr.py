"""Linear–quadratic regulator as a Brax-protocol environment (§11.3, for sampled policy gradients).

x' = A x + B u + w, w ~ N(0, W); reward = −(xᵀQx + uᵀRu) of the current state and action;
x0 ~ N(0, Σ0) at reset; never terminal (``done`` is always 0: time limits come from Brax's
``EpisodeWrapper``). The state is x (``pipeline_state`` and ``obs``); the noise key lives in
``state.info["rng"]`` so that Brax's ``AutoResetWrapper`` does not replay it. The policy
(e.g. u = K x + σε, ``pgjax.core.policies.linear_gaussian``) lives elsewhere.

float32 (the rollout's dtype). The exact costs and gradients to compare against are in
``pgjax.lecture.lqr``: the expected return of u = K x over T steps is −``finite_horizon_policy_cost``.

Caveat (Brax's ``AutoResetWrapper``): it restarts an episode from the state of the *first* reset,
so under it every episode of one env starts from the same x0; x0 is fresh per env of a vmapped
batch, not per episode. For a fresh x0 ~ N(0, Σ0) every episode, call ``reset`` with a new key.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from pgjax.core import checks
from pgjax.lecture.lqr import double_integrator


def _matrix(name, X, shape):
    X = np.asarray(X, np.float64)
    checks.shape("LQREnv", name, X, shape)
    return X


def _psd_sqrt(name, S):
    checks.symmetric("LQREnv", name, S, "psd")
    lam, U = np.linalg.eigh(0.5 * (S + S.T))
    return (U * np.sqrt(np.clip(lam, 0.0, None))) @ U.T


class LQREnv(Env):
    """x' = A x + B u + w, reward −(xᵀQx + uᵀRu), x0 ~ N(0, sigma0), w ~ N(0, noise_cov).

    ``A [n, n]``, ``B [n, m]``, ``Q [n, n]``, ``R [m, m]``, ``sigma0 [n, n]``, ``noise_cov [n, n]``
    or None (noiseless). With no arguments (``pgjax.envs.make("lqr")``) it is
    ``pgjax.lecture.lqr.double_integrator()``; Q, R and sigma0 default to identities.
    """

    def __init__(self, A=None, B=None, Q=None, R=None, sigma0=None, noise_cov=None):
        if (A is None) != (B is None):
            raise ValueError("give both A and B, or neither (the double integrator)")
        if A is None:
            d = double_integrator()
            A, B = d.A, d.B
            Q, R, sigma0 = (d.Q if Q is None else Q), (d.R if R is None else R), \
                (d.sigma0 if sigma0 is None else sigma0)
        B = np.asarray(B, np.float64)
        checks.rank("LQREnv", "B", B, 2)
        n, m = B.shape
        A = _matrix("A", A, (n, n))
        Q = _matrix("Q", np.eye(n) if Q is None else Q, (n, n))
        R = _matrix("R", np.eye(m) if R is None else R, (m, m))
        sigma0 = _matrix("sigma0", np.eye(n) if sigma0 is None else sigma0, (n, n))
        f32 = lambda x: jnp.asarray(x, jnp.float32)
        self.A, self.B, self.Q, self.R = f32(A), f32(B), f32(Q), f32(R)
        self.sigma0 = f32(sigma0)
        self._x0_scale = f32(_psd_sqrt("sigma0", sigma0))
        if noise_cov is None:
            self.noise_cov, self._noise_scale = None, None
        else:
            W = _matrix("noise_cov", noise_cov, (n, n))
            self.noise_cov, self._noise_scale = f32(W), f32(_psd_sqrt("noise_cov", W))

    def reset(self, rng: jax.Array) -> State:
        rng, key = jax.random.split(rng)
        x0 = self._x0_scale @ jax.random.normal(key, (self.observation_size,), jnp.float32)
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=x0, obs=x0, reward=zero, done=zero, metrics={},
                     info={"rng": rng})

    def step(self, state: State, action: jax.Array) -> State:
        x, u = state.pipeline_state, jnp.asarray(action, jnp.float32)
        checks.shape("LQREnv.step", "action", u, (self.action_size,))
        cost = x @ self.Q @ x + u @ self.R @ u
        x_next = self.A @ x + self.B @ u
        info = dict(state.info)
        if self._noise_scale is not None:
            rng, key = jax.random.split(state.info["rng"])
            x_next = x_next + self._noise_scale @ jax.random.normal(key, x.shape, jnp.float32)
            info["rng"] = rng
        return state.replace(pipeline_state=x_next, obs=x_next, reward=-cost,
                             done=jnp.zeros((), jnp.float32), info=info)

    @property
    def observation_size(self) -> int:
        return int(self.A.shape[0])

    @property
    def action_size(self) -> int:
        return int(self.B.shape[1])

    @property
    def backend(self) -> str:
        return "pgjax"
