"""What every benchmark and experiment script shares: the hardware record, tables, figures, the cache.

Import it as a sibling (``python benchmarks/x.py`` puts benchmarks/ first on sys.path): ``import
common``. The experiments get the same functions through ``experiments/common.py``. Only the
standard library is imported at the top, so ``brax_ppo_worker.py`` (Brax's own venv, no pgjax)
can use it too; jax, Brax and matplotlib are imported inside the functions that need them.

The hardware record (CPU, load, devices, versions, the machine speed of
``shared/tools/machine_speed.py``) is ``pgjax.runner.machine``'s, which imports no pgjax, so a venv
without pgjax loads that one file by path and records its machine the same way.
"""
from __future__ import annotations

import functools
import glob
import importlib.util
import json
import os
import sys
import time
import zlib

# pgjax/runner/machine.py by path, not ``import pgjax``: importing the package would start jax
# before a script sets XLA_FLAGS, and the Brax-PPO worker's venv has no pgjax at all
_spec = importlib.util.spec_from_file_location(
    "pgjax_machine", os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                  "pgjax", "runner", "machine.py"))
machine = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(machine)

REFERENCE_STEPS_PER_S = machine.REFERENCE_STEPS_PER_S
cpu_model, loadavg, package_versions = machine.cpu_model, machine.loadavg, machine.package_versions
machine_speed, hardware_record, hardware_line = machine.machine_speed, machine.hardware_record, machine.hardware_line


def start_record() -> dict:
    """``{"hardware", "load_before"}`` for a run's JSON, taken before its work starts, so that the
    load it records is the load the run started under (speed not measured: that would load it)."""
    hw = hardware_record(measure_speed=False)
    return {"hardware": hw, "load_before": hw["loadavg"]}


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


def emit_json(result, path=None) -> None:
    """A worker's result: JSON written to ``path`` (its folder created) or, with no path, printed."""
    text = json.dumps(result, indent=1)
    if path:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        with open(path, "w") as f:
            f.write(text)
    else:
        print(text)


_signals = None   # ``run_resumable``'s recorder of SIGINT/SIGTERM, for ``check_interrupted``


def check_interrupted() -> None:
    """Raise a SIGINT/SIGTERM that arrived under ``run_resumable`` and whose raise was lost: one that
    lands during an in-process XLA compile can be raised inside a callback that swallows it (three
    Ctrl-Cs during an ant compile went unheeded and the script went on: seen)."""
    if _signals is not None:
        _signals.check()


