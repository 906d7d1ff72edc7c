"""What every benchmark and experiment script shares: the hardware record, tables, figures, the cache.

Import it as a sibling (``python benchmarks/x.py`` puts benchmarks/ first on sys.path): ``import
common``. The experiments get the same functions through ``experiments/common.py``. Only the
standard library is imported at the top, so ``brax_ppo_worker.py`` (Brax's own venv, no pgjax)
can use it too; jax, Brax and matplotlib are imported inside the functions that need them.

The hardware record holds the machine calibration of ``shared/tools/machine_speed.py``: the
steps/s of a bare jitted ``lax.scan`` of Brax's inverted_pendulum (MJX) at B = 512 envs with
random actions, and that divided by 68,000 (the speed of the machine where the project's
wall-time targets were set); a wall time W measured here is W·factor on that machine.
"""
from __future__ import annotations

import os
import platform
import time
import warnings

REFERENCE_STEPS_PER_S = 68_000.0   # machine_speed.py's reference machine
PACKAGES = ("jax", "jaxlib", "brax", "mujoco", "mujoco-mjx", "optax", "chex", "numpy")


# --- hardware record -----------------------------------------------------------------------------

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


def package_versions() -> dict:
    """``pgjax.runner.io.package_versions()`` where pgjax is installed; else the versions of ``PACKAGES``."""
    try:
        from pgjax.runner.io import package_versions as pgjax_versions
        return pgjax_versions()
    except ImportError:  # a venv without pgjax (the Brax-PPO and Jumanji workers)
        from importlib import metadata

        def version(name):
            try:
                return metadata.version(name)
            except metadata.PackageNotFoundError:
                return None
        return {"python": platform.python_version(), **{n: version(n) for n in PACKAGES}}


def machine_speed(batch: int = 512, steps: int = 100, reps: int = 5) -> dict:
    """``shared/tools/machine_speed.py``'s calibration: bare MJX inverted_pendulum scan steps/s.

    AutoReset(Episode(Vmap(env))) with uniform random actions, jitted, best of ``reps`` calls
    after a warm-up; returns ``{"mjx_inverted_pendulum_steps_per_s", "speed_factor" (÷ 68,000),
    "batch", "steps", "seconds"}`` (seconds: the whole measurement, compile included).
    """
    t_start = time.perf_counter()
    try:  # pgjax's quiet import of mujoco.mjx (no "Failed to import warp" noise) where available
        import pgjax.envs  # noqa: F401
    except ImportError:
        pass
    import jax
    from brax import envs
    from brax.envs.wrappers.training import (
        AutoResetWrapper,
        EpisodeWrapper,
        VmapWrapper,
    )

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
    import jax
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


# --- tables, figures, compilation cache -----------------------------------------------------------

def print_table(title: str, header, rows, align: str = ">") -> None:
    """An aligned plain-text table under ``title`` (``align``: ">" right, "<" left)."""
    print(f"\n{title}")
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(header)]
    print("  " + "  ".join(f"{h!s:{align}{w}}" for h, w in zip(header, widths)))
    for r in rows:
        print("  " + "  ".join(f"{c!s:{align}{w}}" for c, w in zip(r, widths)))


def markdown_table(header, rows) -> str:
    """A markdown table of already formatted cells (header row, separator, one line per row)."""
    lines = ["| " + " | ".join(map(str, header)) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(map(str, r)) + " |" for r in rows]
    return "\n".join(lines)


def pyplot():
    """``matplotlib.pyplot`` on the non-interactive Agg backend (scripts only save figures)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def use_compilation_cache(path):
    """Point JAX's persistent compilation cache at ``path`` (falsy: leave it off, so compile figures
    are cold — unlike the CLI, whose default is the user cache); returns the abs path or None.
    ``pgjax.runner.programs.use_compilation_cache`` sets it (compiles that took ≥ 1 s are stored)."""
    if not path:
        return None
    from pgjax.runner.programs import use_compilation_cache as use
    return use(os.path.abspath(path))


def setting_value(text: str):
    """A ``NAME=VALUE`` override's value from the command line: true/false, ``64,64`` (a tuple of
    ints), an int, a float, else the string itself."""
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    if "," in text:
        return tuple(int(v) for v in text.split(","))
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text
