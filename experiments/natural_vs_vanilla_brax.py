"""NPG and TRPO vs the vanilla GAE actor-critic on Brax inverted_pendulum / inverted_double_pendulum.

Three optimisers on the same GAE(γ, λ) advantages, the same Gaussian MLP policy and critic, and the
same budget (num_envs × num_steps per iteration, the same iterations: equal env steps), each taking
one ``pgjax.agents.train.gradient_update`` step per rollout (num_epochs = num_minibatches = 1):

* vanilla  ``pgjax.agents.train.default_optimizer``: clip + Adam on policy and critic together;
* NPG      ``pgjax.agents.natural_updates.npg_optimizer``: the trust-region natural step on the policy,
           ½ΔθᵀFΔθ = max_kl (Eq. 11.10.12; Kakade 2001);
* TRPO     ``pgjax.agents.natural_updates.trpo_optimizer``: that step plus a backtracking line search on
           the surrogate and the measured KL (Schulman et al. 2015).

The critic takes one Adam step per rollout in all three (vanilla: at the arm's lr, shared with the
actor; NPG/TRPO: at ``--critic-lr``, ``with_critic``). Each "arm" is a method with one setting (the
vanilla lr, or max_kl): by default two vanilla lrs and one max_kl. Every arm × seed runs in ONE jitted
program per env: ``arm_optimizer`` picks the method's optimiser inside ``lax.switch`` by an integer
carried with the hyperparameters and the whole grid is ``jax.vmap``-ed (arms outside,
``pgjax.runner.sweep.sweep_seeds`` inside), because an MJX training program costs 0.5–2 minutes of
tracing and XLA compilation on 2 CPU cores and six separate programs would not fit the time budget.
Under vmap the switch evaluates all three optimisers for every arm, so per-method cost is timed
separately: one update on a synthetic batch of the run's shape ("update ms", median of repeats).
Seeds share keys across arms (common random numbers).

Printed: per env and arm, the deterministic-policy eval return (``metrics["eval_return"]``, mean over
eval envs, then mean ± std over seeds) at the end and its best over the curve, the mean measured
KL(π_old ‖ π_new) per update, TRPO's acceptance rate, the update time; and the env's compile and run
wall time. Saves ``natural_vs_vanilla_brax.png`` (learning curves vs env steps per seed) to ``--out``.

    python experiments/natural_vs_vanilla_brax.py [--fast] [--backend mjx] [--seeds 3] [--out experiments/out]
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time
from typing import NamedTuple

import common
import jax
import jax.numpy as jnp
import numpy as np
import optax

from pgjax import envs
from pgjax.agents.natural_updates import natural_optimizer_args, npg_optimizer, trpo_optimizer
from pgjax.agents.objectives import OBJECTIVES
from pgjax.agents.rollout import Trajectory, clip_to_box
from pgjax.agents.train import (
    HParams,
    TrainConfig,
    default_optimizer,
    gradient_update,
    make_train,
    optimizer_metrics,
)
from pgjax.core.networks import value_init
from pgjax.core.policies import gaussian_mlp_policy
from pgjax.runner.sweep import sweep_seeds
from pgjax.runner.xla_cpu import enable_sweep_hang_workaround

METHODS = ("vanilla", "npg", "trpo")        # index = the switch branch
OPTIMIZERS = (default_optimizer, npg_optimizer, trpo_optimizer)
OPTIMIZER_ARGS = (None, natural_optimizer_args, natural_optimizer_args)
METRIC_KEYS = ("kl", "accepted", "step_fraction", "step_norm")   # the union of the optimisers' metrics

# per env: hidden sizes (policy and critic), default iterations; shared: 32 envs × 32 steps per update
ENVS = {"inverted_pendulum": dict(hidden=(32, 32), iterations=60),
        "inverted_double_pendulum": dict(hidden=(64, 64), iterations=60)}


# ``HParams`` plus the index of the update rule (a pytree leaf, so arms can be vmapped); built from
# HParams' fields so that it follows them.
ArmHParams = NamedTuple("ArmHParams", [*((f, float) for f in HParams._fields), ("method", int)])


class ArmState(NamedTuple):
    """``arm_optimizer``'s state: every method's optimiser state (``inner``, one per method, so the
    branches of ``lax.switch`` share one structure) and the last step's ``metrics`` of the active one."""
    inner: tuple
    metrics: dict


