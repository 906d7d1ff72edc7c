"""Env steps/s of MuJoCo Playground's DM Control tasks on this machine's CPU, by MJX implementation.

What the Playground rows' backend choice (``pgjax.envs.playground``) rests on: each task is loaded
with ``impl`` overridden, ``num_envs`` envs are reset and stepped ``steps`` times with zero actions
inside one jitted ``lax.scan`` of ``jax.vmap``-ed steps; compile and (second-call) run times are
printed. Usage: ``python benchmarks/playground_backends.py [--impl jax warp] [--tasks ...]``.
"""
import argparse
import time

import jax
import jax.numpy as jnp


def measure(registry, name: str, impl: str, num_envs: int, steps: int) -> dict:
    env = registry.load(name, config_overrides={"impl": impl})

    def roll(keys):
        def one(s, _):
            s = jax.vmap(env.step)(s, jnp.zeros((num_envs, env.action_size)))
            return s, s.reward
        return jax.lax.scan(one, jax.vmap(env.reset)(keys), None, steps)[1]

    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    t = time.perf_counter()
    compiled = jax.jit(roll).lower(keys).compile()
    compile_s = time.perf_counter() - t
    jax.block_until_ready(compiled(keys))
    t = time.perf_counter()
    rewards = jax.block_until_ready(compiled(keys))
    run_s = time.perf_counter() - t
    return dict(task=name, impl=impl, compile_s=compile_s, steps_per_s=num_envs * steps / run_s,
                finite=bool(jnp.isfinite(rewards).all()))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="*", default=["CartpoleBalance", "CartpoleSwingup", "PendulumSwingup",
                                                  "ReacherEasy", "AcrobotSwingup", "CheetahRun", "WalkerWalk",
                                                  "HopperHop", "SwimmerSwimmer6"])
    p.add_argument("--impl", nargs="*", default=["jax"])
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=100)
    a = p.parse_args()
    from mujoco_playground import registry  # deferred: the optional suite (pip install 'pgjax[playground]')
    print(f"{'task':18s} {'impl':5s} {'compile s':>9s} {'env steps/s':>12s} finite", flush=True)
    for name in a.tasks:
        for impl in a.impl:
            r = measure(registry, name, impl, a.num_envs, a.steps)
            print(f"{r['task']:18s} {r['impl']:5s} {r['compile_s']:9.1f} {r['steps_per_s']:12,.0f} {r['finite']}",
                  flush=True)


if __name__ == "__main__":
    main()
