"""The bare physics scan, the same program in whichever venv runs it: a control for the locomotion
benchmark, whose sides run different jax/jaxlib versions (Brax's venv pins jax 0.9.2, pgjax's and
rejax's 0.10.2).

``common.bare_scan_timing`` (the scan ``backends.py`` times too) over ``--batch`` envs of Brax's
own ``brax.envs.get_environment(env, backend=...)`` (no pgjax wrappers: Brax's venv has no pgjax),
``--steps`` steps, best of ``--reps`` calls; compile is ``common.CompileClock``'s (cold).
``benchmarks/locomotion.py --phase controls`` runs it in every venv in turn, round after round, so
the versions' difference is measured side by side under the same load.

    benchmarks/.venv-brax/bin/python benchmarks/physics_control.py --env hopper --backend spring --json out.json
"""
from __future__ import annotations

import argparse
import sys

import common  # standard library at import (no pgjax in the peers' venvs)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True)
    p.add_argument("--backend", required=True)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--json", default=None, help="write the result here (default: stdout)")
    a = p.parse_args(argv)
    for name in ("batch", "steps", "reps"):
        if getattr(a, name) < 1:
            p.error(f"--{name} must be positive")
    return a


def main(argv=None):
    a = parse_args(argv)
    from brax import envs

    clock = common.CompileClock().start()
    sps, times, first_s = common.bare_scan_timing(envs.get_environment(a.env, backend=a.backend), a.batch,
                                                  a.steps, a.reps)
    compile_record = clock.record()   # building the env and the first call (the timed calls compile nothing)
    common.emit_json({"env": a.env, "backend": a.backend, "batch": a.batch, "steps": a.steps,
                      "steps_per_s": sps, "times_s": times, "first_call_s": first_s,
                      "compile": compile_record, "hardware": common.hardware_record(measure_speed=False)}, a.json)
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        print("physics_control: interrupted; nothing written", file=sys.stderr)
        sys.exit(130)
