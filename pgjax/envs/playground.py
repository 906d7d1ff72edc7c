"""MuJoCo Playground's DM Control suite in Brax's protocol (the optional extra ``pgjax[playground]``).

Playground's envs already follow Brax's ``reset``/``step`` shape, but their ``State`` holds the MJX
``data`` where Brax's holds ``pipeline_state`` (which Brax's ``AutoResetWrapper`` restores), and they
default to MJX's warp implementation. ``PlaygroundEnv`` adapts one env without copying it: the
Playground state travels as a Brax ``State`` whose ``pipeline_state`` is Playground's ``data``, and
pgjax's own wrappers (``wrap_for_training``) add the time limit, the true next observation and the
auto-reset. DM Control tasks end early only when the physics diverges (a NaN in ``qpos``/``qvel``:
``done`` without truncation); the time limit is the wrapper's, so ``info["truncation"]`` is 1 there
only — the same split Playground's own ``wrap_for_brax_training`` makes with Brax's
``EpisodeWrapper``.

The env table's rows of ``TASKS`` exist whether or not Playground is installed, so the env table and the
documents generated from it do not depend on the machine; without it each row's ``unavailable``
says in one line how to install it. Playground's locomotion and manipulation tasks clone the
mujoco_menagerie repository from GitHub when first loaded; ``load`` refuses them in one line
(``ValueError``) when that fetch fails, e.g. offline.
"""
from __future__ import annotations

import contextlib
import importlib.util
import io
from typing import Dict

import jax
from brax.envs.base import Env, State

INSTALL = "pip install 'pgjax[playground]'"

IMPLS = ("jax",)
"""The MJX implementations the rows build with (first = default). On a CPU the jax one is the fast
one: MJX's warp implementation also runs there but about 60 times slower and logs every kernel it
loads (``benchmarks/playground_backends.py --impl jax warp``)."""

TASKS: Dict[str, str] = {
    "CartpoleBalance": "cart-pole, keep the pole upright",
    "CartpoleSwingup": "cart-pole, swing the pole up and balance it",
    "PendulumSwingup": "pendulum, swing up and balance",
    "ReacherEasy": "2-link arm reaching a large target",
    "AcrobotSwingup": "acrobot, swing up and balance",
    "CheetahRun": "planar cheetah running forward",
    "WalkerWalk": "planar biped walking",
    "HopperHop": "one-legged hopper hopping forward",
    "SwimmerSwimmer6": "6-link swimmer swimming to a target",
}
"""The DM Control tasks with env rows and presets (their model files ship in Playground's wheel)."""


def installed() -> bool:
    """Whether MuJoCo Playground (module ``mujoco_playground``) can be imported, without importing it
    (the import takes seconds)."""
    return importlib.util.find_spec("mujoco_playground") is not None


def not_installed_reason() -> str:
    """The rows' ``unavailable`` text: "" when Playground is installed, else how to install it."""
    return "" if installed() else f"it needs MuJoCo Playground, which is not installed ({INSTALL})"


def _playground():
    # deferred: mujoco_playground is optional and takes seconds to import (it loads warp)
    import mujoco_playground
    return mujoco_playground


def _needs_fetch(pg, name: str) -> bool:
    return name in pg.locomotion.ALL_ENVS or name in pg.manipulation.ALL_ENVS


def _fetch_models(pg, name: str) -> None:
    """Run Playground's fetch of mujoco_menagerie (a ``git clone``; a no-op once it is there) with its
    progress output captured; ``ValueError`` in one line when it fails (offline, no git)."""
    mjx_env = pg._src.mjx_env
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            mjx_env.ensure_menagerie_exists()
    except Exception as e:   # CalledProcessError (clone failed), OSError (no git), whatever the fetch raises
        raise ValueError(f"Playground's {name} needs the mujoco_menagerie models, which Playground clones "
                         f"from GitHub into {mjx_env.MENAGERIE_PATH} when the task is first loaded, and that "
                         f"fetch failed ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else 'no message'});"
                         " run it once online, or use a DM Control task (their models ship in the wheel)") from None


def other_task(name: str) -> bool:
    """Whether ``name`` is one of Playground's tasks without a pgjax row (its locomotion and
    manipulation sets, the DM Control tasks not in ``TASKS``); imports Playground, so it is asked only
    of a name the env table does not know."""
    return installed() and name not in TASKS and name in _playground().registry.ALL_ENVS


def load(name: str, impl: str = IMPLS[0], **config_overrides):
    """Playground's env ``name`` (its registry's name) with MJX implementation ``impl`` and any other
    config overrides (e.g. ``episode_length``); a task whose models must be fetched first is fetched,
    or refused in one line (``ValueError``)."""
    if not installed():
        raise ValueError(f"env {name!r} {not_installed_reason()}")
    pg = _playground()
    if name not in pg.registry.ALL_ENVS:
        raise ValueError(f"MuJoCo Playground has no env {name!r}")
    if _needs_fetch(pg, name):
        _fetch_models(pg, name)
    return pg.registry.load(name, config_overrides=dict(config_overrides, impl=impl))


class PlaygroundEnv(Env):
    """A MuJoCo Playground env speaking Brax's protocol: ``reset(key) -> State``, ``step(state, action)
    -> State``, with Playground's ``data`` as ``State.pipeline_state``; everything else (``obs``,
    ``reward``, ``done``, ``metrics``, ``info``) passes through unchanged."""

    def __init__(self, env, impl: str = IMPLS[0]):
        self.playground_env = env
        self._impl = impl

    def reset(self, rng: jax.Array) -> State:
        return _to_brax(self.playground_env.reset(rng))

    def step(self, state: State, action: jax.Array) -> State:
        return _to_brax(self.playground_env.step(_to_playground(state), action))

    @property
    def observation_size(self):
        return self.playground_env.observation_size

    @property
    def action_size(self) -> int:
        return self.playground_env.action_size

    @property
    def backend(self) -> str:
        return f"mjx ({self._impl})"

    @property
    def dt(self) -> float:
        return self.playground_env.dt


def _to_brax(s) -> State:
    return State(pipeline_state=s.data, obs=s.obs, reward=s.reward, done=s.done, metrics=s.metrics, info=s.info)


def _to_playground(s: State):
    return _playground().State(data=s.pipeline_state, obs=s.obs, reward=s.reward, done=s.done,
                               metrics=s.metrics, info=s.info)


def make(name: str, backend: str = IMPLS[0], differentiable: bool = False, **kw) -> PlaygroundEnv:
    """The bare adapted env of Playground task ``name`` (an env row's ``build``): ``backend`` is the
    MJX implementation; not differentiable (MJX's solver loop; ``apg`` is refused on these rows)."""
    if backend not in IMPLS:
        raise ValueError(f"unknown backend {backend!r} for Playground's {name}; valid: {', '.join(IMPLS)}")
    if differentiable:
        raise ValueError(f"Playground's {name} is not made differentiable by pgjax")
    return PlaygroundEnv(load(name, impl=backend, **kw), impl=backend)


def builder(name: str):
    """The ``build`` of task ``name``'s env row: ``(backend, differentiable, **kw) -> PlaygroundEnv``."""
    return lambda **kw: make(name, **kw)


__all__ = ["PlaygroundEnv", "make", "load", "builder", "installed", "not_installed_reason", "TASKS", "IMPLS",
           "INSTALL"]
