"""The door: an env registered from outside pgjax is checked against Brax's protocol before anything
compiles, by ``jax.eval_shape`` on ``reset`` and ``step`` (shapes only), each failure one line.

``pgjax.registry.presets.build`` runs ``check_reset`` then, with the policy's action, ``check_step`` on
the rows ``pgjax.envs.foreign`` names; pgjax's own rows are left to the test suite (an MJX step's
trace costs seconds).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State


class ProtocolError(ValueError):
    """An env that does not speak Brax's protocol: one line saying what is wrong, found before compiling."""


def _show(x) -> str:
    leaves = jax.tree.leaves(x)
    if len(leaves) == 1 and hasattr(leaves[0], "shape") and x is leaves[0]:
        return f"{leaves[0].dtype}{list(leaves[0].shape)}"
    return str(jax.tree.map(lambda v: f"{v.dtype}{list(v.shape)}" if hasattr(v, "shape") else type(v).__name__, x))


def _first_line(e: Exception) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0] if text else ''}".rstrip(": ")


def _check_state(name: str, what: str, s) -> None:
    if not isinstance(s, State):
        raise ProtocolError(f"env {name!r}: {what} must return a brax.envs.State (pipeline_state, obs, reward, "
                            f"done, metrics, info), got {type(s).__name__}")
    for field in ("reward", "done"):
        v = getattr(s, field)
        if not (hasattr(v, "shape") and v.shape == () and jnp.issubdtype(v.dtype, jnp.floating)):
            raise ProtocolError(f"env {name!r}: {what}'s {field} must be a float scalar (one env, unbatched), "
                                f"got {_show(v)}")
    for field in ("info", "metrics"):
        if not isinstance(getattr(s, field), dict):
            raise ProtocolError(f"env {name!r}: {what}'s {field} must be a dict (Brax's wrappers write into "
                                f"it), got {type(getattr(s, field)).__name__}")
    obs = jax.tree.leaves(s.obs)
    if not obs or not all(hasattr(x, "shape") and x.size > 0 and (jnp.issubdtype(x.dtype, jnp.number)
                                                                  or x.dtype == jnp.bool_) for x in obs):
        raise ProtocolError(f"env {name!r}: {what}'s obs must be an array of numbers (or a pytree of them) "
                            f"with no empty dimension, got {_show(s.obs)}")


def check_reset(env, name: str, continuous: bool = False):
    """The shapes of ``env.reset(key)`` (``jax.eval_shape``: nothing compiles), once checked: a
    ``brax.envs.State`` whose reward and done are float scalars, info and metrics dicts and obs arrays
    of numbers (and, for ``continuous`` actions, a positive integer ``env.action_size``).
    ``ProtocolError`` (one line) otherwise; ``check_step`` checks the step."""
    size = getattr(env, "action_size", None)
    if continuous and (isinstance(size, bool) or not isinstance(size, int) or size < 1):
        raise ProtocolError(f"env {name!r}: action_size must be a positive integer (the length of the "
                            f"action step takes), got {size!r}")
    try:
        out = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    except Exception as e:   # the env's own code: whatever it raises is the reason
        raise ProtocolError(f"env {name!r}: reset(key) fails when traced: {_first_line(e)}") from None
    _check_state(name, "reset(key)", out)
    return out


def check_step(env, name: str, state, action) -> None:
    """``env.step(state, action)`` traced (``jax.eval_shape``) from ``check_reset``'s ``state`` with the
    policy's ``action``: it must run and return a state of the reset's structure, shapes and dtypes
    (the rollout's ``lax.scan`` carries it). ``ProtocolError`` (one line) otherwise."""
    try:
        out = jax.eval_shape(env.step, state, action)
    except Exception as e:   # the env's own code: whatever it raises is the reason
        raise ProtocolError(f"env {name!r}: step(state, action) fails when traced with an action of "
                            f"{_show(action)}: {_first_line(e)}") from None
    _check_state(name, "step(state, action)", out)
    before = dict(jax.tree_util.tree_flatten_with_path(state)[0])
    after = dict(jax.tree_util.tree_flatten_with_path(out)[0])
    for path in list(before) + [p for p in after if p not in before]:
        a, b = before.get(path), after.get(path)
        if a is None or b is None or a.shape != b.shape or a.dtype != b.dtype:
            show = lambda v: "missing" if v is None else f"{v.dtype}{list(v.shape)}"
            raise ProtocolError(f"env {name!r}: step(state, action) must return a state like reset's (the "
                                f"rollout's lax.scan carries it): {jax.tree_util.keystr(path)} is "
                                f"{show(a)} after reset, {show(b)} after step")


__all__ = ["ProtocolError", "check_reset", "check_step"]
