"""rejax's PPO on one gymnax task and seed, timed eval by eval; JSON out.

Runs under ``benchmarks/.venv-rejax`` (rejax 0.1.3, gymnax 0.0.9; ``benchmarks/setup_rejax_venv.sh``),
so it imports nothing from pgjax. ``benchmarks/suites.py`` starts it as a subprocess with the
settings as one JSON object (``--config``: rejax's own ``PPO.create`` keyword arguments) and reads
the JSON it writes.

The one change to rejax's run is its evaluation, made to measure what pgjax's measures: the
deterministic policy (the most likely action, clipped to the action box as rejax's own ``act``
clips; rejax's own callback samples) on ``--eval-envs``
fresh episodes of at most the task's time limit, undiscounted return averaged. Each evaluation
also reports the host's clock and rejax's step counter through an ordered ``jax.debug.callback``,
so the wall time to every eval is known although rejax trains in one compiled program; the returns
are those train itself returns. Compile is timed apart (ahead-of-time
``lower().compile()``), and ``compile`` measures it as every side of the fair locomotion protocol
does (``common.CompileClock``); train env steps/s = env steps ÷ (run wall − evals × one eval's time,
that eval timed separately after the run; None where that leaves under half the run).

    benchmarks/.venv-rejax/bin/python benchmarks/rejax_ppo_worker.py --config '{"env": "CartPole-v1", ...}' \
        --seed 0 --eval-envs 16 --json out.json
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import common  # standard library at import (no pgjax in this venv)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True, help="rejax PPO.create keyword arguments as JSON")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-envs", type=int, default=16)
    p.add_argument("--json", default=None, help="write the result here (default: stdout)")
    return p.parse_args(argv)


def eval_action(actor, dist):
    """The deterministic action: the most likely one, clipped to the action box as rejax's own ``act``
    clips its sample (its ``GaussianPolicy`` has an ``action_range``; a categorical policy has none).
    Unclipped, a continuous mode outside [-1, 1] reached Brax's env, whose control cost is of the
    action as given (halfcheetah: 0.1·Σa²), so the rejax side's eval returns were too low."""
    import jax.numpy as jnp
    action = dist.mode()
    bounds = getattr(actor, "action_range", None)
    return action if bounds is None else jnp.clip(action, bounds[0], bounds[1])


def main(argv=None):
    a = parse_args(argv)
    config = json.loads(a.config)
    import jax
    import jax.numpy as jnp
    from rejax import PPO
    from rejax.evaluate import evaluate

    stamps = []   # (host clock, env steps) per evaluation, in the order they ran

    def record(step):
        stamps.append((time.perf_counter(), int(step)))

    def eval_callback(algo, ts, rng):
        def act(obs, rng):
            if getattr(algo, "normalize_observations", False):
                obs = algo.normalize_obs(ts.obs_rms_state, obs)
            dist = algo.actor.apply(ts.actor_ts.params, jnp.expand_dims(obs, 0), method="_action_dist")
            return jnp.squeeze(eval_action(algo.actor, dist))
        lengths, returns = evaluate(act, rng, algo.env, algo.env_params, a.eval_envs,
                                    algo.env_params.max_steps_in_episode)
        # ordered: an unordered callback may run late (the initial eval's ran last, so the curve read
        # the untrained policy's return as the final one); the returns come from train's own output
        jax.debug.callback(record, ts.global_step, ordered=True)
        return lengths, returns

    algo = PPO.create(**config).replace(eval_callback=eval_callback)
    rng = jax.random.PRNGKey(a.seed)
    start = common.start_record()   # before training: its load is the load at start
    clock = common.CompileClock().start()
    t0 = time.perf_counter()
    compiled = jax.jit(algo.train).lower(rng).compile()
    compile_s = time.perf_counter() - t0
    t_run = time.perf_counter()
    ts, (_, returns) = jax.block_until_ready(compiled(rng))
    run_s = time.perf_counter() - t_run
    compile_record = clock.record()   # before the timing eval below: that program is the worker's own
    n_evals = len(stamps)

    # One evaluation alone (compiled first, then timed), to take the evals out of the train rate;
    # the final policy's episodes are the longest, so this overstates eval time, not train time.
    ev = jax.jit(lambda ts, r: eval_callback(algo, ts, r)[1].mean())
    jax.block_until_ready(ev(ts, rng))
    t = time.perf_counter()
    jax.block_until_ready(ev(ts, jax.random.fold_in(rng, 1)))
    eval_s = time.perf_counter() - t
    del stamps[n_evals:]

    iter_steps = algo.num_envs * algo.num_steps
    per_eval = -(-algo.eval_freq // iter_steps) * iter_steps   # rejax rounds eval_freq up to iterations
    initial = 0 if algo.skip_initial_evaluation else 1
    env_steps = (n_evals - initial) * per_eval
    per_eval_return = [float(x) for x in returns.mean(-1)]   # train's evaluations, initial first
    steps = [st for _, st in stamps]
    if len(per_eval_return) != n_evals or steps != sorted(steps):
        raise SystemExit(f"rejax worker: {n_evals} eval stamps at steps {steps} for {len(per_eval_return)} evals")
    curve = [{"env_steps": (i + 1 - initial) * per_eval, "global_step": st, "wall_s": compile_s + (w - t_run),
              "eval_return": r} for i, ((w, st), r) in enumerate(zip(stamps, per_eval_return))]
    result = {
        "side": "rejax_ppo", "env": config["env"], "seed": a.seed, "settings": config,
        "eval_envs": a.eval_envs, "curve": curve, "compile_s": compile_s, "compile": compile_record,
        "run_s": run_s, "eval_total_s": n_evals * eval_s,
        "wall_without_eval_s": compile_s + run_s - n_evals * eval_s,
        "total_wall_s": compile_s + run_s, "env_steps": env_steps, "eval_s": eval_s,
        "final_returns_per_episode_mean": float(returns[-1].mean()),
        # None where the evals (as timed) take the whole run: a tiny run's rate is not measurable
        "train_steps_per_s": env_steps / (run_s - n_evals * eval_s) if run_s > 2 * n_evals * eval_s else None,
        "steps_per_s_with_evals": env_steps / run_s,
        **start,   # versions: this venv's
    }
    common.emit_json(result, a.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
