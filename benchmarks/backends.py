"""Env steps/s of each Brax physics backend per env and batch size: the bare jitted scan of
``jax.vmap(env.step)`` over B envs (pgjax's training wrappers, random actions in [-1, 1]), best of
``--reps`` after a warm-up. The presets pick each locomotion env's backend from these figures.

The output depends on the final physics state and is blocked on (XLA may not drop the physics).

    .venv/bin/python benchmarks/backends.py --envs hopper walker2d --backends mjx spring --batch 64 256
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import common
from results import provenance

from pgjax import envs


def steps_per_s(name, backend, batch, steps, reps):
    sps, _, first_s = common.bare_scan_timing(envs.make(name, backend=backend), batch, steps, reps)
    return sps, first_s


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=["hopper", "walker2d", "halfcheetah", "ant"])
    p.add_argument("--backends", nargs="+", default=["mjx", "spring"])
    p.add_argument("--batch", nargs="+", type=int, default=[64, 256])
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--json", default=os.path.join(os.path.dirname(__file__), "out", "backends.json"))
    a = p.parse_args(argv)
    hw = common.hardware_record()
    print(common.hardware_line(hw), file=sys.stderr)
    rows, results = [], []
    for name in a.envs:
        for b in a.backends:
            if b not in envs.spec(name).backends:
                continue
            for batch in a.batch:
                sps, comp = steps_per_s(name, b, batch, a.steps, a.reps)
                results.append(dict(env=name, backend=b, batch=batch, steps_per_s=sps, compile_s=comp))
                rows.append([name, b, batch, f"{sps:,.0f}", f"{comp:.1f}"])
                print(" ".join(map(str, rows[-1])), file=sys.stderr, flush=True)
    common.print_table("bare scan env steps/s", ["env", "backend", "B", "steps/s", "compile s"], rows)
    os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
    with open(a.json, "w") as f:
        json.dump({**provenance(__file__, argv), "results": results, "hardware": hw}, f, indent=1)


if __name__ == "__main__":
    main()