def run_resumable(main, name: str) -> None:
    """Exit with ``main()``'s status for a resumable benchmark, with its wall time on stderr. SIGINT or
    SIGTERM exits 130 or 143 in one line (finished runs' files are complete, written atomically; the
    current run is lost): the signal raises ``pgjax.runner.runs.Interrupted`` and is also recorded,
    and ``check_interrupted`` (after each chunk of an in-process pgjax run and after the run) raises
    one whose raise was lost. It leaves by ``os._exit`` after a signal, as the ``pgjax`` command
    does (a Ctrl-C during an XLA compile had the interpreter's teardown crash)."""
    global _signals
    from pgjax.runner.runs import Interrupted, Signals
    t0 = time.perf_counter()
    try:
        with Signals(lambda m: print(m, file=sys.stderr)) as _signals:
            rc = main()
            _signals.check()
    except (Interrupted, KeyboardInterrupt) as e:
        how = e if isinstance(e, Interrupted) else "SIGINT"
        print(f"{name} benchmark: interrupted by {how}; rerun to continue (finished runs are skipped)",
              file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(getattr(e, "code", 130))
    finally:
        _signals = None
    print(f"{name} benchmark: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    sys.exit(rc)


def pgjax_run(cfg, keys, on_chunk=None) -> dict:
    """One pgjax run (``keys [1]``, ``cfg.hparams``) through the one driver
    (``pgjax.runner.sweep.run_sweep``), as the peer benchmarks record it: its settings, ``finite``,
    eval curve (env steps, wall, return; None where non-finite), per-iteration ``train_return``,
    compile (the driver's figure and ``CompileClock``'s, cold: JAX's in-memory caches cleared first),
    per-chunk train and eval seconds, the evals' total and the wall without them, train env steps/s
    and the machine record at its start. ``on_chunk(c, row)`` as ``run_sweep``'s; a recorded signal
    is raised after each chunk and after the run (``check_interrupted``)."""
    import math
    import statistics

    import jax
    from pgjax.runner import sweep

    def chunk(c, row):
        check_interrupted()
        if on_chunk is not None:
            on_chunk(c, row)

    start = start_record()   # before training: its load is the load at start
    clock = _compile_clock().start()
    hp = jax.tree.map(lambda x: jax.numpy.asarray([x], jax.numpy.float32), cfg.hparams)
    res = sweep.run_sweep(cfg, keys, hp, on_chunk=chunk)
    check_interrupted()
    ev = [None if not math.isfinite(x) else float(x) for x in res["eval_return"][:, 0]]
    per_chunk = cfg.num_envs * cfg.num_steps * cfg.eval_every
    # the evals' run time as every side counts it: evals (the step-0 one too) × one compiled eval
    eval_total = float(sum(res["eval_s"]) + statistics.median(res["eval_s"])) if len(res["eval_s"]) else 0.0
    return {"settings": cfg.recipe["settings"], "finite": bool(res["finite"][0]), "compile": clock.record(),
            "eval_total_s": eval_total, "wall_without_eval_s": float(res["wall_s"][-1]) - eval_total,
            "train_return": [float(x) for x in res["iter"]["train_return"][:, 0]],
            "curve": [{"env_steps": int(s), "wall_s": float(w), "eval_return": e}
                      for s, w, e in zip(res["env_steps"], res["wall_s"], ev)],
            "compile_s": res["compile_s"], "train_s": res["train_s"].tolist(), "eval_s": res["eval_s"].tolist(),
            "train_steps_per_s": per_chunk / statistics.median(res["train_s"]) if len(res["train_s"]) else None,
            **start}


@functools.lru_cache(maxsize=None)
def _compile_clock():
    """This process's one ``CompileClock`` (its listener stays registered for the process)."""
    return CompileClock()


def load_runs(out: str) -> dict:
    """``{env: {side: [result, ...]}}`` from a resumable benchmark's ``OUT/*-seed*.json`` files."""
    runs = {}
    for path in sorted(glob.glob(os.path.join(out, "*-seed*.json"))):
        with open(path) as f:
            r = json.load(f)
        runs.setdefault(r["env"], {}).setdefault(r["side"], []).append(r)
    return runs


def stats_seed(*names: str) -> int:
    """The bootstrap seed of one row of a summary (an env and a side, say), from its names alone: a
    row's interval must not move when another row's files are added or set aside."""
    return zlib.crc32("/".join(names).encode())


def write_json_atomic(path: str, obj) -> None:
    """``obj`` as JSON at ``path`` (its folder created), through a temporary file and a rename, so a
    killed benchmark leaves each result complete or absent."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1)
    os.replace(tmp, path)


# --- the bare physics scan ---------------------------------------------------------------------------

def bare_scan_timing(env, batch: int, steps: int, reps: int):
    """``(env steps/s, [seconds per call], first call's seconds)`` of one jitted ``lax.scan`` of
    ``jax.vmap(env.step)`` over ``batch`` envs of any env speaking Brax's protocol, random actions
    in [-1, 1], ``steps`` steps; the best of ``reps`` calls after the first (which compiles). The
    output depends on the final physics state and is blocked on, so XLA cannot drop the physics."""
    import jax
    import jax.numpy as jnp

    def run(key):
        s = jax.vmap(env.reset)(jax.random.split(key, batch))

        def body(s, k):
            a = jax.random.uniform(k, (batch, env.action_size), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, a)
            return s, jnp.sum(s.reward)

        s, r = jax.lax.scan(body, s, jax.random.split(key, steps))
        return jnp.sum(r) + jnp.sum(s.obs)

    f = jax.jit(run)
    t = time.perf_counter()
    jax.block_until_ready(f(jax.random.PRNGKey(0)))
    first = time.perf_counter() - t
    times = []
    for i in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(f(jax.random.PRNGKey(i + 1)))
        times.append(time.perf_counter() - t)
    return batch * steps / min(times), times, first


# --- compile, measured the same way on every side --------------------------------------------------

class CompileClock:
    """Seconds this process spends making XLA programs — tracing to a jaxpr, lowering to MLIR and
    the backend compile — over every program, from ``jax.monitoring``'s time-span events.

    The same listener runs in every venv (pgjax's, Brax's, rejax's: JAX records these events
    whatever library calls ``jit``), so the fair locomotion protocol compares one measure on every
    side. Each kind is the length of the union of its spans, and ``total_s`` that of all spans:
    a ``jit`` traced inside another's trace (which jax 0.9 records as an event of its own) is not
    counted twice. It is cold only without a persistent compilation cache and with JAX's in-memory
    caches cleared (``start`` clears them); ``record`` states the cache.
    """

    EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace_s",
              "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
              "/jax/core/compile/backend_compile_duration": "backend_s"}

    def __init__(self):
        import jax
        self._jax = jax
        self.spans = []   # (kind, start, end)
        jax.monitoring.register_event_time_span_listener(self._on_span)

    def _on_span(self, event, start, end, **_):
        kind = self.EVENTS.get(event)
        if kind is not None:
            self.spans.append((kind, float(start), float(end)))

    def start(self):
        """Clear JAX's in-memory caches and the spans: what follows compiles from cold."""
        self._jax.clear_caches()
        self.spans = []
        return self

    @staticmethod
    def union_s(spans) -> float:
        """Length of the union of ``[(start, end)]`` intervals."""
        total, reach = 0.0, float("-inf")
        for a, b in sorted(spans):
            if b > reach:
                total += b - max(a, reach)
                reach = b
        return total

    def record(self) -> dict:
        """``{trace_s, lower_s, backend_s, total_s, programs, persistent_cache}`` so far."""
        out = {kind: self.union_s([(a, b) for k, a, b in self.spans if k == kind]) for kind in self.EVENTS.values()}
        cache = self._jax.config.jax_compilation_cache_dir
        return {**out, "total_s": self.union_s([(a, b) for _, a, b in self.spans]),
                "programs": sum(k == "backend_s" for k, _, _ in self.spans), "persistent_cache": cache or None}