def arm_optimizer(hp, total_updates: int, anneal_lr: bool = False):
    """The optimiser ``OPTIMIZERS[hp.method]``, chosen by ``lax.switch`` (so arms of different methods
    vmap together); extra args are ``natural_optimizer_args``' (Adam ignores them).

    ``metrics`` (read by ``optimizer_metrics``): the active optimiser's ``METRIC_KEYS`` (0 where it
    has none), and ``step_kl``, the measured mean KL(π_old ‖ π_new) over the batch's states of the
    step taken, for every method (for TRPO 0 when the line search rejects)."""
    txs = [optax.with_extra_args_support(make(hp, total_updates, anneal_lr)) for make in OPTIMIZERS]

    def init(params):
        zero = jnp.zeros((), jnp.float32)
        return ArmState(tuple(tx.init(params) for tx in txs), dict.fromkeys(METRIC_KEYS + ("step_kl",), zero))

    def update(grads, state, params=None, **extra_args):
        def branch(i):  # extra args (functions) are closed over: switch operands must be arrays
            def run(grads, inner, params):
                updates, sub = txs[i].update(grads, inner[i], params, **extra_args)
                m = optimizer_metrics(sub)
                return updates, inner[:i] + (sub,) + inner[i + 1:], {
                    k: jnp.asarray(m.get(k, 0.0), jnp.float32) for k in METRIC_KEYS}
            return run

        updates, inner, metrics = jax.lax.switch(hp.method, [branch(i) for i in range(len(txs))],
                                                 grads, state.inner, params)
        new_policy = optax.apply_updates(params, updates)["policy"]
        metrics["step_kl"] = extra_args["kl"](new_policy).astype(jnp.float32)
        return updates, ArmState(inner, metrics)

    return optax.GradientTransformationExtraArgs(init, update)


def obs_size(env) -> int:
    """The observation width from a traced reset (Brax's ``env.observation_size`` runs an eager
    reset: tens of seconds of op-by-op MJX on a loaded CPU)."""
    return int(jax.eval_shape(lambda k: env.reset(k).obs, jax.random.PRNGKey(0)).shape[-1])


def make_config(env_name, backend, num_envs, num_steps, iterations, eval_every, eval_envs,
                episode_length, hidden, bounded_mean=False):
    env = envs.make(env_name, episode_length=episode_length, backend=backend)
    policy = gaussian_mlp_policy(obs_size(env), env.action_size, hidden, bounded_mean=bounded_mean)
    return TrainConfig(env=env, policy=policy, objective=OBJECTIVES["gae"], num_envs=num_envs,
                       num_steps=num_steps, num_iterations=iterations, eval_every=eval_every,
                       eval_envs=eval_envs, eval_steps=episode_length, value_hidden=hidden,
                       action_to_env=clip_to_box, optimizer=arm_optimizer,
                       optimizer_args=natural_optimizer_args, hparams=HParams(gamma=0.97, lam=0.95))


def make_arms(lrs, max_kls, critic_lr, base: HParams):
    """[(method, label, ArmHParams)] for every vanilla lr and every NPG / TRPO max_kl."""
    arms = [("vanilla", f"lr={lr:g}", ArmHParams(*base._replace(lr=lr), method=0)) for lr in lrs]
    for m in (1, 2):
        arms += [(METHODS[m], f"max_kl={eps:g}", ArmHParams(*base._replace(lr=critic_lr, max_kl=eps), method=m))
                 for eps in max_kls]
    return arms


def stack_arms(arms):
    hps = [a[2] for a in arms]
    leaves = [jnp.asarray([getattr(h, f) for h in hps], jnp.int32 if f == "method" else jnp.float32)
              for f in ArmHParams._fields]
    return ArmHParams(*leaves)


