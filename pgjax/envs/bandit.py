"""The lecture's two-action, one-state example (§11.8): f(s,a₀)=3, f(s,a₁)=1, Q=(1, 100).

A one-step episode: the agent picks an action from the Gibbs policy over the features and
receives the action's value as reward, then the episode terminates.
"""
from __future__ import annotations

import jax.numpy as jnp
from brax.envs.base import Env, State

from pgjax.core import checks


class TwoActionBandit(Env):
    """One state, two actions with features ``features [2, 1]`` and deterministic rewards ``q [2]``."""

    def __init__(self, features=((3.0,), (1.0,)), rewards=(1.0, 100.0)):
        self.features = jnp.asarray(features, jnp.float32)
        self.rewards = jnp.asarray(rewards, jnp.float32)
        checks.rank("TwoActionBandit", "features", self.features, 2)
        checks.shape("TwoActionBandit", "rewards", self.rewards, (self.features.shape[0],),
                     f"[A] = [{self.features.shape[0]}] (one per action)")

    def _obs(self):
        A = self.features.shape[0]
        return {"features": self.features, "mask": jnp.ones((A,), bool),
                "value_features": jnp.ones((1,), jnp.float32)}

    def reset(self, rng) -> State:
        return State(pipeline_state=jnp.zeros((), jnp.int32), obs=self._obs(),
                     reward=jnp.zeros((), jnp.float32), done=jnp.zeros((), jnp.float32))

    def step(self, state: State, action) -> State:
        return state.replace(reward=self.rewards[action], done=jnp.ones((), jnp.float32))

    @property
    def observation_size(self):
        return {"features": tuple(self.features.shape), "mask": (self.features.shape[0],),
                "value_features": (1,)}

    @property
    def action_size(self) -> int:
        return int(self.features.shape[0])

    @property
    def backend(self) -> str:
        return "pgjax"
