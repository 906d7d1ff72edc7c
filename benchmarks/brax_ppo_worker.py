"""Brax's own PPO (``brax.training.agents.ppo.train``) on one env, timed eval by eval; JSON out.

Runs under ``benchmarks/.venv-brax`` (jax 0.9.2; Brax's trainers crash under jax 0.10, see
``benchmarks/setup_brax_venv.sh``), so it imports nothing from pgjax. ``benchmarks/vs_brax_ppo.py``
starts it as a subprocess and reads the JSON it writes.

Defaults are Brax's published inverted_pendulum PPO settings (reward_scaling 10, normalised
observations, entropy 1e-2, unroll 5, 4 updates per batch, γ 0.97, lr 3e-4, batch 1024) with
pgjax's issue-3 changes: 256 envs and 8 minibatches. ``progress_fn`` records, at every eval,
(env steps, wall seconds since ``ppo.train`` was called, eval return, Brax's ``training/sps``).

``compile`` is measured as on every side of the fair locomotion protocol (``common.CompileClock``:
the union of JAX's own trace, lowering and backend-compile spans over all programs, cold). The older
estimate from the timings stays beside it for the earlier records: Brax
compiles its training epoch and its eval unroll twice, on the first and on the second call, so
the steady per-call times are medians from the third call on: ``compile_train_s`` = Σ of the
first two epochs − 2 × steady epoch, ``compile_eval_s`` likewise for evals, and ``overhead_s`` =
total wall − epochs × steady epoch − evals × steady eval (this also holds env/network set-up and
the compile of the training env's reset).

    benchmarks/.venv-brax/bin/python benchmarks/brax_ppo_worker.py --env inverted_pendulum --json out.json
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

import common  # standard library at import (no pgjax in this venv)


class _ThresholdReached(Exception):
    """Raised from ``progress_fn`` to stop training once the eval return reaches the threshold."""


def _median(xs):
    return statistics.median(xs) if xs else float("nan")


def _steady(durations):
    """Per-call time once compiled: the median from the third call on (else the fastest call)."""
    if not durations:
        return float("nan")
    return statistics.median(durations[2:]) if len(durations) > 2 else min(durations)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="inverted_pendulum")
    p.add_argument("--backend", default="mjx", help="Brax physics backend (pgjax uses mjx)")
    p.add_argument("--num-timesteps", type=int, default=2_000_000)
    p.add_argument("--num-envs", type=int, default=256)
    p.add_argument("--batch-size", type=int, default=1024)
    p.add_argument("--num-minibatches", type=int, default=8)
    p.add_argument("--unroll-length", type=int, default=5)
    p.add_argument("--num-updates-per-batch", type=int, default=4)
    p.add_argument("--learning-rate", type=float, default=3e-4)
    p.add_argument("--discounting", type=float, default=0.97)
    p.add_argument("--entropy-cost", type=float, default=1e-2)
    p.add_argument("--gae-lambda", type=float, default=0.95, help="GAE λ (ppo.train's default 0.95)")
    p.add_argument("--reward-scaling", type=float, default=10.0)
    p.add_argument("--episode-length", type=int, default=1000)
    p.add_argument("--num-evals", type=int, default=None,
                   help="evals incl. the one before training (default: one per --eval-interval steps)")
    p.add_argument("--eval-interval", type=int, default=40_960,
                   help="env steps between evals when --num-evals is not given")
    p.add_argument("--num-eval-envs", type=int, default=16)
    p.add_argument("--stochastic-eval", action="store_true",
                   help="evaluate the sampling policy (default: deterministic, as pgjax evaluates)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threshold", type=float, default=None,
                   help="stop after the first eval whose return reaches this (default: run the budget)")
    p.add_argument("--policy-hidden", default=None,
                   help="policy MLP sizes, comma-separated (default: Brax's, 32,32,32,32)")
    p.add_argument("--value-hidden", default=None,
                   help="value MLP sizes, comma-separated (default: Brax's, 256 x 5)")
    p.add_argument("--json", default=None, help="write the result here (default: stdout)")
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    for name in ("policy_hidden", "value_hidden"):
        text = getattr(a, name)
        try:
            sizes = tuple(int(x) for x in text.split(",")) if text else None
        except ValueError:
            sizes = ()
        if sizes is not None and (not sizes or min(sizes) < 1):
            p.error(f"--{name.replace('_', '-')}: {text!r} is not a comma-separated list of positive sizes")
        setattr(a, name, sizes)
    for name in ("num_timesteps", "num_envs", "batch_size", "num_minibatches", "unroll_length",
                 "num_updates_per_batch", "episode_length", "eval_interval", "num_eval_envs"):
        if getattr(a, name) <= 0:
            p.error(f"--{name.replace('_', '-')} must be positive")
    if a.batch_size * a.num_minibatches % a.num_envs:
        p.error("batch_size * num_minibatches must be divisible by num_envs (Brax's requirement)")
    if a.num_evals is None:
        # ceil, so Brax's ceil(num_timesteps / ((num_evals - 1) * steps per training step))
        # training steps per epoch stays at eval_interval / steps per training step.
        a.num_evals = max(2, math.ceil(a.num_timesteps / a.eval_interval) + 1)
    return a


def main(argv=None):
    a = parse_args(argv)
    import functools

    from brax import envs
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    env = envs.get_environment(a.env, backend=a.backend)
    curve = []        # one row per progress_fn call
    t_start = [0.0]

    def progress(step, metrics):
        wall = time.perf_counter() - t_start[0]
        row = {"env_steps": int(step), "wall_s": wall,
               "eval_return": float(metrics["eval/episode_reward"]),
               "eval_walltime_s": float(metrics.get("eval/walltime", float("nan"))),
               "train_walltime_s": float(metrics.get("training/walltime", 0.0)),
               "train_sps": float(metrics["training/sps"]) if "training/sps" in metrics else None}
        curve.append(row)
        if not a.quiet:
            sps = f"{row['train_sps']:,.0f}" if row["train_sps"] else "-"
            print(f"[brax {a.env}] step {step:>9,}  wall {wall:7.1f}s  eval {row['eval_return']:8.1f}"
                  f"  train sps {sps}", file=sys.stderr, flush=True)
        if a.threshold is not None and row["eval_return"] >= a.threshold:
            raise _ThresholdReached

    kwargs = dict(num_timesteps=a.num_timesteps, num_envs=a.num_envs, batch_size=a.batch_size,
                  num_minibatches=a.num_minibatches, unroll_length=a.unroll_length,
                  num_updates_per_batch=a.num_updates_per_batch, learning_rate=a.learning_rate,
                  discounting=a.discounting, entropy_cost=a.entropy_cost, gae_lambda=a.gae_lambda,
                  reward_scaling=a.reward_scaling, episode_length=a.episode_length,
                  normalize_observations=True, action_repeat=1, num_evals=a.num_evals,
                  num_eval_envs=a.num_eval_envs, deterministic_eval=not a.stochastic_eval,
                  seed=a.seed)
    sizes = {k: v for k, v in (("policy_hidden_layer_sizes", a.policy_hidden),
                               ("value_hidden_layer_sizes", a.value_hidden)) if v}
    if sizes:
        kwargs["network_factory"] = functools.partial(ppo_networks.make_ppo_networks, **sizes)
    stopped = False
    start = common.start_record()   # before training: its load is the load at start
    clock = common.CompileClock().start()
    t_start[0] = time.perf_counter()
    try:
        ppo.train(environment=env, progress_fn=progress, **kwargs)
    except _ThresholdReached:
        stopped = True
    total_wall = time.perf_counter() - t_start[0]
    compile_record = clock.record()

    # Per-epoch and per-eval durations from Brax's cumulative wall-time metrics. Brax compiles its
    # training epoch and its eval unroll on the first call AND again on the second (the inputs'
    # shardings differ; seen with JAX_LOG_COMPILES=1), so "steady" is from the third call on.
    train_cum = [r["train_walltime_s"] for r in curve]
    eval_cum = [r["eval_walltime_s"] for r in curve]
    epoch_s = [b - c for b, c in zip(train_cum[1:], train_cum[:-1])]
    eval_s = eval_cum[:1] + [b - c for b, c in zip(eval_cum[1:], eval_cum[:-1])]
    steady_epoch, steady_eval = _steady(epoch_s), _steady(eval_s)
    steady_sps = [r["train_sps"] for r in curve[3:] if r["train_sps"]]   # epochs ≥ 3
    steps_per_epoch = (curve[1]["env_steps"] - curve[0]["env_steps"]) if len(curve) > 1 else 0
    result = {
        "side": "brax_ppo", "env": a.env, "backend": a.backend,
        "settings": {**{k: v for k, v in kwargs.items() if k != "network_factory"}, **sizes},
        "threshold": a.threshold, "stopped_at_threshold": stopped,
        "curve": curve,
        "total_wall_s": total_wall,
        "env_steps": curve[-1]["env_steps"] if curve else 0,
        "env_steps_per_epoch": steps_per_epoch,
        "first_progress_s": curve[0]["wall_s"] if curve else None,
        "epoch_s": epoch_s, "eval_s": eval_s,
        "steady_epoch_s": steady_epoch, "steady_eval_s": steady_eval,
        "compile_train_s": sum(e - steady_epoch for e in epoch_s[:2]) if epoch_s else None,
        "compile_eval_s": sum(e - steady_eval for e in eval_s[:2]) if eval_s else None,
        "compile": compile_record,
        # evals × one steady eval, as every side of the fair protocol counts it (compile stays in)
        "eval_total_s": len(eval_s) * steady_eval if eval_s else None,
        "wall_without_eval_s": total_wall - len(eval_s) * steady_eval if eval_s else None,
        "overhead_s": (total_wall - len(epoch_s) * steady_epoch - len(eval_s) * steady_eval)
        if epoch_s else None,
        # Brax's own figure: training env steps / epoch wall (evals excluded), epochs >= 3;
        # with fewer epochs, steps per epoch / the fastest epoch.
        "train_steps_per_s": _median(steady_sps) if steady_sps
        else (steps_per_epoch / min(epoch_s) if epoch_s else None),
        **start,   # versions: this venv's
    }
    common.emit_json(result, a.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
