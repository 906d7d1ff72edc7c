"""Seeds vmapped in one program vs the same seeds run one after another: wall time and equality.

For a per-seed batch of ``--small`` (16) and ``--large`` (256) envs, on inverted_pendulum (mjx)
with the ``gae`` estimator and the other settings of its preset (``pgjax.registry.presets.make_config``), a
fixed ``--iterations`` and one eval at the end:
  vmapped     ``jax.jit(jax.vmap(train))(keys)`` — the program ``pgjax.runner.sweep.sweep_seeds`` runs;
  sequential  one ``jax.jit(train)``, called once per key, blocking on each result.
Both are compiled ahead of time (``.lower().compile()``), compile reported separately and not
timed; the run is timed ``--repeats`` times, interleaved, best kept. Keys are
``pgjax.agents.train.seed_keys(seed, n)``, so seed i is the same run on both sides, and the vmapped
final params are compared with the sequential ones (max abs difference; they differ only by
float32 rounding of batched vs unbatched kernels). Goal: ≥ 2× at the small batch, ≥ 1× at the
large one. XLA's CPU threading is left at its defaults (the affinity is printed); to try one core,
run under ``taskset -c 0``. Both sides run with ``pgjax.runner.xla_cpu.SWEEP_HANG_FLAG`` (as
``pgjax train --seeds N`` does): without it the vmapped program deadlocked XLA:CPU here.

The speed-up's ceiling is printed too: a bare ``lax.scan`` of MJX's ``env.step`` (random
actions, no learning), timed at B envs and at seeds × B envs (the two sides' batch per step).
If MJX's steps/s at seeds × B is no higher than at B, vmapping seeds cannot speed up the rollout.

    .venv/bin/python benchmarks/seed_sweep.py            # < 5 min on 2 idle cores
    .venv/bin/python benchmarks/seed_sweep.py --fast     # a tiny run that checks it all works
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import time

import common
import jax
import jax.numpy as jnp
import numpy as np
from results import provenance
from rollout import bare_scan, interleaved_best

from pgjax import envs
from pgjax.registry.presets import make_config
from pgjax.agents.train import make_train, seed_keys
from pgjax.runner.xla_cpu import enable_sweep_hang_workaround

HERE = os.path.dirname(os.path.abspath(__file__))

EQUAL_ATOL = 1e-3   # vmapped vs sequential final params: float32 rounding only, no other difference


def build(env_name, backend, num_envs, num_steps, iterations, eval_envs, episode_length):
    return make_config(env_name, "gae", backend=backend, num_envs=num_envs, num_steps=num_steps,
                       num_iterations=iterations, eval_every=iterations,
                       episode_length=episode_length, eval_envs=eval_envs)


def bench_batch(cfg, keys, repeats, group):
    """Compile the programs, time them interleaved, compare their final params."""
    train = make_train(cfg)
    t = time.perf_counter()
    seq = jax.jit(train).lower(keys[0]).compile()
    compile_seq = time.perf_counter() - t
    t = time.perf_counter()
    vm = jax.jit(jax.vmap(train)).lower(keys).compile()
    compile_vm = time.perf_counter() - t
    # sweep_seeds(..., seed_batch=group): `group` seeds vmapped per call, the groups in turn
    gr = jax.jit(jax.vmap(train)).lower(keys[:group]).compile() if group else None

    # Host copies of the keys: iterating over a device array dispatches a slice per seed, and on
    # this 2-core machine an executable waiting on such a not-yet-ready input deadlocked XLA:CPU's
    # worker pool twice (all threads parked, BlockUntilReady inside CpuPjRtRawLoadedExecutable::Execute).
    host_keys = [np.asarray(k) for k in np.asarray(keys)]
    keys = jax.block_until_ready(jnp.asarray(np.asarray(keys)))

    def run_seq():
        return [jax.block_until_ready(seq(k)) for k in host_keys]

    def run_vm():
        return jax.block_until_ready(vm(keys))

    group_keys = ([jax.block_until_ready(keys[i:i + group]) for i in range(0, len(keys), group)]
                  if group else [])

    def run_grouped():
        return [jax.block_until_ready(gr(k)) for k in group_keys]

    best_seq = best_vm = best_gr = float("inf")
    for _ in range(repeats):
        if gr is not None:
            t = time.perf_counter()
            run_grouped()
            best_gr = min(best_gr, time.perf_counter() - t)
        t = time.perf_counter()
        out_seq = run_seq()
        best_seq = min(best_seq, time.perf_counter() - t)
        t = time.perf_counter()
        out_vm = run_vm()
        best_vm = min(best_vm, time.perf_counter() - t)
    params_seq = jax.tree.map(lambda *xs: jnp.stack(xs), *[o[0] for o in out_seq])
    diffs = jax.tree.map(lambda x, y: float(jnp.max(jnp.abs(x - y))), params_seq, out_vm[0])
    scale = max(float(jnp.max(jnp.abs(x))) for x in jax.tree.leaves(params_seq))
    eval_seq = jnp.stack([o[1]["eval_return"][-1].mean() for o in out_seq])
    eval_vm = out_vm[1]["eval_return"][:, -1].mean(-1)
    n = len(keys)
    train_steps = n * cfg.num_envs * cfg.num_steps * cfg.num_iterations
    eval_steps = n * cfg.eval_envs * cfg.eval_steps * (cfg.num_iterations // cfg.eval_every)
    return {"num_envs": cfg.num_envs, "seeds": n, "iterations": cfg.num_iterations,
            "num_steps": cfg.num_steps, "eval_envs": cfg.eval_envs, "eval_steps": cfg.eval_steps,
            "compile_seq_s": compile_seq, "compile_vmap_s": compile_vm,
            "seq_s": best_seq, "vmap_s": best_vm, "speedup": best_seq / best_vm,
            "seed_batch": group, "grouped_s": best_gr if gr is not None else None,
            "grouped_speedup": best_seq / best_gr if gr is not None else None,
            "train_env_steps": train_steps, "eval_env_steps": eval_steps,
            "seq_train_steps_per_s": train_steps / best_seq, "vmap_train_steps_per_s": train_steps / best_vm,
            "max_abs_param_diff": max(jax.tree.leaves(diffs)), "max_abs_param": scale,
            "max_abs_eval_diff": float(jnp.max(jnp.abs(eval_seq - eval_vm))),
            "eval_return_mean": float(eval_vm.mean())}


def env_step_scaling(env_name, backend, batches, steps_per_batch, reps=3):
    """Bare MJX rollout throughput (env steps/s) at each batch size, best of ``reps``, interleaved."""
    env = envs.make(env_name, backend=backend)
    num_steps = {b: max(8, steps_per_batch // b) for b in batches}
    calls = []
    for b in batches:
        state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), b))
        fn = jax.jit(functools.partial(bare_scan, env, num_steps=num_steps[b], action_size=env.action_size))
        calls.append((fn, (state, jax.random.PRNGKey(1))))
    best = interleaved_best(calls, reps)
    return {b: num_steps[b] * b / t for b, t in zip(batches, best)}


def main(argv=None):
    enable_sweep_hang_workaround()  # before JAX's first computation
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="inverted_pendulum")
    p.add_argument("--backend", default="mjx")
    p.add_argument("--seeds", type=int, default=16)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--small", type=int, default=16, help="per-seed envs, small batch")
    p.add_argument("--large", type=int, default=256, help="per-seed envs, large batch")
    p.add_argument("--num-steps", type=int, default=32, help="rollout length per iteration")
    p.add_argument("--iterations", type=int, default=10)
    p.add_argument("--eval-envs", type=int, default=4)
    p.add_argument("--episode-length", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=1, help="timed runs of each side (best kept)")
    p.add_argument("--seed-batch", type=int, default=1,
                   help="also time sweep_seeds(..., seed_batch=K): K seeds vmapped per call (0 = skip)")
    p.add_argument("--only", default="small,large", help="which batches to run: small, large or both")
    p.add_argument("--cache", default=None,
                   help="persistent XLA compilation cache dir (default off; --fast: .jax_cache)")
    p.add_argument("--fast", action="store_true",
                   help="4 seeds × 8 envs (small batch only), 2 short iterations, cached compiles")
    p.add_argument("--out", default=os.path.join(HERE, "out"))
    a = p.parse_args(argv)
    batches = [(n, b) for n, b in (("small", a.small), ("large", a.large)) if n in a.only.split(",")]
    if a.fast:
        a.seeds, a.small, a.num_steps, a.iterations = 4, 8, 8, 2
        a.eval_envs, a.episode_length = 2, 50
        batches = [("small", a.small)]
        a.cache = a.cache if a.cache is not None else ".jax_cache"
    common.use_compilation_cache(a.cache)  # compile times are then not cold; timed runs unaffected
    for name in ("seeds", "small", "large", "num_steps", "iterations", "eval_envs", "episode_length",
                 "repeats"):
        if getattr(a, name) <= 0:
            p.error(f"--{name.replace('_', '-')} must be positive")
    if a.seed_batch < 0 or (a.seed_batch and a.seeds % a.seed_batch):
        p.error(f"--seed-batch must be 0 or divide --seeds={a.seeds}")

    hw = common.hardware_record(measure_speed=not a.fast)  # the speed is measured under the flag
    print(common.hardware_line(hw), flush=True)
    if a.cache:
        print(f"compilation cache: {a.cache} (compile figures are not cold)", flush=True)
    sizes = sorted({b for _, b in batches} | {b * a.seeds for _, b in batches})
    print(f"bare {a.env} env.step scan at B = {sizes} envs ...", flush=True)
    scaling = env_step_scaling(a.env, a.backend, sizes, 2_000 if a.fast else 40_000)
    keys = seed_keys(a.seed, a.seeds)
    rows = []
    for label, b in batches:
        cfg = build(a.env, a.backend, b, a.num_steps, a.iterations, a.eval_envs, a.episode_length)
        print(f"[{label}] {a.seeds} seeds × {b} envs × {a.num_steps} steps × {a.iterations} iterations "
              f"({cfg.num_epochs}×{cfg.num_minibatches} minibatch epochs): compiling and timing ...",
              flush=True)
        r = bench_batch(cfg, keys, a.repeats, a.seed_batch)
        r["batch"] = label
        rows.append(r)
        grouped = (f", seed_batch={a.seed_batch} {r['grouped_s']:.2f} s → {r['grouped_speedup']:.2f}×"
                   if a.seed_batch else "")
        print(f"[{label}] sequential {r['seq_s']:.2f} s, vmapped {r['vmap_s']:.2f} s → {r['speedup']:.2f}×"
              f"{grouped} (compile {r['compile_seq_s']:.1f} / {r['compile_vmap_s']:.1f} s)", flush=True)
    load_end = common.loadavg()
    print()
    print(f"{common.hardware_line(hw)}; default XLA threading; load average at end {load_end}")
    print(f"{a.env} ({a.backend}), gae, {a.seeds} seeds, {a.iterations} iterations of {a.num_steps} steps, "
          f"eval {a.eval_envs} envs × {a.episode_length} steps at the end; best of {a.repeats}")
    gcol = f"sweep_seeds(seed_batch={a.seed_batch}) (s)"
    print("| per-seed envs | sequential (s) | vmapped (s) | speed-up | goal | " + gcol +
          " | train steps/s seq → vmap | compile seq / vmap (s) | max abs Δ params | max abs Δ eval |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        goal = 2.0 if r["batch"] == "small" else 1.0
        r["goal"], r["goal_met"] = goal, r["speedup"] >= goal
        r["equal"] = r["max_abs_param_diff"] <= EQUAL_ATOL
        print(f"| {r['num_envs']} | {r['seq_s']:.2f} | {r['vmap_s']:.2f} | {r['speedup']:.2f}× | "
              f"≥ {goal:g}× {'met' if r['goal_met'] else 'NOT met'} | "
              + (f"{r['grouped_s']:.2f} ({r['grouped_speedup']:.2f}×) | " if r["grouped_s"] else "– | ") +
              f"{r['seq_train_steps_per_s']:,.0f} → {r['vmap_train_steps_per_s']:,.0f} | "
              f"{r['compile_seq_s']:.1f} / {r['compile_vmap_s']:.1f} | {r['max_abs_param_diff']:.1e} "
              f"(of max {r['max_abs_param']:.2g}) | {r['max_abs_eval_diff']:.2g} |")
    print(f"Ceiling from the env alone (bare {a.env} step scan, random actions, best of 3):")
    print("| per-seed envs | steps/s at B | steps/s at seeds × B | rollout speed-up ceiling |")
    print("|---|---|---|---|")
    for r in rows:
        b = r["num_envs"]
        r["bare_steps_per_s"], r["bare_steps_per_s_vmapped"] = scaling[b], scaling[b * a.seeds]
        r["rollout_ceiling"] = scaling[b * a.seeds] / scaling[b]
        print(f"| {b} | {scaling[b]:,.0f} | {scaling[b * a.seeds]:,.0f} ({b * a.seeds} envs) | "
              f"{r['rollout_ceiling']:.2f}× |")
    ok = all(r["equal"] for r in rows)
    print(f"vmapped == sequential (max abs Δ params ≤ {EQUAL_ATOL:g}): {'yes' if ok else 'NO'}")
    os.makedirs(a.out, exist_ok=True)
    path = os.path.join(a.out, "seed_sweep_fast.json" if a.fast else "seed_sweep.json")
    with open(path, "w") as f:
        json.dump({**provenance(__file__, argv), "args": vars(a), "hardware": hw, "loadavg_end": load_end, "rows": rows,
                   "bare_env_steps_per_s": {str(k): v for k, v in scaling.items()}}, f, indent=1)
    print(f"saved {path}")
    return rows


if __name__ == "__main__":
    main()
