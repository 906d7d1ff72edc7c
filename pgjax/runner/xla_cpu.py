"""The XLA:CPU flag that keeps seed-vmapped MJX runs from deadlocking, and how to turn it on.

On jaxlib 0.10.2's CPU runtime, the whole-run program of 16 seeds vmapped over MJX envs
(``jax.jit(jax.vmap(train))``, what ``pgjax.runner.sweep.sweep_seeds`` and ``pgjax train --seeds N``
run) hung in ``block_until_ready`` — every thread parked, one worker in
``CpuPjRtRawLoadedExecutable::Execute -> BlockUntilReady`` — unless XLA's concurrency-optimised
thunk scheduler is turned off (``benchmarks/sweep_hang_repro.py`` reproduces it). The flag slows
single-seed programs (``benchmarks/xla_flag_cost.py`` measures how much), so pgjax sets it only
where the hang was seen: runs of more than one seed. XLA
reads ``XLA_FLAGS`` once, when JAX creates its first backend, so the flag must be set before the
first computation.
"""
from __future__ import annotations

import os
import warnings

import jax

from pgjax import envs

try:   # private, hence guarded: the check is advisory only
    from jax._src import xla_bridge
except ImportError:
    xla_bridge = None

SWEEP_HANG_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"


def sweep_hang_workaround_enabled() -> bool:
    """Whether ``SWEEP_HANG_FLAG`` is in ``XLA_FLAGS`` (it only takes effect if it was there
    before JAX's first computation)."""
    return SWEEP_HANG_FLAG in os.environ.get("XLA_FLAGS", "").split()


def _backends_initialized() -> bool:
    return bool(getattr(xla_bridge, "backends_are_initialized", lambda: False)())


def enable_sweep_hang_workaround() -> bool:
    """Append ``SWEEP_HANG_FLAG`` to ``XLA_FLAGS``; returns whether it is in effect.

    Call it before JAX's first computation (e.g. first thing in a script that sweeps seeds).
    If JAX's backend already exists the flag cannot take effect: warns and returns False."""
    if sweep_hang_workaround_enabled():
        return True
    if _backends_initialized():
        warnings.warn(f"JAX's backend is already initialised, so {SWEEP_HANG_FLAG} cannot take effect: "
                      "set it in XLA_FLAGS before the first computation (seed-vmapped MJX runs can "
                      "deadlock on XLA:CPU without it; see pgjax/runner/xla_cpu.py)", RuntimeWarning, stacklevel=2)
        return False
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + SWEEP_HANG_FLAG).strip()
    return True


def warn_if_sweep_may_hang(num_seeds: int) -> None:
    """Warn once per call site when ``num_seeds > 1`` seeds run vmapped on XLA:CPU without the flag."""
    if num_seeds <= 1 or sweep_hang_workaround_enabled():
        return
    if jax.default_backend() != "cpu":
        return
    warnings.warn(f"{num_seeds} seeds vmapped on XLA:CPU without {SWEEP_HANG_FLAG} in XLA_FLAGS: such "
                  "runs deadlocked on jaxlib 0.10.2 here. Call "
                  "pgjax.runner.xla_cpu.enable_sweep_hang_workaround() before JAX's first computation, or "
                  "set the flag in XLA_FLAGS.", RuntimeWarning, stacklevel=3)


CPU_DEVICES_HANG = ("splitting the run axis over several XLA:CPU devices (--xla_force_host_platform_device_count) "
                    "deadlocks on Brax physics under jaxlib 0.10.2, with or without " + SWEEP_HANG_FLAG
                    + "; run on one CPU device, on GPUs, or as several processes "
                    "(--num-processes)")


def multi_device_refusal(env_name: str) -> "str | None":
    """Why this process's devices cannot share a run axis for ``env_name``, or None: several
    XLA:CPU devices with a Brax env deadlocked (every thread parked); pgjax's own envs run."""
    devices = jax.local_devices()
    if len(devices) > 1 and devices[0].platform == "cpu" and envs.spec(env_name).backends:
        return f"{env_name}: {CPU_DEVICES_HANG}"
    return None
