"""Cost of progress reporting: the CLI's chunked loop (one jitted chunk per eval, host sync and a
progress-bar update in between) vs the same run as one ``make_train`` program. Same config, seeds
vmapped; compile excluded from both; measured side by side in one process.

    python benchmarks/progress_overhead.py [--env inverted_pendulum] [--seeds 4] [--chunks 10]
"""
from __future__ import annotations

import argparse
import time

import common
import jax
import numpy as np
from tqdm import tqdm

from pgjax.registry.presets import make_config  # noqa: E402
from pgjax.agents.train import make_parts, make_train, seed_keys
from pgjax.runner.xla_cpu import enable_sweep_hang_workaround


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="inverted_pendulum")
    p.add_argument("--estimator", default="gae")
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--chunks", type=int, default=10)
    p.add_argument("--eval-every", type=int, default=10)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--bar", action="store_true", help="draw the tqdm bar (default: updated but not drawn)")
    a = p.parse_args(argv)
    if a.seeds > 1:  # as `pgjax train --seeds N` does, before JAX's first computation
        enable_sweep_hang_workaround()
    cfg = make_config(a.env, a.estimator, num_iterations=a.chunks * a.eval_every,
                      eval_every=a.eval_every, eval_envs=8)
    print(common.hardware_line(common.hardware_record()), flush=True)
    keys = seed_keys(0, a.seeds)
    hp = cfg.hparams
    # Both compiled ahead of time, exactly as the CLI does for the chunk (donated runner state).
    print("compiling both programs ...", flush=True)
    whole = jax.jit(jax.vmap(make_train(cfg), in_axes=(0, None))).lower(keys, hp).compile()
    init, chunk = make_parts(cfg)
    v_init = jax.jit(jax.vmap(init, in_axes=(0, None)))
    v_chunk = jax.jit(jax.vmap(chunk, in_axes=(0, None)), donate_argnums=0)
    chunk_c = v_chunk.lower(v_init(keys, hp), hp).compile()
    steps_per_chunk = cfg.num_envs * cfg.num_steps * cfg.eval_every * a.seeds

    def run_whole():
        t = time.perf_counter()
        jax.block_until_ready(whole(keys, hp))
        return time.perf_counter() - t

    def run_chunked():
        """The CLI's loop: a chunk, host sync of its metrics, a tqdm update with mean eval return and steps/s."""
        t = time.perf_counter()
        r = v_init(keys, hp)
        with tqdm(total=a.chunks * steps_per_chunk, unit="step", unit_scale=True, leave=False,
                  disable=not a.bar) as bar:
            for c in range(a.chunks):
                r, m = chunk_c(r, hp)
                m = jax.device_get(m)
                bar.update(steps_per_chunk)
                bar.set_postfix(eval=f"{float(np.mean(m['eval_return'])):.1f}",
                                sps=f"{(c + 1) * steps_per_chunk / (time.perf_counter() - t):,.0f}")
        jax.block_until_ready(r)
        return time.perf_counter() - t

    tw, tc = [], []
    for i in range(a.reps):  # interleaved
        tw.append(run_whole())
        tc.append(run_chunked())
        print(f"rep {i}: one program {tw[-1]:.2f} s, chunked {tc[-1]:.2f} s", flush=True)
    bw, bc = min(tw), min(tc)
    print(f"\n| program | wall (best of {a.reps}) | ratio |\n|---|---|---|")
    print(f"| one make_train scan | {bw:.2f} s | 1.000 |")
    print(f"| CLI chunks ({a.chunks} syncs) | {bc:.2f} s | {bc / bw:.3f} |")
    print(f"progress overhead: {100 * (bc / bw - 1):+.1f}%")


if __name__ == "__main__":
    main()
