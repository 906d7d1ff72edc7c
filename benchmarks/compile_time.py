"""Where a run's compile time goes: trace+lower and XLA compile per stage (init, training chunk,
evaluation) of a preset, per backend, and how it grows with epochs, minibatches and eval envs.

Each configuration is compiled in a fresh subprocess with the persistent cache off (cold), then
again with a fresh cache directory twice (the second = warm: every program loaded from disk).

    .venv/bin/python benchmarks/compile_time.py                       # the demo's preset, mjx vs spring
    .venv/bin/python benchmarks/compile_time.py --env hopper --method ppo --backends spring
    .venv/bin/python benchmarks/compile_time.py --grow                # epochs / minibatches / eval envs
    .venv/bin/python benchmarks/compile_time.py --cli                 # whole `pgjax train` processes

``--cli`` times whole ``pgjax train`` processes of the preset (``--steps`` shortens them; process wall and the run's own
``compile_s``): cold (fresh cache), warm with the program cache (``pgjax.runner.programs``: no tracing),
and warm with XLA's cache alone (``PGJAX_PROGRAM_CACHE=0``: traced again, compiled from disk).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time

import common
from results import provenance

CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import jax, jax.numpy as jnp
cache = sys.argv[2]
if cache:
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
from pgjax.registry import presets
from pgjax.agents.train import make_stages
kw = json.loads(sys.argv[1])
env, method = kw.pop("env"), kw.pop("method")
t_import = time.perf_counter() - t0
t = time.perf_counter()
cfg = presets.make_config(env, method, **kw)
init, chunk, ev = make_stages(cfg)
t_build = time.perf_counter() - t
out = {"import_s": t_import, "build_s": t_build}
key, hp = jax.random.PRNGKey(0), cfg.hparams
for name, fn, args in (("init", init, (key, hp)),):
    t = time.perf_counter(); low = jax.jit(fn).lower(*args); t1 = time.perf_counter()
    exe = low.compile(); t2 = time.perf_counter()
    out[name] = {"trace_lower_s": t1 - t, "compile_s": t2 - t1}
runner = exe(key, hp)
for name, fn, args in (("train_chunk", chunk, (runner, hp)), ("eval", ev, (runner,))):
    t = time.perf_counter(); low = jax.jit(fn).lower(*args); t1 = time.perf_counter()
    exe = low.compile(); t2 = time.perf_counter()
    out[name] = {"trace_lower_s": t1 - t, "compile_s": t2 - t1,
                 "hlo_kb": len(low.as_text()) / 1024}
out["total_s"] = time.perf_counter() - t0
print(json.dumps(out))
"""


def measure(settings, cache):
    r = subprocess.run([sys.executable, "-c", CHILD, json.dumps(settings), cache or ""],
                       capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(r.stderr[-2000:])
    return json.loads(r.stdout.strip().splitlines()[-1])


def cli_run(env, method, backend, cache, programs_on=True, steps=None, seeds=1):
    """One ``pgjax train`` process (the preset, ``steps`` env steps, ``seeds`` vmapped seeds):
    ``{"process_s", "compile_s", "initial_eval_s", "run_s"}`` (the run's own ``compile_s`` is its set-up:
    compile, init and the step-0 evaluation, which ``initial_eval_s`` times)."""
    import os
    over = ["--env", env, "--method", method, "--seeds", str(seeds), "--quiet", "--cache", cache]
    if steps:
        over += ["--steps", str(steps)]
    if backend:
        over += ["--backend", backend]
    with tempfile.TemporaryDirectory() as out:
        env_vars = dict(os.environ, PGJAX_PROGRAM_CACHE="1" if programs_on else "0")
        t = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "pgjax", "train", *over, "--out", out + "/r"],
                           capture_output=True, text=True, env=env_vars)
        wall = time.perf_counter() - t
        if r.returncode:
            raise SystemExit(r.stderr[-2000:])
        with open(os.path.join(out, "r", "summary.json")) as f:
            s = json.load(f)
    return {"process_s": wall, "compile_s": s["compile_s"], "initial_eval_s": s["initial_eval_s"], "run_s": s["run_s"]}


