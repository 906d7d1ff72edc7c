"""The ``pgjax`` command line: ``pgjax train``, ``pgjax demo``, ``pgjax list``, ``pgjax --version``.

argv → overrides → ``pgjax.presets.make_config``: the CLI holds no defaults and no method or env
names of its own. Its settings flags are generated from ``presets.SETTINGS``, its choices from
``methods.METHODS`` and ``envs.ENVS``. Bad names and values fail before anything compiles, with
one line and exit status 2.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time
from typing import NamedTuple, Optional

DEMO = dict(env="inverted_pendulum", method="gae", seeds=8, out="runs/demo")

# CLI spellings kept from earlier releases: flag -> setting
ALIASES = {"num_iterations": ["--iterations"], "num_epochs": ["--epochs"],
           "num_minibatches": ["--minibatches"]}


class UsageError(Exception):
    """A bad command line: printed as one message, exit status 2, no traceback."""


class RunOptions(NamedTuple):
    """How a run is executed and recorded (not part of the training config)."""
    seed: int = 0
    seeds: int = 1
    seed_batch: Optional[int] = None
    out: str = "runs/run"
    checkpoint_every: int = 5
    quiet: bool = False


def _hidden(text: str):
    try:
        return tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated layer sizes such as 64,64, got {text!r}")


def _add_settings_flags(p: argparse.ArgumentParser) -> None:
    from pgjax.presets import SETTINGS
    g = p.add_argument_group("settings (default: the env's preset; `pgjax list --presets`)")
    for key, (typ, what) in SETTINGS.items():
        flags = [f"--{key.replace('_', '-')}"] + ALIASES.get(key, [])
        if typ is bool:
            g.add_argument(*flags, dest=key, action=argparse.BooleanOptionalAction, default=None,
                           help=what)
        elif typ is tuple:
            g.add_argument(*flags, dest=key, type=_hidden, default=None, metavar="N,N", help=what)
        else:
            g.add_argument(*flags, dest=key, type=typ, default=None, help=what)
    g.add_argument("--steps", dest="total_steps", type=int, default=None,
                   help="env steps per seed; sets num_iterations (rounded up to whole chunks)")


def _add_run_flags(p: argparse.ArgumentParser, demo: bool) -> None:
    p.add_argument("--seed", type=int, default=None, help="base seed; seed i uses fold_in(seed, i) (default 0)")
    p.add_argument("--seeds", type=int, default=None,
                   help=f"seeds, vmapped in one program (default {DEMO['seeds'] if demo else 1})")
    p.add_argument("--seed-batch", type=int, default=None,
                   help="vmap this many seeds at a time, groups one after another (default: all; "
                        "on a CPU, 1 is faster for large --num-envs, see BUILD_NOTES)")
    p.add_argument("--out", default=None,
                   help=f"output dir (default {DEMO['out'] if demo else 'runs/<env>-<method>-<timestamp>'})")
    p.add_argument("--checkpoint-every", type=int, default=5, help="chunks between checkpoints (0 = end only; default 5)")
    p.add_argument("--cache", default=".jax_cache", help="persistent XLA compilation cache dir ('' = off; default .jax_cache)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _overrides(a: argparse.Namespace) -> dict:
    from pgjax.presets import SETTINGS
    return {k: getattr(a, k) for k in SETTINGS if getattr(a, k, None) is not None}


def _load_record(path: str) -> dict:
    if os.path.isdir(path):
        path = os.path.join(path, "config.json")
    try:
        with open(path) as f:
            rec = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise UsageError(f"--config {path}: cannot read a config.json ({e})") from None
    for k in ("env", "method", "settings"):
        if k not in rec:
            raise UsageError(f"--config {path}: not a pgjax config.json (no {k!r})")
    return rec


def build(a: argparse.Namespace):
    """The parsed command line → ``(TrainConfig, RunOptions)``; raises ``UsageError``."""
    from pgjax import presets
    overrides = _overrides(a)
    record = _load_record(a.config) if getattr(a, "config", None) else None
    env = a.env or (record or {}).get("env")
    method = a.method or (record or {}).get("method")
    if env is None:
        raise UsageError("--env is required (or --config DIR/config.json)")
    if method is None:
        method = "gae"
    run_rec = (record or {}).get("run", {})
    if record is not None:
        if (env, method) != (record["env"], record["method"]):
            raise UsageError("--env/--method differ from the --config record; drop them or the record")
        overrides = dict(record["settings"], **overrides)
    try:
        cfg = presets.make_config(env, method, total_steps=a.total_steps, **overrides)
    except presets.ConfigError as e:
        raise UsageError(str(e)) from None
    pick = lambda k, default: getattr(a, k) if getattr(a, k) is not None else run_rec.get(k, default)
    seeds = pick("seeds", 1)
    opts = RunOptions(seed=pick("seed", 0), seeds=seeds,
                      seed_batch=pick("seed_batch", None), out=a.out,
                      checkpoint_every=a.checkpoint_every, quiet=a.quiet)
    if opts.seeds <= 0:
        raise UsageError(f"--seeds must be positive, got {opts.seeds}")
    if opts.seed_batch is not None and (opts.seed_batch <= 0 or opts.seeds % opts.seed_batch):
        raise UsageError(f"--seed-batch must be a positive divisor of --seeds={opts.seeds}, got {opts.seed_batch}")
    if opts.checkpoint_every < 0:
        raise UsageError(f"--checkpoint-every must be >= 0, got {opts.checkpoint_every}")
    if opts.out is None:
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        opts = opts._replace(out=os.path.join("runs", f"{env}-{method}-{stamp}"))
    return cfg, opts


def config_record(cfg, opts: RunOptions) -> dict:
    """What ``config.json`` holds: the recipe the run was built from, how it ran, and the versions."""
    from pgjax import io
    out = os.path.abspath(opts.out)
    return dict(cfg.recipe, run={"seed": opts.seed, "seeds": opts.seeds, "seed_batch": opts.seed_batch},
                versions=io.package_versions(), xla_flags=os.environ.get("XLA_FLAGS", ""),
                argv=sys.argv[1:], rerun=f"pgjax train --config {out}/config.json --out NEW_DIR")


def run(cfg, opts: RunOptions) -> dict:
    """Train ``opts.seeds`` seeds vmapped in one program, chunk by chunk, writing artefacts as it goes."""
    import jax
    import numpy as np
    from tqdm import tqdm

    from pgjax import io
    from pgjax.train import make_parts, seed_keys

    env_name, method = cfg.recipe["env"], cfg.recipe["method"]
    os.makedirs(opts.out, exist_ok=True)
    io.write_json(os.path.join(opts.out, "config.json"), config_record(cfg, opts))

    init, run_chunk = make_parts(cfg)
    keys = seed_keys(opts.seed, opts.seeds)
    hp = cfg.hparams
    v_init = jax.jit(jax.vmap(init, in_axes=(0, None)))
    v_chunk = jax.jit(jax.vmap(run_chunk, in_axes=(0, None)), donate_argnums=0)
    # --seed-batch k: groups of k vmapped seeds, run one after another (one compiled program)
    k = opts.seed_batch or opts.seeds
    t0 = time.perf_counter()
    runners = [v_init(keys[i:i + k], hp) for i in range(0, opts.seeds, k)]
    compiled = v_chunk.lower(runners[0], hp).compile()
    jax.block_until_ready(runners)
    compile_s = time.perf_counter() - t0

    def all_params():
        return jax.tree.map(lambda *xs: np.concatenate(xs), *[jax.device_get(r.params) for r in runners])

    num_chunks = cfg.num_iterations // cfg.eval_every
    steps_per_iter = cfg.num_envs * cfg.num_steps
    steps_per_chunk = steps_per_iter * cfg.eval_every
    iter_chunks, eval_chunks = [], []
    bar = tqdm(total=num_chunks * steps_per_chunk * opts.seeds, unit="step", unit_scale=True,
               desc=f"{env_name}/{method} ×{opts.seeds} seeds", disable=opts.quiet, dynamic_ncols=True)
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
            bar.update(steps_per_chunk * opts.seeds)
            bar.set_postfix(eval=f"{float(np.mean(m['eval_return'])):.1f}",
                            train=f"{float(np.mean(m['iter']['train_return'][:, -1])):.1f}",
                            sps=f"{(c + 1) * steps_per_chunk * opts.seeds / elapsed:,.0f}")
            if opts.checkpoint_every and (c + 1) % opts.checkpoint_every == 0:
                io.save_checkpoint(os.path.join(opts.out, "checkpoint.npz"), all_params())
    except KeyboardInterrupt:
        interrupted = True
        print("\ninterrupted: writing artefacts for the completed chunks", file=sys.stderr)
    bar.close()
    wall_run = time.perf_counter() - t_run
    if not iter_chunks:
        raise UsageError("interrupted before the first chunk finished; nothing to write")
    iters = {k: np.concatenate([ch[k] for ch in iter_chunks], axis=1) for k in iter_chunks[0]}
    evals = np.stack(eval_chunks, axis=1)                    # [S, C, E]
    io.save_checkpoint(os.path.join(opts.out, "checkpoint.npz"), all_params())
    io.write_metrics_csv(os.path.join(opts.out, "metrics.csv"), iters, evals, steps_per_iter,
                         cfg.eval_every)
    io.plot_learning_curve(os.path.join(opts.out, "learning_curve.png"), evals, steps_per_chunk,
                           f"{env_name} · {method} · {opts.seeds} seeds")
    per_seed = evals.mean(-1)                                 # [S, C]
    env_steps = per_seed.shape[1] * steps_per_chunk
    summary = {"eval_return_per_seed": per_seed[:, -1].tolist(),
               "eval_return_mean": float(per_seed[:, -1].mean()),
               "eval_return_std": float(per_seed[:, -1].std()),
               "best_eval_return_mean": float(per_seed.mean(0).max()),
               "wall_s": compile_s + wall_run, "compile_s": compile_s, "run_s": wall_run,
               "env_steps": int(env_steps), "env_steps_all_seeds": int(env_steps * opts.seeds),
               "env_steps_per_s": env_steps * opts.seeds / wall_run, "seeds": opts.seeds,
               "interrupted": interrupted}
    io.write_json(os.path.join(opts.out, "summary.json"), summary)
    return summary


def _print_summary(s: dict, out: str) -> None:
    print(f"eval return (deterministic policy): {s['eval_return_mean']:.1f} ± {s['eval_return_std']:.1f} "
          f"over {s['seeds']} seeds (best mean {s['best_eval_return_mean']:.1f})")
    print(f"env steps: {s['env_steps']:,} per seed, {s['env_steps_per_s']:,.0f} steps/s over all seeds")
    print(f"wall: {s['wall_s']:.1f} s (compile {s['compile_s']:.1f} s + run {s['run_s']:.1f} s)")
    print(f"artefacts: {out}/{{config.json, metrics.csv, summary.json, learning_curve.png}}")


def list_text(presets_too: bool = False) -> str:
    """What ``pgjax list`` prints: the env table, the method table, each env's valid methods."""
    from pgjax import envs, methods, presets
    lines = ["envs:"]
    for name, e in envs.ENVS.items():
        backends = f"; backends: {', '.join(e.backends)}" if e.backends else ""
        policy = e.policy.__name__.removesuffix("_for")
        lines.append(f"  {name:25s} {e.help}\n  {'':25s} actions: {e.action_space}; policy: {policy}{backends}")
    lines.append("methods (--method):")
    for name, m in methods.METHODS.items():
        lines.append(f"  {name:14s} {m.help} — {m.lecture}")
    lines.append("refused pairs:")
    for env in envs.ENVS:
        for name in methods.METHODS:
            why = methods.refusal(name, env)
            if why:
                lines.append(f"  {env} × {name}: {why}")
    if presets_too:
        lines += ["presets:", presets.markdown_table()]
    return "\n".join(lines)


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


