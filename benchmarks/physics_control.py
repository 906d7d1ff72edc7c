"""The bare physics scan, the same program in whichever venv runs it: a control for the locomotion
benchmark, whose sides run different jax/jaxlib versions (Brax's venv pins jax 0.9.2, pgjax's and
rejax's 0.10.2).

One jitted ``lax.scan`` of ``jax.vmap(env.step)`` over ``--batch`` envs of Brax's own
``brax.envs.get_environment(env, backend=...)`` (no pgjax wrappers: Brax's venv has no pgjax),
random actions in [-1, 1], ``--steps`` steps; env steps/s is the best of ``--reps`` calls after the
compile; compile is ``common.CompileClock``'s (cold). The output depends on the final physics state
and is blocked on, so XLA cannot drop the physics. ``benchmarks/locomotion.py --phase controls``
runs it in every venv in turn, round after round, so the versions' difference is measured side by
side under the same load.

    benchmarks/.venv-brax/bin/python benchmarks/physics_control.py --env hopper --backend spring --json out.json
"""
from __future__ import annotations

import argparse
import sys
import time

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
    import jax
    import jax.numpy as jnp
    from brax import envs

    env = envs.get_environment(a.env, backend=a.backend)

    def run(key):
        s = jax.vmap(env.reset)(jax.random.split(key, a.batch))

        def body(s, k):
            act = jax.random.uniform(k, (a.batch, env.action_size), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, act)
            return s, jnp.sum(s.reward)

        s, r = jax.lax.scan(body, s, jax.random.split(key, a.steps))
        return jnp.sum(r) + jnp.sum(s.obs)

    clock = common.CompileClock().start()
    f = jax.jit(run)
    t = time.perf_counter()
    jax.block_until_ready(f(jax.random.PRNGKey(0)))
    first_s = time.perf_counter() - t
    compile_record = clock.record()
    times = []
    for r in range(a.reps):
        t = time.perf_counter()
        jax.block_until_ready(f(jax.random.PRNGKey(r + 1)))
        times.append(time.perf_counter() - t)
    common.emit_json({"env": a.env, "backend": a.backend, "batch": a.batch, "steps": a.steps,
                      "steps_per_s": a.batch * a.steps / min(times), "times_s": times, "first_call_s": first_s,
                      "compile": compile_record, "hardware": common.hardware_record(measure_speed=False)}, a.json)
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        print("physics_control: interrupted; nothing written", file=sys.stderr)
        sys.exit(130)