def cli_main(a, hw):
    """Cold / warm (programs) / warm (XLA only) ``pgjax train`` processes, one table."""
    rows, results = [], {}
    for b in a.backends.split(","):
        with tempfile.TemporaryDirectory() as d1, tempfile.TemporaryDirectory() as d2:
            cases = [("cold", d1, True), ("warm, program cache", d1, True),
                     ("warm, XLA cache only", d2, False)]
            run = lambda d, on: cli_run(a.env, a.method, b, d, programs_on=on, steps=a.steps, seeds=a.seeds)
            run(d2, False)                                                      # warms d2 without programs
            for label, d, on in cases:
                m = run(d, on)
                results[f"{b} {label}"] = m
                rows.append([f"{b} {label}", f"{m['compile_s'] - m['initial_eval_s']:.1f}",
                             f"{m['initial_eval_s']:.1f}", f"{m['run_s']:.1f}", f"{m['process_s']:.1f}"])
    common.print_table(f"{a.env}/{a.method} × {a.seeds} seeds: `pgjax train` processes (s)",
                       ["case", "compile + init", "step-0 eval", "train + eval", "process"], rows)
    return results


def row(label, m):
    stages = ("init", "train_chunk", "eval")
    tl = sum(m[s]["trace_lower_s"] for s in stages)
    cp = sum(m[s]["compile_s"] for s in stages)
    return [label] + [f"{m[s]['trace_lower_s']:.1f} + {m[s]['compile_s']:.1f}" for s in stages] + [
        f"{tl:.1f}", f"{cp:.1f}", f"{m['import_s']:.1f}", f"{m['total_s']:.1f}"]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="inverted_pendulum")
    p.add_argument("--method", default="gae")
    p.add_argument("--backends", default="mjx,spring")
    p.add_argument("--grow", action="store_true", help="also vary epochs, minibatches and eval envs")
    p.add_argument("--cli", action="store_true", help="time whole `pgjax train` processes instead")
    p.add_argument("--steps", type=int, default=None, help="--cli: env steps per run (default: the preset's)")
    p.add_argument("--seeds", type=int, default=1, help="--cli: vmapped seeds (the demo: 8)")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    hw = common.hardware_record()
    print(common.hardware_line(hw), file=sys.stderr)
    if a.cli:
        results = cli_main(a, hw)
        if a.json:
            with open(a.json, "w") as f:
                json.dump({**provenance(__file__, argv), "results": results, "hardware": hw}, f, indent=1)
        return
    cases = [(f"{b} cold", dict(backend=b), None) for b in a.backends.split(",")]
    if a.grow:
        b = a.backends.split(",")[0]
        cases += [(f"{b} epochs 8", dict(backend=b, num_epochs=8), None),
                  (f"{b} minibatches 16", dict(backend=b, num_minibatches=16, num_envs=64), None),
                  (f"{b} envs 256", dict(backend=b, num_envs=256), None),
                  (f"{b} eval envs 64", dict(backend=b, eval_envs=64), None),
                  (f"{b} eval_every 100", dict(backend=b, eval_every=100, num_iterations=200), None)]
    rows, results = [], {}
    for label, over, _ in cases:
        m = measure(dict(env=a.env, method=a.method, **over), None)
        rows.append(row(label, m))
        results[label] = m
        if label.endswith("cold"):
            with tempfile.TemporaryDirectory() as d:
                measure(dict(env=a.env, method=a.method, **over), d)
                w = measure(dict(env=a.env, method=a.method, **over), d)
            lab = label.replace("cold", "warm")
            rows.append(row(lab, w))
            results[lab] = w
    common.print_table(f"{a.env}/{a.method} compile (trace+lower + XLA compile, s)",
                       ["case", "init", "train chunk", "eval", "trace+lower", "compile", "import", "process"], rows)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({**provenance(__file__, argv), "results": results, "hardware": hw}, f, indent=1)


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    print(f"{time.perf_counter() - t0:.0f} s", file=sys.stderr)
