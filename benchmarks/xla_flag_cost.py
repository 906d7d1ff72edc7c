"""Cost of ``pgjax.runner.xla_cpu.SWEEP_HANG_FLAG`` on single-seed training programs, A/B by process.

XLA reads ``XLA_FLAGS`` once per process, so each side runs in its own subprocess, alternated
(without, with, without, with, ...) to spread the machine's drift over both. Each subprocess
times one ``jax.jit(train)`` (inverted_pendulum MJX, ``gae``, the seed-sweep benchmark's config,
10 iterations × 32 steps + one eval) per per-seed batch, best of 3 over a few seeds.

    .venv/bin/python benchmarks/xla_flag_cost.py [--pairs 2] [--batches 16 256]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import common


def child(batches):
    import jax
    import numpy as np
    from seed_sweep import build

    from pgjax.agents.train import make_train, seed_keys

    keys = [np.asarray(k) for k in np.asarray(seed_keys(0, 8))]
    out = {}
    for b in batches:
        n = max(1, 2048 // (b * 8))        # seeds per rep: ~0.3-0.5 s of work per rep at least
        program = jax.jit(make_train(build("inverted_pendulum", "mjx", b, 32, 10, 4, 1000))).lower(keys[0]).compile()
        jax.block_until_ready(program(keys[0]))
        best = float("inf")
        for _ in range(3):
            t = time.perf_counter()
            for k in keys[:n]:
                jax.block_until_ready(program(k))
            best = min(best, (time.perf_counter() - t) / n)
        out[b] = best
    print("RESULT " + json.dumps(out), flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pairs", type=int, default=2, help="A/B process pairs")
    p.add_argument("--batches", type=int, nargs="+", default=[16, 256], help="per-seed envs")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        return child(a.batches)
    from pgjax.runner.xla_cpu import SWEEP_HANG_FLAG
    base = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split() if f != SWEEP_HANG_FLAG)
    hw = common.hardware_record()  # this process runs without the flag; the timed runs are children
    print(common.hardware_line(hw), flush=True)
    results = {"without": [], "with": []}
    for i in range(a.pairs):
        for side, flags in (("without", base), ("with", (base + " " + SWEEP_HANG_FLAG).strip())):
            print(f"pair {i + 1}/{a.pairs}, {side} the flag ...", flush=True)
            r = subprocess.run([sys.executable, __file__, "--child", "--batches", *map(str, a.batches)],
                               env={**os.environ, "XLA_FLAGS": flags}, capture_output=True, text=True,
                               check=True)
            line = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")][-1]
            results[side].append({int(k): v for k, v in json.loads(line[7:]).items()})
    print(f"\n{common.hardware_line(hw)}\ns per single-seed run, best of 3 per process; flag {SWEEP_HANG_FLAG}")
    rows = []
    for b in a.batches:
        wo = [r[b] for r in results["without"]]
        wi = [r[b] for r in results["with"]]
        rows.append([b, ", ".join(f"{x:.3f}" for x in wo), ", ".join(f"{x:.3f}" for x in wi),
                     f"{min(wi) / min(wo):.3f}"])
    print(common.markdown_table(["per-seed envs", "without (per process)", "with (per process)",
                                 "with / without (best vs best)"], rows))
    return results


if __name__ == "__main__":
    main()
