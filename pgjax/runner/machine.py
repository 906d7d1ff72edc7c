"""The machine record beside every measured number: CPU, cores, load, devices, versions, the
machine speed of ``shared/tools/machine_speed.py``, and the git commit the code came from.

Only the standard library is imported at module level and nothing from pgjax, so a script in a
venv without pgjax (``benchmarks/brax_ppo_worker.py``, Brax's own pins) loads this one file and
records its machine the same way. jax and Brax are imported inside the functions that need them.

The machine speed is the steps/s of a bare jitted ``lax.scan`` of Brax's inverted_pendulum (MJX)
at B = 512 envs with random actions, and that divided by 68,000 (the machine where the project's
wall-time targets were set): a wall time W measured here is about W·factor there.
"""
from __future__ import annotations

import os
import platform
import subprocess
import time
import warnings
from importlib import metadata

REFERENCE_STEPS_PER_S = 68_000.0   # machine_speed.py's reference machine

PACKAGES = ("pgjax", "jax", "jaxlib", "brax", "mujoco", "mujoco-mjx", "optax", "chex", "numpy",
            "flax", "orbax-checkpoint", "scipy", "matplotlib")
"""The libraries whose versions a run records (``config.json``) and ``pgjax --version`` prints."""


def package_versions() -> dict:
    """``{"python": ..., name: version or None}`` for the libraries in ``PACKAGES``."""
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else ``platform.processor()`` or the machine type."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def loadavg():
    """The 1, 5 and 15 minute load averages, or None where the OS has none."""
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None


def git_state(path: str) -> dict:
    """``{"commit", "dirty"}`` of the git checkout holding ``path``: None, None outside one (an
    installed package); ``dirty`` is True when tracked files differ from the commit (the numbers
    then belong to no commit exactly). Files under ``docs/results/`` do not count: they are what
    runs write (a benchmark phase rewrites its tracked summary), not what runs run."""
    where = path if os.path.isdir(path) else os.path.dirname(os.path.abspath(path))
    try:
        commit = subprocess.run(["git", "-C", where, "rev-parse", "HEAD"], capture_output=True, text=True,
                                check=True, timeout=30).stdout.strip() or None
        dirty = bool(subprocess.run(["git", "-C", where, "status", "--porcelain", "--untracked-files=no", "--",
                                     ":(top)", ":(top,exclude)docs/results"],
                                    capture_output=True, text=True, check=True, timeout=30).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit, "dirty": dirty}


def machine_speed(batch: int = 512, steps: int = 100, reps: int = 5) -> dict:
    """``shared/tools/machine_speed.py``'s calibration: bare MJX inverted_pendulum scan steps/s.

    AutoReset(Episode(Vmap(env))) with uniform random actions, jitted, best of ``reps`` calls
    after a warm-up; returns ``{"mjx_inverted_pendulum_steps_per_s", "speed_factor" (÷ 68,000),
    "batch", "steps", "seconds"}`` (seconds: the whole measurement, compile included).
    """
    t_start = time.perf_counter()
    try:  # pgjax's quiet import of mujoco.mjx (no "Failed to import warp" noise) where available
        import pgjax.envs  # noqa: F401  (deferred: only where pgjax is installed)
    except ImportError:
        pass
    import jax  # deferred: this module is loaded by venvs and scripts that need no jax at import
    from brax import envs  # deferred: Brax/MJX is heavy and only the speed measurement needs it
    from brax.envs.wrappers.training import AutoResetWrapper, EpisodeWrapper, VmapWrapper  # deferred with brax

    with warnings.catch_warnings():  # Brax's "not actively being maintained" notice
        warnings.simplefilter("ignore", UserWarning)
        bare = envs.get_environment("inverted_pendulum", backend="mjx")
    env = AutoResetWrapper(EpisodeWrapper(VmapWrapper(bare), 1000, 1))

    def run(key):
        s = env.reset(jax.random.split(key, batch))

        def body(s, k):
            s = env.step(s, jax.random.uniform(k, (batch, env.action_size), minval=-1, maxval=1))
            return s, s.reward.sum()

        s, r = jax.lax.scan(body, s, jax.random.split(key, steps))
        return r.sum() + s.obs.sum()

    f = jax.jit(run)
    f(jax.random.PRNGKey(0)).block_until_ready()
    best = float("inf")
    for i in range(reps):
        t = time.perf_counter()
        f(jax.random.PRNGKey(i + 1)).block_until_ready()
        best = min(best, time.perf_counter() - t)
    sps = batch * steps / best
    return {"mjx_inverted_pendulum_steps_per_s": sps, "speed_factor": sps / REFERENCE_STEPS_PER_S,
            "batch": batch, "steps": steps, "seconds": time.perf_counter() - t_start}


def hardware_record(measure_speed: bool = True) -> dict:
    """Cores, affinity, load average, CPU model, devices, XLA_FLAGS, package versions, machine speed.

    ``measure_speed=False`` (fast modes) leaves ``machine_speed`` None: it compiles an MJX program
    (tens of seconds on a cold cache). Call after any ``XLA_FLAGS`` set-up: it starts JAX's backend.
    """
    import jax  # deferred: this module is loaded by venvs and scripts that need no jax at import
    return {"cpu_model": cpu_model(), "cpu_count": os.cpu_count(),
            "affinity": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
            "loadavg": loadavg(), "jax_devices": [str(d) for d in jax.devices()],
            "XLA_FLAGS": os.environ.get("XLA_FLAGS", ""), "versions": package_versions(),
            "machine_speed": machine_speed() if measure_speed else None}


def hardware_line(hw: dict) -> str:
    """One printable line of a ``hardware_record``."""
    speed = hw.get("machine_speed")
    speed_s = (f"machine speed {speed['speed_factor']:.3f} (bare MJX inverted_pendulum B={speed['batch']}: "
               f"{speed['mjx_inverted_pendulum_steps_per_s']:,.0f} steps/s)" if speed
               else "machine speed not measured")
    v = hw.get("versions", {})
    vers = " ".join(f"{k}={v[k]}" for k in ("jax", "jaxlib", "brax", "mujoco-mjx") if v.get(k))
    flags = f", XLA_FLAGS={hw['XLA_FLAGS']!r}" if hw.get("XLA_FLAGS") else ""
    return (f"hardware: {hw['cpu_model']}, {hw['cpu_count']} CPUs (affinity {hw['affinity']}), "
            f"{hw['jax_devices']}, load average {hw['loadavg']}; {speed_s}; {vers}{flags}")
