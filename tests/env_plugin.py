"""An env from outside the package, as research code would write one (tests/test_registry.py).

``Drift`` is a point on a line that the action pushes: obs = (x, v), reward = -x², never done (the
time limit ends its episodes). The ``Broken*`` subclasses each plant one defect of Brax's protocol
that the door (``pgjax.envs.check_reset`` / ``check_step``) must refuse before compiling.
"""
import jax
import jax.numpy as jnp
from brax.envs.base import Env, State


class Drift(Env):
    """A bare env in Brax's protocol with no physics backend (``pipeline_state`` is None)."""

    @property
    def observation_size(self):
        return 2

    @property
    def action_size(self):
        return 1

    @property
    def backend(self):
        return "none"

    def reset(self, rng):
        x = jax.random.uniform(rng, (), minval=-1.0, maxval=1.0)
        return State(None, jnp.stack([x, 0.0]), jnp.zeros(()), jnp.zeros(()), {}, {})

    def step(self, state, action):
        x, v = state.obs
        v = v + 0.1 * action[0]
        x = x + 0.1 * v
        return state.replace(obs=jnp.stack([x, v]), reward=-x * x)


class BrokenResetRaises(Drift):
    def reset(self, rng):
        raise RuntimeError("the model file is missing")


class BrokenNotAState(Drift):
    def reset(self, rng):
        return super().reset(rng).obs, {}


class BrokenRewardShape(Drift):
    def reset(self, rng):
        return super().reset(rng).replace(reward=jnp.zeros(2))


class BrokenBoolDone(Drift):
    def reset(self, rng):
        return super().reset(rng).replace(done=jnp.array(False))


class BrokenInfo(Drift):
    def reset(self, rng):
        return super().reset(rng).replace(info=None)


class BrokenEmptyObs(Drift):
    def reset(self, rng):
        return super().reset(rng).replace(obs=jnp.zeros((2, 0)))


class BrokenActionSize(Drift):
    def step(self, state, action):
        return super().step(state, jnp.reshape(action, (3,)))   # expects 3 numbers, action_size says 1


class BrokenStepShape(Drift):
    def step(self, state, action):
        return super().step(state, action).replace(obs=jnp.zeros(3))


class BrokenNoActionSize(Drift):
    action_size = None
