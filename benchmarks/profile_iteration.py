"""Where a training iteration's time goes (rollout vs update vs eval) for a preset, beside the
bare env-step scan at the same batch and backend, in one process.

Timed (best of ``--reps`` after a warm-up, each jitted and blocked on): the bare scan of
``jax.vmap(env.step)`` with random actions (``benchmarks/backends.py``'s) over as many steps as one
chunk takes (``eval_every × num_steps``, so that both sides of the ratio are timed over the same
span), pgjax's rollout
(``num_steps`` steps under the preset's policy, observation normalisation included), one training
chunk (``eval_every`` iterations: rollout + update), and one evaluation. The update's share is
the chunk's time minus its rollouts'. The ratio the locomotion issue asks for is the chunk's
training env steps/s over the bare scan's.

    .venv/bin/python benchmarks/profile_iteration.py --env hopper --method ppo
    .venv/bin/python benchmarks/profile_iteration.py --env ant --set num_epochs=4
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import backends
import common
import jax

from pgjax.core import normalize
from pgjax.registry import presets
from pgjax.agents.rollout import rollout
from pgjax.agents.train import make_stages


def best_time(f, *args, reps=3):
    jax.block_until_ready(f(*args))
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(f(*args))
        best = min(best, time.perf_counter() - t)
    return best


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="hopper")
    p.add_argument("--method", default="ppo")
    p.add_argument("--set", nargs="*", default=[], help="overrides NAME=VALUE (numbers, true/false)")
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    if a.reps < 1:
        p.error("--reps must be positive")
    over = {}
    for item in a.set:
        if "=" not in item:
            p.error(f"--set takes NAME=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        over[k] = common.setting_value(v)
    try:
        cfg = presets.make_config(a.env, a.method, **over)
    except presets.ConfigError as e:
        p.error(str(e))
    s = cfg.recipe["settings"]
    hw = common.hardware_record()
    print(common.hardware_line(hw), file=sys.stderr)
    B, T, K = cfg.num_envs, cfg.num_steps, cfg.eval_every
    bare_sps, _ = backends.steps_per_s(a.env, s.get("backend"), B, T * K, a.reps)
    init, train_chunk, evaluate_runner = make_stages(cfg)
    runner = jax.jit(init)(jax.random.PRNGKey(0), cfg.hparams)
    pol = normalize.normalized_policy(cfg.policy, runner.obs_stats)
    roll = jax.jit(lambda r: rollout(cfg.env, pol, r.params["policy"], r.env_state, r.key, T, cfg.action_to_env))
    t_roll = best_time(roll, runner, reps=a.reps)
    chunk = jax.jit(train_chunk)
    t_chunk = best_time(chunk, runner, cfg.hparams, reps=a.reps)
    t_eval = best_time(jax.jit(evaluate_runner), runner, reps=a.reps)
    t_iter = t_chunk / K
    train_sps = B * T / t_iter
    res = {"env": a.env, "method": a.method, "settings": s, "bare_scan_steps_per_s": bare_sps,
           "rollout_s": t_roll, "iteration_s": t_iter, "update_s": t_iter - t_roll, "eval_s": t_eval,
           "rollout_steps_per_s": B * T / t_roll, "train_steps_per_s": train_sps,
           "ratio_train_to_bare": train_sps / bare_sps, "ratio_rollout_to_bare": B * T / t_roll / bare_sps,
           "eval_share_of_chunk": t_eval / (t_chunk + t_eval), "hardware": hw}
    common.print_table(f"{a.env}/{a.method}: B={B}, T={T}, {s.get('num_epochs', 1)} epochs × "
                       f"{s.get('num_minibatches', 1)} minibatches, backend {s.get('backend')}",
                       ["part", "seconds", "env steps/s", "÷ bare scan"],
                       [["bare scan (T steps, timed over K·T)", f"{B * T / bare_sps:.4f}", f"{bare_sps:,.0f}", "1.00"],
                        ["rollout", f"{t_roll:.4f}", f"{B * T / t_roll:,.0f}", f"{B * T / t_roll / bare_sps:.2f}"],
                        ["update (iteration − rollout)", f"{t_iter - t_roll:.4f}", "", ""],
                        ["iteration", f"{t_iter:.4f}", f"{train_sps:,.0f}", f"{train_sps / bare_sps:.2f}"],
                        [f"eval ({cfg.eval_envs} envs × {cfg.eval_steps})", f"{t_eval:.4f}", "", ""]])
    if a.json:
        os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:   # nothing is written before the end: a rerun starts over
        print("profile_iteration: interrupted; nothing written", file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(130)   # no interpreter teardown: with an XLA compile under way it crashed (SIGSEGV)
