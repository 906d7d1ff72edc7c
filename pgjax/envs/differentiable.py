"""Reverse-mode differentiable Brax envs (what ``pgjax.agents.apg`` needs).

MJX's constraint solver runs a ``lax.while_loop`` (until converged, at most ``opt.iterations``
times), which reverse-mode autodiff rejects; with ``opt.iterations == 1`` it takes one Newton step
without a loop (its line search is a fixed-length scan). With no active constraint
(inverted_pendulum away from its joint limits) one Newton step is exact, so the physics is
unchanged there. Brax's spring pipeline needs no change (tested); positional and generalized are
not checked.
"""
from __future__ import annotations

import copy


def _is_loop_solver(env) -> bool:
    base = getattr(env, "unwrapped", env)
    sys = getattr(base, "sys", None)
    return (getattr(base, "backend", None) == "mjx" and sys is not None
            and int(sys.opt.iterations) > 1)


def differentiable(env):
    """A bare (unwrapped) Brax env made reverse-mode differentiable: a copy whose MJX solver takes a
    single Newton iteration (``opt.iterations = 1``); other envs are returned unchanged."""
    if hasattr(env, "env"):
        raise ValueError("differentiable() takes a bare env (pgjax.envs.make(..., wrap=False)); "
                         "wrap it afterwards with pgjax.envs.wrap_for_training")
    if not _is_loop_solver(env):
        return env
    out = copy.copy(env)
    out.sys = env.sys.tree_replace({"opt.iterations": 1})
    return out


def check_differentiable(env) -> None:
    """Raise ``ValueError`` (before tracing) for an env known to break reverse-mode autodiff."""
    if _is_loop_solver(env):
        raise ValueError("this MJX env's constraint solver uses a lax.while_loop "
                         f"(opt.iterations = {int(env.unwrapped.sys.opt.iterations)}), which "
                         "jax.grad cannot differentiate: build it with pgjax.envs.make(..., differentiable=True) or "
                         "wrap pgjax.envs.differentiable.differentiable(bare_env)")