def update_timers(config, base: HParams, critic_lr, max_kl):
    """{method: (lowered one-update program, its arguments)} on a synthetic batch of the run's shape.

    The update does not touch the env, so random observations and rewards time it faithfully (TRPO's
    line search may take a different number of tries than on real data)."""
    T, B = config.num_steps, config.num_envs
    n_obs, act_size = obs_size(config.env), config.env.action_size
    k = jax.random.split(jax.random.PRNGKey(0), 5)
    obs = jax.random.normal(k[0], (T, B, n_obs))
    action = jax.random.normal(k[1], (T, B, act_size))
    params = {"policy": config.policy.init(k[2]), "value": value_init(k[3], n_obs, config.value_hidden)}
    log_prob = jax.vmap(jax.vmap(lambda o, a: config.policy.log_prob(params["policy"], o, a)))(obs, action)
    zeros = jnp.zeros((T, B))
    traj = Trajectory(obs=obs, action=action, reward=jax.random.normal(k[4], (T, B)), log_prob=log_prob,
                      terminated=zeros, truncated=zeros, next_obs=jnp.roll(obs, -1, axis=0),
                      time=jnp.zeros((T, B), jnp.int32))
    out = {}
    for name, make_optimizer, optimizer_args in zip(METHODS, OPTIMIZERS, OPTIMIZER_ARGS):
        hp = base._replace(lr=critic_lr if name != "vanilla" else base.lr, max_kl=max_kl)
        optimizer = make_optimizer(hp, 1)
        upd = gradient_update(dataclasses.replace(config, optimizer=make_optimizer, optimizer_args=optimizer_args))
        f = jax.jit(lambda p, t, key, upd=upd, optimizer=optimizer, hp=hp:
                    upd(p, optimizer.init(p), t, hp, key, optimizer)[0])
        out[name] = (f.lower(params, traj, jax.random.PRNGKey(1)), (params, traj))
    return out


def time_update(compiled, operands, repeats):
    """Median wall time (ms) of ``repeats`` calls after one warm-up call."""
    jax.block_until_ready(compiled(*operands, jax.random.PRNGKey(1)))
    times = []
    for r in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*operands, jax.random.PRNGKey(2 + r)))
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def prepare_env(env_name, args, budget):
    """Build the config and the arms of one env and trace (lower) its arm × seed program."""
    t0 = time.perf_counter()
    cfg = make_config(env_name, args.backend, budget["num_envs"], budget["num_steps"], budget["iterations"],
                      budget["eval_every"], budget["eval_envs"], budget["episode_length"], budget["hidden"],
                      args.bounded_mean)
    arms = make_arms(args.lrs, args.max_kls, args.critic_lr, cfg.hparams)
    hps = stack_arms(arms)
    train = make_train(cfg)
    grid = jax.jit(jax.vmap(lambda hp: sweep_seeds(train, args.seed, args.seeds, hp)))
    lowered = grid.lower(hps)
    steps = cfg.num_iterations * cfg.num_envs * cfg.num_steps
    print(f"[{env_name}] {len(arms)} arms × {args.seeds} seeds, {cfg.num_iterations} iterations × "
          f"{cfg.num_envs} envs × {cfg.num_steps} steps = {steps:,} env steps per seed "
          f"(built and traced in {time.perf_counter() - t0:.0f}s)", flush=True)
    return dict(name=env_name, cfg=cfg, arms=arms, hps=hps, lowered=lowered)


def _compile(lowered, label):
    t0 = time.perf_counter()
    out = lowered.compile()
    if label:
        print(f"[{label}] compiled in {time.perf_counter() - t0:.0f}s", flush=True)
    return out, time.perf_counter() - t0


