"""Reproducer for the XLA:CPU deadlock of a seed-vmapped MJX training run (jaxlib 0.10.2).

Compiles ``jax.jit(jax.vmap(train))`` for ``--seeds`` seeds × ``--num-envs`` inverted_pendulum
(MJX) envs — what ``pgjax.train.sweep_seeds`` runs — and calls it ``--runs`` times. A watchdog
(``faulthandler.dump_traceback_later``) prints the Python stacks and exits with status 1 if one
call takes longer than ``--timeout`` seconds; a hang shows as a process at 0 % CPU. By default
``pgjax.xla_cpu.SWEEP_HANG_FLAG`` is set first; ``--no-workaround`` leaves XLA_FLAGS alone.

    .venv/bin/python benchmarks/sweep_hang_repro.py --no-workaround   # hung 3 of 3 times here
    .venv/bin/python benchmarks/sweep_hang_repro.py                   # 0 of 3 (11 calls)
"""
from __future__ import annotations

import argparse
import faulthandler
import time


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=16)
    p.add_argument("--num-envs", type=int, default=256)
    p.add_argument("--iterations", type=int, default=10)
    p.add_argument("--runs", type=int, default=4)
    p.add_argument("--timeout", type=float, default=150.0, help="seconds per call before it counts as hung")
    p.add_argument("--no-workaround", action="store_true", help="do not set SWEEP_HANG_FLAG")
    a = p.parse_args(argv)
    from pgjax.xla_cpu import enable_sweep_hang_workaround
    if not a.no_workaround:
        enable_sweep_hang_workaround()
    import common
    import jax
    import jax.numpy as jnp
    import numpy as np
    from seed_sweep import build

    from pgjax.train import make_train, seed_keys

    print(common.hardware_line(common.hardware_record(measure_speed=False)), flush=True)
    train = make_train(build("inverted_pendulum", "mjx", a.num_envs, 32, a.iterations, 4, 1000))
    keys = seed_keys(0, a.seeds)
    t = time.perf_counter()
    program = jax.jit(jax.vmap(train)).lower(keys).compile()
    print(f"{a.seeds} seeds × {a.num_envs} envs: compiled in {time.perf_counter() - t:.1f} s", flush=True)
    keys = jax.block_until_ready(jnp.asarray(np.asarray(keys)))
    for r in range(a.runs):
        faulthandler.dump_traceback_later(a.timeout, exit=True)
        t = time.perf_counter()
        out = jax.block_until_ready(program(keys))
        faulthandler.cancel_dump_traceback_later()
        print(f"call {r + 1}/{a.runs}: {time.perf_counter() - t:.1f} s, final eval return "
              f"{float(out[1]['eval_return'][:, -1].mean()):.1f}", flush=True)
    print("no hang")


if __name__ == "__main__":
    main()
