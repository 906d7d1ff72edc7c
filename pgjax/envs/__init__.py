"""Environments, all in Brax's protocol (``reset(key) -> State``, ``step(state, action) -> State``).

``make(name, **kw)`` returns an *unbatched* env wrapped with a time limit, auto-reset and the
true-next-observation record (``pgjax.envs.wrappers``); the rollout batches it with ``jax.vmap``.
"""
from __future__ import annotations

from typing import Callable, Dict

from pgjax.envs._quiet import import_mjx_quietly

import_mjx_quietly()  # before brax (imported by the wrappers) pulls in mujoco.mjx

from pgjax.envs.wrappers import RecordNextObs, wrap_for_training  # noqa: E402

BRAX_ENVS = ("inverted_pendulum", "inverted_double_pendulum", "reacher", "hopper", "ant",
             "halfcheetah", "walker2d", "swimmer", "pusher", "humanoid", "humanoidstandup")
BRAX_BACKENDS = ("mjx", "spring", "positional", "generalized")
DEFAULT_EPISODE_LENGTH = 1000


def _brax(name: str, backend: str = "mjx", **kw):
    from brax import envs as brax_envs
    if backend not in BRAX_BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid backends: {', '.join(BRAX_BACKENDS)}")
    return brax_envs.get_environment(name, backend=backend, **kw)


def _own(module: str, attr: str) -> Callable:
    """A constructor that imports ``pgjax.envs.<module>`` only when the env is built."""
    def build(**kw):
        import importlib
        return getattr(importlib.import_module(f"pgjax.envs.{module}"), attr)(**kw)
    return build


PGJAX_ENVS: Dict[str, Callable] = {
    "two_action": _own("bandit", "TwoActionBandit"),
    "tabular": _own("tabular", "random_env"),
    "lqr": _own("lqr", "LQREnv"),
    "tetris": _own("tetris", "Tetris"),
}


def _pgjax_envs() -> Dict[str, Callable]:
    return PGJAX_ENVS


def env_names():
    """All names ``make`` accepts."""
    return tuple(BRAX_ENVS) + tuple(_pgjax_envs())


def make(name: str, episode_length: int = DEFAULT_EPISODE_LENGTH, backend: str = "mjx",
         wrap: bool = True, **kw):
    """Build env ``name`` (Brax or pgjax's own) with a time limit and auto-reset.

    ``backend`` applies to Brax envs only (default ``mjx``). ``wrap=False`` returns the bare env.
    """
    own = _pgjax_envs()
    if name in BRAX_ENVS:
        env = _brax(name, backend, **kw)
    elif name in own:
        env = own[name](**kw)
    else:
        raise ValueError(f"unknown env {name!r}; valid envs: {', '.join(env_names())}")
    return wrap_for_training(env, episode_length) if wrap else env


__all__ = ["make", "env_names", "wrap_for_training", "RecordNextObs", "BRAX_ENVS", "BRAX_BACKENDS"]
