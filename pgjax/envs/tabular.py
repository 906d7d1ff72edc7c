"""Finite (tabular) MDPs as a Brax-protocol env; their exact J, ∇J, d_π and Q/V live in ``pgjax.lecture.exact``.

``TabularMDPEnv`` steps a ``pgjax.lecture.exact.TabularMDP`` with a Gibbs-policy observation; the exact
quantities every estimator is tested against (finite-horizon J and ∇J, discounted V/Q/d_γ, the
policy gradient theorem, Eq. 11.8.1) are pure maths in ``pgjax.lecture.exact`` and re-exported here.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

from pgjax.lecture.exact import (  # noqa: F401  (re-exported: pgjax.envs.tabular.<name> keeps working)
    TabularMDP,
    discounted_return,
    discounted_state_distribution,
    discounted_values,
    finite_horizon_gradient,
    finite_horizon_return,
    finite_horizon_values,
    policy_gradient_theorem,
    policy_table,
    random_mdp,
)


def random_env(seed: int = 0, num_states: int = 4, num_actions: int = 3, num_features=None):
    """``TabularMDPEnv`` of a seeded ``random_mdp`` (what ``pgjax.envs.make("tabular", ...)`` builds)."""
    return TabularMDPEnv(random_mdp(jax.random.PRNGKey(seed), num_states, num_actions, num_features))


class TabularMDPEnv(Env):
    """A ``TabularMDP`` in Brax's protocol. obs = {"features": [A,d], "mask": [A], "value_features": one-hot [S]}.

    The state index is ``pipeline_state``; the sampling key lives in ``info["rng"]`` so that
    episodes after an auto-reset draw fresh transitions. No terminal states (time limits come
    from the wrapper), so ``done`` is always 0.
    """

    def __init__(self, mdp: TabularMDP):
        self.mdp = mdp

    def _obs(self, s):
        S, A = self.mdp.r.shape
        return {"features": self.mdp.features[s], "mask": jnp.ones((A,), bool),
                "value_features": jax.nn.one_hot(s, S, dtype=jnp.float32)}

    def reset(self, rng) -> State:
        k0, rng = jax.random.split(rng)
        s = jax.random.choice(k0, self.mdp.p0.shape[0], p=self.mdp.p0).astype(jnp.int32)
        return State(pipeline_state=s, obs=self._obs(s), reward=jnp.zeros((), jnp.float32),
                     done=jnp.zeros((), jnp.float32), metrics={}, info={"rng": rng})

    def step(self, state: State, action) -> State:
        s = state.pipeline_state
        k, rng = jax.random.split(state.info["rng"])
        s_next = jax.random.choice(k, self.mdp.p0.shape[0], p=self.mdp.P[s, action]).astype(jnp.int32)
        info = dict(state.info, rng=rng)
        return state.replace(pipeline_state=s_next, obs=self._obs(s_next),
                             reward=self.mdp.r[s, action].astype(jnp.float32), info=info)

    @property
    def observation_size(self):
        S, A, d = self.mdp.features.shape
        return {"features": (A, d), "mask": (A,), "value_features": (S,)}

    @property
    def action_size(self) -> int:
        return int(self.mdp.r.shape[1])

    @property
    def backend(self) -> str:
        return "pgjax"
