"""Brax's PPO on one MuJoCo Playground DM Control task with Playground's published settings; JSON out.

Runs under ``benchmarks/.venv-brax`` (jax 0.9.2, Brax 0.14.2, and MuJoCo Playground 0.2.0, which
installs there under the Brax venv's pins without changing any of them), so it imports nothing
from pgjax. ``benchmarks/suites.py`` starts it as a subprocess and reads the JSON it writes.

Settings: ``mujoco_playground.config.dm_control_suite_params.brax_ppo_config(env)`` — read here,
in the venv that runs them, and recorded as ``published`` — with the keys of ``--scale`` (a JSON
object: the CPU scaling, e.g. num_envs, batch_size, num_timesteps, num_evals) put over them; the
env is ``registry.load(env, config_overrides={"impl": "jax"})`` wrapped by Playground's
``wrapper.wrap_for_brax_training``, as Playground's own training scripts do. Timing and the curve
follow ``brax_ppo_worker.py`` (wall from ``ppo.train`` called; the eval is deterministic); train
env steps/s is env steps ÷ Brax's training wall time between evals, after the first interval.

The function's own special case for the pendulum (action repeat 4, 4 updates per batch) is keyed
on ``"PendulumSwingUp"``, while Playground's registry names the task ``"PendulumSwingup"``, so it
never applies: PendulumSwingup runs the suite's shared settings (action repeat 1, 16 updates), as
``brax_ppo_config("PendulumSwingup")`` returns them to any Playground user. The worker runs what
the function returns and records it; it does not second-guess the intent.

    benchmarks/.venv-brax/bin/python benchmarks/playground_ppo_worker.py --env CartpoleBalance \
        --scale '{"num_envs": 64, "batch_size": 16, "num_minibatches": 4}' --json out.json
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import common  # standard library at import (no pgjax in this venv)
from brax_ppo_worker import _median, _steady


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True)
    p.add_argument("--scale", default="{}", help="settings put over the published ones (JSON)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    scale = json.loads(a.scale)

    from brax.training.agents.ppo import train as ppo
    from mujoco_playground import registry, wrapper
    from mujoco_playground.config import dm_control_suite_params

    published = dm_control_suite_params.brax_ppo_config(a.env).to_dict()
    settings = {**published, **scale}
    env = registry.load(a.env, config_overrides={"impl": "jax"})
    eval_env = registry.load(a.env, config_overrides={"impl": "jax"})
    curve, t_start = [], [0.0]

    def progress(step, metrics):
        row = {"env_steps": int(step), "wall_s": time.perf_counter() - t_start[0],
               "eval_return": float(metrics["eval/episode_reward"]),
               "eval_walltime_s": float(metrics.get("eval/walltime", float("nan"))),
               "train_walltime_s": float(metrics.get("training/walltime", 0.0)),
               "train_sps": float(metrics["training/sps"]) if "training/sps" in metrics else None}
        curve.append(row)
        print(f"[playground brax ppo {a.env} seed {a.seed}] {step:>9,} steps  eval {row['eval_return']:8.1f}",
              file=sys.stderr, flush=True)

    start = common.start_record()   # before training: its load is the load at start
    t_start[0] = time.perf_counter()
    ppo.train(environment=env, eval_env=eval_env, wrap_env_fn=wrapper.wrap_for_brax_training,
              progress_fn=progress, seed=a.seed, deterministic_eval=True, **settings)
    total_wall = time.perf_counter() - t_start[0]

    # The train rate from Brax's own counters: env steps over training wall time between evals,
    # the first interval (compiles) left out where there are more. Not ``training/sps``: Brax
    # multiplies each call's steps by num_resets_per_eval again (10 published), so it reads 10x high.
    train_cum = [r["train_walltime_s"] for r in curve]
    epoch_s = [b - c for b, c in zip(train_cum[1:], train_cum[:-1])]
    rates = [(b["env_steps"] - c["env_steps"]) / (b["train_walltime_s"] - c["train_walltime_s"])
             for b, c in zip(curve[1:], curve[:-1]) if b["train_walltime_s"] > c["train_walltime_s"]]
    result = {
        "side": "brax_ppo", "env": a.env, "seed": a.seed, "published": published, "scale": scale,
        "settings": settings, "curve": curve, "total_wall_s": total_wall,
        "env_steps": curve[-1]["env_steps"] if curve else 0, "epoch_s": epoch_s,
        "steady_epoch_s": _steady(epoch_s),
        "train_steps_per_s": _median(rates[1:] or rates) if rates else None,
        **start,
    }
    common.emit_json(result, a.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