def run_env(prep, args):
    """Run one env's compiled program; returns the results for the table and plot."""
    cfg, arms, name = prep["cfg"], prep["arms"], prep["name"]
    print(f"[{name}] running ...", flush=True)
    t0 = time.perf_counter()
    _, metrics = jax.block_until_ready(prep["compiled"](prep["hps"]))
    run_s = time.perf_counter() - t0
    metrics = jax.device_get(metrics)
    curves = np.asarray(metrics["eval_return"]).mean(-1)         # [arms, seeds, chunks]
    it = metrics["iter"]                                         # leaves [arms, seeds, iterations]
    steps = cfg.num_iterations * cfg.num_envs * cfg.num_steps
    print(f"[{name}] ran in {run_s:.0f}s ({len(arms) * args.seeds * steps / run_s:,.0f} env steps/s over all "
          f"arms and seeds, evaluation included)", flush=True)
    rows = []
    for a, (method, label, _) in enumerate(arms):
        mean = curves[a].mean(0)
        rows.append(dict(env=name, method=method, setting=label,
                         final=float(mean[-1]), final_std=float(curves[a, :, -1].std()),
                         best=float(mean.max()), step_kl=float(np.mean(it["step_kl"][a])),
                         accepted=float(np.mean(it["accepted"][a])) if method == "trpo" else None,
                         update_ms=None))
    env_steps = cfg.num_envs * cfg.num_steps * cfg.eval_every * np.arange(1, curves.shape[2] + 1)
    return dict(rows=rows, curves=curves, env_steps=env_steps, arms=arms, compile_s=prep["compile_s"],
                run_s=run_s)


def print_table(results):
    print(f"\n{'env':<26}{'method':<9}{'setting':<14}{'final eval':>17}{'best eval':>11}"
          f"{'step KL':>10}{'accept':>8}{'update ms':>11}")
    for res in results.values():
        for r in res["rows"]:
            acc = f"{r['accepted']:.2f}" if r["accepted"] is not None else "-"
            upd = f"{r['update_ms']:.1f}" if r["update_ms"] is not None else "-"
            print(f"{r['env']:<26}{r['method']:<9}{r['setting']:<14}"
                  f"{r['final']:>10.1f} ± {r['final_std']:<5.0f}{r['best']:>10.1f}"
                  f"{r['step_kl']:>10.4f}{acc:>8}{upd:>11}")
    for name, res in results.items():
        print(f"wall [{name}]: compile {res['compile_s']:.0f}s, run {res['run_s']:.0f}s (all arms and seeds "
              f"in one program; overlapping the other env's tracing/compilation, see the log)")


