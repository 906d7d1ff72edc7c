"""Reproducer for the XLA:CPU deadlock of a seed-vmapped MJX training run (jaxlib 0.10.2).

Compiles ``jax.jit(jax.vmap(train))`` for ``--seeds`` seeds × ``--num-envs`` inverted_pendulum
(MJX) envs — what ``pgjax.runner.sweep.sweep_seeds`` runs — and calls it ``--runs`` times. A watchdog
(``faulthandler.dump_traceback_later``) prints the Python stacks and exits with status 1 if one
call takes longer than ``--timeout`` seconds; a hang shows as a process at 0 % CPU. By default
``pgjax.runner.xla_cpu.SWEEP_HANG_FLAG`` is set first; ``--no-workaround`` leaves XLA_FLAGS alone.

    .venv/bin/python benchmarks/sweep_hang_repro.py --no-workaround   # hung 3 of 3 times here
    .venv/bin/python benchmarks/sweep_hang_repro.py                   # 0 of 3 (11 calls)

``--devices 2`` simulates two CPU devices (``--xla_force_host_platform_device_count``) and splits
the seed axis over them, ``--split jit`` with a ``NamedSharding`` of the inputs (what ``pgjax
sweep`` does) or ``--split shard_map`` (each device runs the vmapped program on its half).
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
    p.add_argument("--devices", type=int, default=1, help="simulated CPU devices to split the seeds over")
    p.add_argument("--split", choices=("jit", "shard_map"), default="jit")
    a = p.parse_args(argv)
    import os
    if a.devices > 1:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                                   + f" --xla_force_host_platform_device_count={a.devices}").strip()
    from pgjax.runner.xla_cpu import enable_sweep_hang_workaround
    if not a.no_workaround:
        enable_sweep_hang_workaround()
    import common
    import jax
    import jax.numpy as jnp
    import numpy as np
    from seed_sweep import build

    from pgjax.agents.train import make_train, seed_keys

    print(common.hardware_line(common.hardware_record(measure_speed=False)), flush=True)
    train = make_train(build("inverted_pendulum", "mjx", a.num_envs, 32, a.iterations, 4, 1000))
    keys = seed_keys(0, a.seeds)
    t = time.perf_counter()
    if a.devices > 1:
        from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
        mesh = Mesh(np.asarray(jax.devices()[:a.devices]), ("seeds",))
        keys = jax.device_put(jnp.asarray(np.asarray(keys)), NamedSharding(mesh, P("seeds")))
        if a.split == "shard_map":
            f = jax.shard_map(jax.vmap(train), mesh=mesh, in_specs=P("seeds"), out_specs=P("seeds"),
                              check_vma=False)   # MJX's lax.cond branches differ in varying axes
        else:
            f = jax.vmap(train)
        program = jax.jit(f).lower(keys).compile()
    else:
        program = jax.jit(jax.vmap(train)).lower(keys).compile()
        keys = jax.block_until_ready(jnp.asarray(np.asarray(keys)))
    print(f"{a.seeds} seeds × {a.num_envs} envs on {a.devices} device(s) ({a.split}), XLA_FLAGS="
          f"{os.environ.get('XLA_FLAGS', '')!r}: compiled in {time.perf_counter() - t:.1f} s", flush=True)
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