def parser() -> argparse.ArgumentParser:
    from pgjax import envs, methods
    p = argparse.ArgumentParser(prog="pgjax", description="Policy-gradient training with pgjax.")
    p.add_argument("--version", action=_VersionAction,
                   help="print the versions of pgjax and of the libraries it uses, and exit")
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train", help="train N seeds vmapped in one jitted program",
                       description="Train N seeds vmapped in one jitted program and write artefacts.")
    t.add_argument("--env", default=None, help=f"environment: {', '.join(envs.ENVS)}")
    t.add_argument("--method", "--estimator", dest="method", default=None,
                   help=f"method (default gae): {', '.join(methods.METHODS)}")
    t.add_argument("--config", default=None, metavar="PATH",
                   help="rebuild a recorded run (DIR or DIR/config.json); flags given override it")
    _add_settings_flags(t)
    _add_run_flags(t, demo=False)
    d = sub.add_parser("demo", help="GAE actor-critic on Brax inverted_pendulum (MJX), 8 seeds",
                       description="GAE actor-critic on Brax inverted_pendulum (MJX backend), "
                                   "8 vmapped seeds, its preset; writes runs/demo.")
    d.add_argument("--steps", dest="total_steps", type=int, default=None,
                   help="env steps per seed (shorten the demo)")
    _add_run_flags(d, demo=True)
    ls = sub.add_parser("list", help="list envs, methods and presets",
                        description="List envs, methods, refused pairs (and presets).")
    ls.add_argument("--presets", action="store_true", help="also print the presets table")
    return p


def main(argv=None) -> int:
    a = parser().parse_args(argv)
    try:
        if a.cmd == "list":
            print(list_text(a.presets))
            return 0
        if a.cmd == "demo":
            from pgjax.presets import SETTINGS
            for k in SETTINGS:
                setattr(a, k, None)
            a.env, a.method, a.config = DEMO["env"], DEMO["method"], None
            a.seeds = DEMO["seeds"] if a.seeds is None else a.seeds
            a.out = a.out or DEMO["out"]
        seeds, batch = a.seeds or 1, a.seed_batch
        if (batch or seeds) > 1:  # before JAX's first computation; see pgjax/xla_cpu.py
            from pgjax.xla_cpu import enable_sweep_hang_workaround
            enable_sweep_hang_workaround()
        cfg, opts = build(a)
        if a.cache:
            import jax
            jax.config.update("jax_compilation_cache_dir", a.cache)
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
        summary = run(cfg, opts)
        _print_summary(summary, opts.out)
        return 0
    except UsageError as e:
        print(f"pgjax: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