def plot(results, path, seeds):
    plt = common.pyplot()
    colors = {"vanilla": "tab:blue", "npg": "tab:orange", "trpo": "tab:green"}
    fig, axes = plt.subplots(1, len(results), figsize=(6 * len(results), 4.2), squeeze=False)
    for ax, (name, res) in zip(axes[0], results.items()):
        seen = {}
        for a, (method, label, _) in enumerate(res["arms"]):
            style = "-" if seen.setdefault(method, a) == a else "--"
            mean, std = res["curves"][a].mean(0), res["curves"][a].std(0)
            ax.plot(res["env_steps"], mean, style, color=colors[method], label=f"{method} {label}")
            ax.fill_between(res["env_steps"], mean - std, mean + std, color=colors[method], alpha=0.12)
        ax.set_title(f"{name} (mean ± std over {seeds} seeds)")
        ax.set_xlabel("env steps (per seed)")
        ax.set_ylabel("eval return (deterministic policy)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _floats(s):
    return [float(x) for x in s.split(",") if x]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fast", action="store_true",
                        help="inverted_pendulum only, tiny budgets (one MJX compile: ~1–2 min on 2 cores)")
    parser.add_argument("--envs", default=None, help="comma-separated env names (default: both)")
    parser.add_argument("--backend", default="mjx", help="Brax physics backend (default mjx)")
    parser.add_argument("--seeds", type=int, default=None, help="seeds per arm, vmapped (default 3; fast 2)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--iterations", type=int, default=None, help="updates per run (default per env)")
    parser.add_argument("--num-envs", type=int, default=None, help="parallel envs (default 32)")
    parser.add_argument("--num-steps", type=int, default=None, help="rollout length per update (default 32)")
    parser.add_argument("--lrs", type=_floats, default=None, help="vanilla Adam lrs (default 3e-3,1e-2)")
    parser.add_argument("--max-kls", type=_floats, default=None, help="NPG/TRPO max_kl (default 0.02)")
    parser.add_argument("--critic-lr", type=float, default=1e-3, help="critic Adam lr of NPG/TRPO")
    parser.add_argument("--bounded-mean", action="store_true",
                        help="tanh on the policy mean (as `pgjax train` uses for Brax); default off")
    parser.add_argument("--no-timing", action="store_true", help="skip the per-rule update timing")
    parser.add_argument("--timing-repeats", type=int, default=5)
    parser.add_argument("--cache", default=".jax_cache", help="persistent XLA compilation cache dir ('' = off)")
    parser.add_argument("--out", default=os.path.join("experiments", "out"))
    args = parser.parse_args(argv)
    enable_sweep_hang_workaround()  # seeds are vmapped; before JAX's first computation
    common.use_compilation_cache(args.cache)
    names = args.envs.split(",") if args.envs else (["inverted_pendulum"] if args.fast else list(ENVS))
    for n in names:
        if n not in ENVS:
            raise SystemExit(f"unknown env {n!r}; valid: {', '.join(ENVS)}")
    args.seeds = args.seeds or (2 if args.fast else 3)
    args.lrs = args.lrs or ([3e-3] if args.fast else [3e-3, 1e-2])
    args.max_kls = args.max_kls or ([0.02] if args.fast else [0.02])
    if args.fast:
        args.timing_repeats = min(args.timing_repeats, 2)
    print(common.hardware_line(common.hardware_record(measure_speed=not args.fast)), flush=True)
    t_start = time.perf_counter()
    print(f"backend {args.backend}", flush=True)

    # Pipeline over 2 threads (XLA compiles and runs without the GIL): each env's program starts
    # compiling as soon as it is traced, so tracing env 2 overlaps compiling env 1, and running
    # env 1 overlaps compiling env 2 (its run time then includes that contention). The update
    # timers compile in the background too and are timed last, alone.
    from concurrent.futures import ThreadPoolExecutor
    preps, timer_jobs = [], []
    with ThreadPoolExecutor(max_workers=2) as pool:
        for name in names:
            num_envs = args.num_envs or (8 if args.fast else 32)
            num_steps = args.num_steps or (8 if args.fast else 32)
            iterations = args.iterations or (4 if args.fast else ENVS[name]["iterations"])
            eval_every = 2 if args.fast else max(1, iterations // 6)
            while iterations % eval_every:
                eval_every -= 1
            budget = dict(num_envs=num_envs, num_steps=num_steps, iterations=iterations,
                          eval_every=eval_every, eval_envs=2 if args.fast else 4,
                          episode_length=50 if args.fast else 1000, hidden=ENVS[name]["hidden"])
            prep = prepare_env(name, args, budget)
            prep["job"] = pool.submit(_compile, prep.pop("lowered"), name)
            prep["timers"] = {} if args.no_timing else update_timers(
                prep["cfg"], prep["cfg"].hparams._replace(lr=args.lrs[-1]), args.critic_lr, args.max_kls[-1])
            preps.append(prep)
        for prep in preps:
            timer_jobs += [(prep, m, pool.submit(_compile, low, None), ops)
                           for m, (low, ops) in prep.pop("timers").items()]
        results = {}
        for prep in preps:
            prep["compiled"], prep["compile_s"] = prep.pop("job").result()
            results[prep["name"]] = run_env(prep, args)
        for prep, m, job, ops in timer_jobs:
            ms = time_update(job.result()[0], ops, args.timing_repeats)
            for row in results[prep["name"]]["rows"]:
                if row["method"] == m:
                    row["update_ms"] = ms

    print_table(results)
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "natural_vs_vanilla_brax.png")
    plot(results, path, args.seeds)
    print(f"\nfigure: {path}   (total wall {time.perf_counter() - t_start:.0f}s)")
    return results


if __name__ == "__main__":
    main()
