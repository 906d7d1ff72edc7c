"""MinAtar's 10×10×C images: a categorical MLP over the flattened image against a small conv net.

Both policies train with the same preset (``pgjax.registry.presets``: ppo on the game), the same seeds
and the same env steps; only the policy's torso differs (the critic is the preset's MLP in both). Prints
each side's final and best evaluation return (mean over seeds) and its wall time with compile.

    python benchmarks/minatar_policy.py --env Breakout-MinAtar --seeds 2 --steps 500000
"""
import argparse
import dataclasses
import time

import jax
import numpy as np

from pgjax.agents.train import make_train, seed_keys
from pgjax.core.policies import categorical_conv_policy
from pgjax.registry import presets


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="Breakout-MinAtar")
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--steps", type=int, default=500_000)
    a = p.parse_args()
    cfg = presets.make_config(a.env, "ppo", total_steps=a.steps)
    bare = cfg.env.unwrapped
    sides = {"mlp (flattened)": cfg,
             "conv 16×3×3 → 128": dataclasses.replace(
                 cfg, policy=categorical_conv_policy(bare.image_shape, bare.action_size))}
    steps = cfg.num_envs * cfg.num_steps * cfg.num_iterations
    print(f"{a.env}, ppo preset, {a.seeds} seeds × {steps:,} env steps each")
    for name, c in sides.items():
        t = time.perf_counter()
        _, m = jax.jit(jax.vmap(make_train(c)))(seed_keys(0, a.seeds))
        ev = np.asarray(jax.block_until_ready(m["eval_return"])).mean(axis=-1)   # [seeds, chunks]
        wall = time.perf_counter() - t
        print(f"{name:20s} final {ev[:, -1].mean():7.2f}  best {ev.max(axis=1).mean():7.2f}  "
              f"per seed final {np.round(ev[:, -1], 2).tolist()}  wall {wall:.1f} s (with compile)", flush=True)


if __name__ == "__main__":
    main()
