"""The ``pgjax`` command line: ``pgjax train``, ``pgjax demo``, ``pgjax list``.

Names (envs, estimators) are mapped to functions here, at the edge; the training loop only ever
receives functions. Bad names and values fail before anything compiles, with the valid choices.
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import sys
import time
from typing import Callable, Dict, NamedTuple, Optional

DEMO = dict(env="inverted_pendulum", estimator="gae", seeds=8, backend="mjx")


class EstimatorSpec(NamedTuple):
    """How a CLI estimator name becomes training-loop functions."""
    objective: str              # key of pgjax.objectives.OBJECTIVES
    update: Optional[str]       # None = gradient steps with optax; else a key of UPDATE_RULES
    help: str


ESTIMATORS: Dict[str, EstimatorSpec] = {
    "reinforce": EstimatorSpec("reinforce", None, "REINFORCE, total return (Eq. 11.4.3, Alg. 20)"),
    "reward_to_go": EstimatorSpec("reward_to_go", None, "REINFORCE with reward-to-go (Eq. 11.5.1)"),
    "baseline": EstimatorSpec("baseline", None, "reward-to-go minus a learned V(s) baseline (Eq. 11.5.4)"),
    "time_baseline": EstimatorSpec("time_baseline", None, "reward-to-go minus a time-dependent batch baseline (Eq. 11.5.4)"),
    "eligibility": EstimatorSpec("eligibility", None, "eligibility-trace REINFORCE (Alg. 21)"),
    "actor_critic": EstimatorSpec("actor_critic", None, "actor-critic with a TD(0) critic (Eq. 11.8.8)"),
    "gae": EstimatorSpec("gae", None, "GAE(γ,λ) actor-critic (Schulman et al. 2016)"),
    "ppo": EstimatorSpec("ppo", None, "GAE actor-critic with PPO's clipped surrogate (beyond the lecture)"),
}


def _update_rules() -> Dict[str, Callable]:
    """Update rules other than plain gradient steps: natural gradient, TRPO, analytic gradients."""
    from pgjax import natural_train
    rules = dict(natural_train.UPDATE_RULES)
    try:
        from pgjax.apg import apg_update
        rules["apg"] = apg_update
    except ImportError:
        pass
    return rules


def _register_natural():
    helps = {"npg": "natural policy gradient on GAE advantages, KL-normalised step (Eq. 11.10.12)",
             "trpo": "TRPO: natural step + backtracking line search (Schulman et al. 2015)",
             "apg": "analytic policy gradient through the differentiable env (truncated horizon)"}
    for name in _update_rules():
        ESTIMATORS.setdefault(name, EstimatorSpec("gae", name, helps.get(name, name)))


# Per-env defaults: a small table of configs that work (see README "CLI defaults").
# Each entry: num_envs, num_steps, iterations, eval_every, epochs, minibatches, lr, gamma, lam,
# ent_coef, episode_length, hidden.
ENV_DEFAULTS = {
    "inverted_pendulum": dict(num_envs=64, num_steps=32, iterations=240, eval_every=24, epochs=4,
                              minibatches=4, lr=1e-3, gamma=0.97, lam=0.95, ent_coef=0.0,
                              episode_length=1000, hidden=(32, 32), anneal_lr=True),
    "inverted_double_pendulum": dict(num_envs=64, num_steps=32, iterations=1000, eval_every=50,
                                     epochs=4, minibatches=4, lr=1e-3, gamma=0.97, lam=0.95,
                                     ent_coef=0.0, episode_length=1000, hidden=(64, 64),
                                     anneal_lr=True),
    "tabular": dict(num_envs=64, num_steps=10, iterations=200, eval_every=20, epochs=1,
                    minibatches=1, lr=0.05, gamma=0.99, lam=0.95, ent_coef=0.0, episode_length=10,
                    hidden=(32,), anneal_lr=False),
    "two_action": dict(num_envs=32, num_steps=1, iterations=100, eval_every=10, epochs=1,
                       minibatches=1, lr=0.05, gamma=1.0, lam=1.0, ent_coef=0.0,
                       episode_length=1, hidden=(8,), anneal_lr=False),
    "tetris": dict(num_envs=32, num_steps=200, iterations=100, eval_every=10, epochs=1,
                   minibatches=1, lr=0.01, gamma=1.0, lam=0.95, ent_coef=0.0, episode_length=200,
                   hidden=(32,), anneal_lr=False),
}
GENERIC_DEFAULTS = dict(num_envs=64, num_steps=32, iterations=500, eval_every=50, epochs=4,
                        minibatches=4, lr=3e-4, gamma=0.99, lam=0.95, ent_coef=0.0,
                        episode_length=1000, hidden=(64, 64), anneal_lr=True)


class UsageError(Exception):
    """A bad command line: printed as one message, exit status 2, no traceback."""


def _defaults(env_name: str) -> dict:
    return dict(ENV_DEFAULTS.get(env_name, GENERIC_DEFAULTS))


def build_config(a: argparse.Namespace):
    """Command-line namespace -> ``TrainConfig`` (validated)."""
    from pgjax import envs
    from pgjax.objectives import OBJECTIVES
    from pgjax.policies import categorical_mlp_policy, gaussian_mlp_policy, gibbs_policy
    from pgjax.rollout import clip_to_box
    from pgjax.train import HParams, TrainConfig, gradient_update, validate

    if a.env not in envs.env_names():
        raise UsageError(f"unknown env {a.env!r}; valid envs: {', '.join(envs.env_names())}")
    if a.backend not in envs.BRAX_BACKENDS:
        raise UsageError(f"unknown backend {a.backend!r}; valid: {', '.join(envs.BRAX_BACKENDS)}")
    _register_natural()
    if a.estimator not in ESTIMATORS:
        raise UsageError(f"unknown estimator {a.estimator!r}; valid estimators: {', '.join(ESTIMATORS)}")
    d = _defaults(a.env)
    for k in ("num_envs", "num_steps", "iterations", "eval_every", "epochs", "minibatches", "lr",
              "gamma", "lam", "ent_coef", "episode_length"):
        if getattr(a, k, None) is not None:
            d[k] = getattr(a, k)
    if a.steps is not None:  # env steps per seed -> iterations (rounded up to whole chunks)
        per_iter = d["num_envs"] * d["num_steps"]
        chunks = max(1, math.ceil(a.steps / (per_iter * d["eval_every"])))
        d["iterations"] = chunks * d["eval_every"]
    hp = HParams(lr=d["lr"], gamma=d["gamma"], lam=d["lam"], ent_coef=d["ent_coef"],
                 max_kl=a.max_kl if getattr(a, "max_kl", None) is not None else HParams().max_kl,
                 damping=a.damping if getattr(a, "damping", None) is not None else HParams().damping)
    for name in ("lr", "gamma", "lam", "ent_coef"):
        v = getattr(hp, name)
        if not isinstance(v, (int, float)) or math.isnan(v):
            raise UsageError(f"--{name.replace('_', '-')} must be a number")
    spec = ESTIMATORS[a.estimator]
    objective = OBJECTIVES[spec.objective]
    episodic = objective.needs_episodes
    if episodic:  # Monte Carlo estimators: one rollout covers one episode per env
        d["num_steps"] = d["episode_length"]
    if a.env in envs.BRAX_ENVS and spec.update == "apg":
        from pgjax.apg import make_env  # MJX's solver loop must be made differentiable
        env = make_env(a.env, episode_length=d["episode_length"], backend=a.backend)
    elif a.env in envs.BRAX_ENVS:
        env = envs.make(a.env, episode_length=d["episode_length"], backend=a.backend)
    else:
        env = envs.make(a.env, episode_length=d["episode_length"])
    import jax
    obs = jax.eval_shape(lambda k: env.reset(k).obs, jax.random.PRNGKey(0))
    if isinstance(obs, dict) and "features" in obs:
        policy, act = gibbs_policy(obs["features"].shape[-1]), None
    elif a.env in envs.BRAX_ENVS:
        policy = gaussian_mlp_policy(obs.shape[-1], env.action_size, tuple(d["hidden"]),
                                     bounded_mean=True)
        act = clip_to_box
    else:
        policy, act = categorical_mlp_policy(obs.shape[-1], env.action_size, tuple(d["hidden"])), None
    update = gradient_update if spec.update is None else _update_rules()[spec.update]
    cfg = TrainConfig(env=env, policy=policy, objective=objective, num_envs=d["num_envs"],
                      num_steps=d["num_steps"], num_iterations=d["iterations"],
                      eval_every=d["eval_every"], eval_envs=a.eval_envs,
                      eval_steps=d["episode_length"], episodic=episodic,
                      num_epochs=1 if spec.update or episodic else d["epochs"],
                      num_minibatches=1 if spec.update or episodic else d["minibatches"],
                      value_hidden=tuple(d["hidden"]), action_to_env=act, update=update,
                      anneal_lr=d["anneal_lr"], hparams=hp)
    try:
        validate(cfg)
    except (ValueError, TypeError) as e:
        raise UsageError(str(e)) from None
    return cfg, d


def run(cfg, d: dict, a: argparse.Namespace) -> dict:
    """Train ``a.seeds`` seeds vmapped in one program, chunk by chunk, writing artefacts as it goes."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from tqdm import tqdm

    from pgjax import io
    from pgjax.train import make_parts, seed_keys

    os.makedirs(a.out, exist_ok=True)
    if a.cache:
        jax.config.update("jax_compilation_cache_dir", a.cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    config_record = {"argv": sys.argv[1:], "env": a.env, "backend": a.backend, "estimator": a.estimator,
                     "seed": a.seed, "seeds": a.seeds, "seed_batch": a.seed_batch,
                     "resolved": {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()},
                     "hparams": cfg.hparams._asdict(), "num_envs": cfg.num_envs,
                     "num_steps": cfg.num_steps, "num_iterations": cfg.num_iterations,
                     "eval_every": cfg.eval_every, "eval_envs": cfg.eval_envs,
                     "episodic": cfg.episodic, "num_epochs": cfg.num_epochs,
                     "num_minibatches": cfg.num_minibatches, "versions": io.package_versions(),
                     "xla_flags": os.environ.get("XLA_FLAGS", ""),
                     "rerun": "pgjax " + " ".join(sys.argv[1:])}
    io.write_json(os.path.join(a.out, "config.json"), config_record)

    init, run_chunk = make_parts(cfg)
    keys = seed_keys(a.seed, a.seeds)
    hp = cfg.hparams
    v_init = jax.jit(jax.vmap(init, in_axes=(0, None)))
    v_chunk = jax.jit(jax.vmap(run_chunk, in_axes=(0, None)), donate_argnums=0)
    # --seed-batch k: groups of k vmapped seeds, run one after another (one compiled program)
    k = a.seed_batch or a.seeds
    t0 = time.perf_counter()
    runners = [v_init(keys[i:i + k], hp) for i in range(0, a.seeds, k)]
    compiled = v_chunk.lower(runners[0], hp).compile()
    jax.block_until_ready(runners)
    compile_s = time.perf_counter() - t0

    def all_params():
        return jax.tree.map(lambda *xs: np.concatenate(xs), *[jax.device_get(r.params) for r in runners])

    num_chunks = cfg.num_iterations // cfg.eval_every
    steps_per_iter = cfg.num_envs * cfg.num_steps
    steps_per_chunk = steps_per_iter * cfg.eval_every
    iter_chunks, eval_chunks = [], []
    bar = tqdm(total=num_chunks * steps_per_chunk * a.seeds, unit="step", unit_scale=True,
               desc=f"{a.env}/{a.estimator} ×{a.seeds} seeds", disable=a.quiet, dynamic_ncols=True)
    t_run = time.perf_counter()
    interrupted = False
    try:
        for c in range(num_chunks):
            outs = [compiled(r, hp) for r in runners]
            runners = [o[0] for o in outs]
            m = jax.tree.map(lambda *xs: np.concatenate(xs), *[jax.device_get(o[1]) for o in outs])
            iter_chunks.append(m["iter"])
            eval_chunks.append(m["eval_return"])
            elapsed = time.perf_counter() - t_run
            bar.update(steps_per_chunk * a.seeds)
            bar.set_postfix(eval=f"{float(np.mean(m['eval_return'])):.1f}",
                            train=f"{float(np.mean(m['iter']['train_return'][:, -1])):.1f}",
                            sps=f"{(c + 1) * steps_per_chunk * a.seeds / elapsed:,.0f}")
            if a.checkpoint_every and (c + 1) % a.checkpoint_every == 0:
                io.save_checkpoint(os.path.join(a.out, "checkpoint.npz"), all_params())
    except KeyboardInterrupt:
        interrupted = True
        print("\ninterrupted: writing artefacts for the completed chunks", file=sys.stderr)
    bar.close()
    wall_run = time.perf_counter() - t_run
    if not iter_chunks:
        raise UsageError("interrupted before the first chunk finished; nothing to write")
    iters = {k: np.concatenate([ch[k] for ch in iter_chunks], axis=1) for k in iter_chunks[0]}
    evals = np.stack(eval_chunks, axis=1)                    # [S, C, E]
    io.save_checkpoint(os.path.join(a.out, "checkpoint.npz"), all_params())
    io.write_metrics_csv(os.path.join(a.out, "metrics.csv"), iters, evals, steps_per_iter,
                         cfg.eval_every)
    io.plot_learning_curve(os.path.join(a.out, "learning_curve.png"), evals, steps_per_chunk,
                           f"{a.env} · {a.estimator} · {a.seeds} seeds")
    per_seed = evals.mean(-1)                                 # [S, C]
    done_chunks = per_seed.shape[1]
    env_steps = done_chunks * steps_per_chunk
    summary = {"eval_return_per_seed": per_seed[:, -1].tolist(),
               "eval_return_mean": float(per_seed[:, -1].mean()),
               "eval_return_std": float(per_seed[:, -1].std()),
               "best_eval_return_mean": float(per_seed.mean(0).max()),
               "wall_s": compile_s + wall_run, "compile_s": compile_s, "run_s": wall_run,
               "env_steps": int(env_steps), "env_steps_all_seeds": int(env_steps * a.seeds),
               "env_steps_per_s": env_steps * a.seeds / wall_run, "seeds": a.seeds,
               "interrupted": interrupted}
    io.write_json(os.path.join(a.out, "summary.json"), summary)
    return summary


def _print_summary(s: dict, out: str) -> None:
    print(f"eval return (deterministic policy): {s['eval_return_mean']:.1f} ± {s['eval_return_std']:.1f} "
          f"over {s['seeds']} seeds (best mean {s['best_eval_return_mean']:.1f})")
    print(f"env steps: {s['env_steps']:,} per seed, {s['env_steps_per_s']:,.0f} steps/s over all seeds")
    print(f"wall: {s['wall_s']:.1f} s (compile {s['compile_s']:.1f} s + run {s['run_s']:.1f} s)")
    print(f"artefacts: {out}/{{config.json, metrics.csv, summary.json, learning_curve.png}}")


def _add_train_args(p: argparse.ArgumentParser, demo: bool = False) -> None:
    if not demo:
        p.add_argument("--env", required=True, help="environment name (see `pgjax list`)")
        p.add_argument("--estimator", default="gae", help="estimator / method (see `pgjax list`)")
        p.add_argument("--backend", default="mjx", help="Brax physics backend (default mjx)")
        p.add_argument("--seeds", type=int, default=1, help="seeds, vmapped in one program")
        p.add_argument("--steps", type=int, default=None, help="env steps per seed (rounded up to whole eval chunks)")
        for name, typ, what in [("lr", float, "learning rate"), ("gamma", float, "discount γ"),
                                ("lam", float, "GAE λ"), ("ent-coef", float, "entropy bonus"),
                                ("num-envs", int, "parallel envs per seed"),
                                ("num-steps", int, "rollout length per iteration"),
                                ("iterations", int, "updates (overridden by --steps)"),
                                ("eval-every", int, "iterations between evaluations"),
                                ("epochs", int, "passes over each batch"),
                                ("minibatches", int, "minibatches per pass"),
                                ("episode-length", int, "time limit"),
                                ("max-kl", float, "npg/trpo KL budget per step"),
                                ("damping", float, "npg/trpo Fisher damping")]:
            p.add_argument(f"--{name}", type=typ, default=None, help=f"{what} (default: per-env table)")
    else:
        p.add_argument("--seeds", type=int, default=DEMO["seeds"], help="seeds, vmapped (default 8)")
        p.add_argument("--steps", type=int, default=None, help="env steps per seed (shorten the demo)")
    p.add_argument("--seed", type=int, default=0, help="base seed; seed i uses fold_in(seed, i)")
    p.add_argument("--seed-batch", type=int, default=None,
                   help="vmap this many seeds at a time, groups one after another (default: all; "
                        "on a CPU, 1 is faster for large --num-envs, see BUILD_NOTES)")
    p.add_argument("--eval-envs", type=int, default=8, help="separate eval envs per seed")
    p.add_argument("--out", default=None, help="output dir (default runs/<env>-<estimator>-<timestamp>)")
    p.add_argument("--checkpoint-every", type=int, default=5, help="chunks between checkpoints (0 = end only)")
    p.add_argument("--cache", default=".jax_cache", help="persistent XLA compilation cache dir ('' = off)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _positive(a, names):
    for n in names:
        v = getattr(a, n, None)
        if v is not None and v <= 0:
            raise UsageError(f"--{n.replace('_', '-')} must be positive, got {v}")


class _VersionAction(argparse.Action):
    """``pgjax --version``: pgjax's version and those of the libraries it was measured with."""
    def __init__(self, option_strings, dest, **kw):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        from pgjax import io
        versions = io.package_versions()
        print(f"pgjax {versions.pop('pgjax')}")
        for name, v in versions.items():
            print(f"  {name} {v or 'not installed'}")
        parser.exit()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="pgjax", description="Policy-gradient training with pgjax.")
    parser.add_argument("--version", action=_VersionAction,
                        help="print the versions of pgjax and of the libraries it uses, and exit")
    sub = parser.add_subparsers(dest="cmd", required=True)
    p_train = sub.add_parser("train", help="train N seeds vmapped in one jitted program",
                             description="Train N seeds vmapped in one jitted program and write artefacts.")
    _add_train_args(p_train)
    p_demo = sub.add_parser("demo", help="GAE actor-critic on Brax inverted_pendulum (MJX), 8 seeds",
                            description="The main job on its embedded default: GAE actor-critic on "
                                        "Brax inverted_pendulum (MJX backend), 8 vmapped seeds.")
    _add_train_args(p_demo, demo=True)
    sub.add_parser("list", help="list envs and estimators", description="List envs and estimators.")
    a = parser.parse_args(argv)
    try:
        if a.cmd == "list":
            from pgjax import envs
            _register_natural()
            print("envs:", ", ".join(envs.env_names()))
            print("estimators:")
            for k, v in ESTIMATORS.items():
                print(f"  {k:14s} {v.help}")
            return 0
        if a.cmd == "demo":
            a.env, a.estimator, a.backend = DEMO["env"], DEMO["estimator"], DEMO["backend"]
            for k in ("lr", "gamma", "lam", "ent_coef", "num_envs", "num_steps", "iterations",
                      "eval_every", "epochs", "minibatches", "episode_length"):
                setattr(a, k, None)
            a.out = a.out or "runs/demo"
        if (a.seed_batch or a.seeds) > 1:  # before JAX's first computation; see pgjax/xla_cpu.py
            from pgjax.xla_cpu import enable_sweep_hang_workaround
            enable_sweep_hang_workaround()
        _positive(a, ["seeds", "seed_batch", "steps", "lr", "max_kl", "num_envs", "num_steps",
                      "iterations", "eval_every", "epochs", "minibatches", "episode_length", "eval_envs"])
        if a.seed_batch is not None and a.seeds % a.seed_batch:
            raise UsageError(f"--seed-batch must divide --seeds={a.seeds}, got {a.seed_batch}")
        for n in ("gamma", "lam"):
            v = getattr(a, n, None)
            if v is not None and not 0 <= v <= 1:
                raise UsageError(f"--{n} must be in [0, 1], got {v}")
        if a.out is None:
            stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
            a.out = os.path.join("runs", f"{a.env}-{a.estimator}-{stamp}")
        cfg, d = build_config(a)
        summary = run(cfg, d, a)
        _print_summary(summary, a.out)
        return 0
    except UsageError as e:
        print(f"pgjax: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
