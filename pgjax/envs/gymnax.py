"""gymnax's discrete tasks (CartPole-v1, Acrobot-v1, MinAtar) in Brax's protocol, and their env-table rows.

``GymnaxEnv(name)`` wraps one gymnax env without its auto-reset: ``step`` calls gymnax's
``step_env`` (the transition alone) and reports ``done`` = gymnax's *terminated* only. The time
limit, the auto-reset and the true next observation are then pgjax's one path for every env
(``wrap_for_training``: Brax's ``EpisodeWrapper`` → ``RecordNextObs`` → ``AutoResetWrapper``),
with the rows' presets setting ``episode_length`` to gymnax's own ``max_steps_in_episode``. So
``state.done`` is 1 at either end, ``state.info["truncation"]`` is 1 at the time limit only (0 where
the last step also terminates, as Brax's rule and ``done·(1 − truncation)`` both say), and
``info["next_obs"]`` is the pre-reset observation, gymnax's ``info["final_observation"]``
(tests/test_gymnax.py checks all three against gymnax's own auto-resetting ``step``).

Why not gymnax's auto-reset: its time limit would be a second one beside ``episode_length``
(which ``--episode-length``, the evaluation horizon and Monte Carlo methods read), and its reset
observation would need a second next-observation path. The cost is Brax's auto-reset rule: an
env restarts from the start state of its own first reset (as Brax's MuJoCo tasks and Tetris do),
while randomness inside episodes stays fresh, drawn from ``state.info["rng"]``, which the
auto-reset does not restore.

Observations are flattened to ``float32 [obs_size]`` (MinAtar's 10×10×C images become 100·C
inputs; ``image_shape`` keeps the shape). gymnax is imported when an env is built (its import
pulls in matplotlib, seaborn and gymnasium, about 2 s); ``pgjax.envs`` lists its rows either way and,
where gymnax is missing, they say how to install it (``unavailable`` = ``missing()``).
"""
from __future__ import annotations

import importlib.util
import math

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

TASKS = {
    "CartPole-v1": "gymnax CartPole-v1: balance a pole on a cart, +1 a step, 500-step limit",
    "Acrobot-v1": "gymnax Acrobot-v1: swing a two-link arm's tip above a line, −1 a step, 500-step limit",
    "Breakout-MinAtar": "gymnax MinAtar Breakout: 10×10×4 image, 3 actions, 1000-step limit",
    "SpaceInvaders-MinAtar": "gymnax MinAtar Space Invaders: 10×10×6 image, 4 actions, 1000-step limit",
    "Asterix-MinAtar": "gymnax MinAtar Asterix: 10×10×4 image, 5 actions, 1000-step limit",
    "Freeway-MinAtar": "gymnax MinAtar Freeway: 10×10×7 image, 3 actions, 2500-step limit",
}
"""The gymnax tasks in pgjax's env table, by gymnax's names, with their ``pgjax list`` line."""

INSTALL = "pip install 'pgjax[gymnax]'"
# gymnax 1.0.1's bsuite MNIST loader imports six, which gymnax does not declare: both must be there.
_MODULES = ("gymnax", "six")


def missing() -> str:
    """Why the gymnax rows cannot run here ("" when gymnax and six are importable), in one line."""
    absent = [m for m in _MODULES if importlib.util.find_spec(m) is None]
    if not absent:
        return ""
    return f"{' and '.join(absent)} {'is' if len(absent) == 1 else 'are'} not installed; install with: {INSTALL}"


class GymnaxEnv(Env):
    """One gymnax env in Brax's protocol, without gymnax's auto-reset or time limit (module docstring).

    ``pipeline_state`` is gymnax's env state (its ``time`` is gymnax's own step counter), ``obs`` the
    flattened float32 observation, ``reward`` and ``done`` (terminated) float32 scalars, and
    ``info["rng"]`` the key the next transition draws from. ``params`` replaces the task's default
    ``EnvParams`` (e.g. ``max_steps_in_episode``, which the adapter itself never reads)."""

    def __init__(self, name: str, params=None):
        if name not in TASKS:
            raise ValueError(f"unknown gymnax task {name!r}; valid: {', '.join(TASKS)}")
        if missing():
            raise ImportError(f"gymnax task {name!r}: {missing()}")
        import gymnax  # deferred: a 2 s import (matplotlib, seaborn, gymnasium), needed only to build
        self.name = name
        self.env, default = gymnax.make(name)
        self.params = default if params is None else params
        space = self.env.observation_space(self.params)
        self.image_shape = tuple(space.shape) if len(space.shape) == 3 else None
        self._obs_size = math.prod(space.shape)

    @property
    def max_steps_in_episode(self) -> int:
        """gymnax's own time limit for the task (what the rows' presets use as ``episode_length``)."""
        return int(self.params.max_steps_in_episode)

    def _obs(self, obs) -> jax.Array:
        return jnp.reshape(obs, (-1,)).astype(jnp.float32)

    def reset(self, rng: jax.Array) -> State:
        """gymnax's ``reset_env`` from one half of ``rng``; the other half goes to ``info["rng"]``."""
        k_reset, k_next = jax.random.split(rng)
        obs, env_state = self.env.reset_env(k_reset, self.params)
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=env_state, obs=self._obs(obs), reward=zero, done=zero, metrics={},
                     info={"rng": k_next})

    def step(self, state: State, action: jax.Array) -> State:
        """gymnax's ``step_env`` on an integer action; ``done`` = its terminated flag (no time limit)."""
        key, k_step = jax.random.split(state.info["rng"])
        obs, env_state, reward, terminated, _ = self.env.step_env(k_step, state.pipeline_state, action,
                                                                 self.params)
        return state.replace(pipeline_state=env_state, obs=self._obs(obs),
                             reward=jnp.asarray(reward, jnp.float32),
                             done=jnp.asarray(terminated, jnp.float32), info={**state.info, "rng": key})

    @property
    def observation_size(self) -> int:
        return self._obs_size

    @property
    def action_size(self) -> int:
        """The number of discrete actions (the policy samples an index in ``range(action_size)``)."""
        return int(self.env.num_actions)

    @property
    def backend(self) -> str:
        return "gymnax"


def builder(name: str):
    """The env-table ``build`` of task ``name``: ``(params=None) -> GymnaxEnv(name, params)``."""
    def build(params=None):
        return GymnaxEnv(name, params)
    build.__name__ = f"gymnax_{name}"
    return build


__all__ = ["GymnaxEnv", "TASKS", "INSTALL", "missing", "builder"]
