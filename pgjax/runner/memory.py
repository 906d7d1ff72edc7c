"""A run's memory, estimated before anything compiles, so that a run that cannot fit is refused in
one line instead of dying in the allocator minutes later.

The estimate is a lower bound: the bytes of one rollout's ``Trajectory`` (``[T, B]`` leaves: obs and
next_obs at the env's observation dtype, the action — one value when discrete, ``action_size``
float32 otherwise — and five float32 scalars: reward, log-prob, terminated, truncated, time) plus
one env state per env (``jax.eval_shape`` of one ``env.reset``: traced, nothing runs), times the
seeds vmapped at once. Parameters, optimiser state and XLA's temporaries come on top, so a run
refused here would certainly not have fit; one let through may still not.
"""
from __future__ import annotations

import os
from typing import Optional

import jax

from pgjax.runner.driver import RunError

SCALARS = 5   # reward, log_prob, terminated, truncated, time


def _nbytes(tree) -> int:
    return sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree))


def estimate_bytes(cfg, seeds_at_once: int) -> int:
    """The lower bound of the module docstring, in bytes, for ``seeds_at_once`` vmapped seeds."""
    state = jax.eval_shape(cfg.env.reset, jax.random.PRNGKey(0))
    action = 4 if cfg.policy.discrete else 4 * int(cfg.env.action_size)
    per_step = 2 * _nbytes(state.obs) + action + 4 * SCALARS
    return seeds_at_once * cfg.num_envs * (cfg.num_steps * per_step + _nbytes(state))


def physical_memory() -> Optional[int]:
    """This machine's physical memory in bytes (``SC_PHYS_PAGES × SC_PAGE_SIZE``); None where the OS
    does not say."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _gib(n: int) -> str:
    return f"{n / 2**30:,.1f} GiB"


def check_fits(cfg, seeds_at_once: int, available: Optional[int] = None,
               lower: str = "num_envs, num_steps or --seed-batch") -> None:
    """``RunError`` in one line, with the estimate and how it was made, when ``estimate_bytes``
    exceeds ``available`` (default: ``physical_memory()``; no check when unknown); ``lower`` names
    what to lower."""
    available = physical_memory() if available is None else available
    if available is None:
        return
    need = estimate_bytes(cfg, seeds_at_once)
    if need > available:
        raise RunError(f"this run needs at least {_gib(need)} (one rollout of {seeds_at_once} seed(s) × "
                       f"num_envs {cfg.num_envs:,} × num_steps {cfg.num_steps:,}, and the env states) but "
                       f"the machine has {_gib(available)}; lower {lower}")


__all__ = ["estimate_bytes", "check_fits", "physical_memory"]
