"""``pgjax train`` and ``pgjax demo``: build a run from the command line (or a recorded
``config.json``), then hand it to the driver."""
from __future__ import annotations

import argparse
import datetime
import os
import sys

from pgjax import envs
from pgjax.cli._common import (UsageError, add_cache_flag, add_quiet_flag, add_settings_flags, load_record,
                               overrides, record_path, set_cache)
from pgjax.registry import methods, presets
from pgjax.registry.presets import SETTINGS
from pgjax.runner import io, memory, runs, xla_cpu
from pgjax.runner.xla_cpu import multi_device_refusal

DEMO = dict(env="inverted_pendulum", method="gae", seeds=8, out="runs/demo")


def _add_run_flags(p: argparse.ArgumentParser, demo: bool) -> None:
    p.add_argument("--seed", type=int, default=None, help="base seed; seed i uses fold_in(seed, i) (default 0)")
    p.add_argument("--seeds", type=int, default=None,
                   help=f"seeds, vmapped in one program (default {DEMO['seeds'] if demo else 1})")
    p.add_argument("--seed-index", type=int, default=None, metavar="I",
                   help="run only seed I of the --seeds run (its metrics equal that seed's rows)")
    p.add_argument("--seed-batch", type=int, default=None,
                   help="vmap this many seeds at a time, groups one after another (default: all; "
                        "on a CPU, 1 is faster for large --num-envs)")
    p.add_argument("--out", default=None,
                   help=f"output dir (default {DEMO['out'] if demo else 'runs/<env>-<method>-<timestamp>'})")
    p.add_argument("--overwrite", action="store_true", help="replace the run already in --out")
    p.add_argument("--checkpoint-every", type=int, default=1,
                   help="chunks between whole-run checkpoints (0 = at the end only; default 1)")
    p.add_argument("--tensorboard", action="store_true",
                   help="also write per-chunk metrics as TensorBoard events (needs tensorboardX)")
    add_cache_flag(p)
    add_quiet_flag(p)


def add_parsers(sub) -> None:
    t = sub.add_parser("train", help="train N seeds vmapped in one jitted program",
                       description="Train N seeds vmapped in one jitted program and write artefacts.")
    t.add_argument("--env", default=None, help=f"environment: {', '.join(envs.ENVS)}, or a name registered with Brax")
    t.add_argument("--method", "--estimator", dest="method", default=None,
                   help=f"method (default gae): {', '.join(methods.METHODS)}")
    t.add_argument("--config", default=None, metavar="PATH",
                   help="rebuild a recorded run (DIR or DIR/config.json); flags given override it")
    t.add_argument("--resume", default=None, metavar="DIR",
                   help="continue the run in DIR from its newest checkpoint (identical results)")
    add_settings_flags(t)
    _add_run_flags(t, demo=False)
    t.set_defaults(run=run)
    d = sub.add_parser("demo", help="GAE actor-critic on Brax inverted_pendulum (MJX), 8 seeds",
                       description="GAE actor-critic on Brax inverted_pendulum (MJX backend), "
                                   "8 vmapped seeds, its preset; writes runs/demo.")
    d.add_argument("--steps", dest="total_steps", type=int, default=None,
                   help="env steps per seed (shorten the demo)")
    _add_run_flags(d, demo=True)
    # the demo is `pgjax train` with these values: no setting flags, the env's preset
    d.set_defaults(run=run, env=DEMO["env"], method=DEMO["method"], config=None, resume=None,
                   demo_seeds=DEMO["seeds"], demo_out=DEMO["out"], **{k: None for k in SETTINGS})


def build(a: argparse.Namespace, record=None):
    """The parsed command line (and the recorded ``config.json``, if any) → ``(TrainConfig, RunOptions)``;
    raises ``UsageError``.

    Order: settings validated (no env built), then the output directory checked, then the env and
    config built — all before anything compiles. ``record`` None: the one ``--resume``/``--config`` names."""
    record = _record(a) if record is None else record
    stated = overrides(a)
    if a.total_steps is not None and "num_iterations" in stated:
        raise UsageError("give --steps or --iterations (num_iterations), not both: --steps sets the iterations")
    resume = getattr(a, "resume", None)
    env = a.env or (record or {}).get("env")
    method = a.method or (record or {}).get("method") or "gae"
    if env is None:
        raise UsageError("--env is required (or --config DIR/config.json)")
    run_rec = (record or {}).get("run", {})
    if record is not None:
        try:   # the record alone first: a bad value in it is named with its file, not as a flag's
            presets.resolve(record["env"], record["method"], None, **record["settings"])
        except presets.ConfigError as e:
            flag = "--resume" if resume else "--config"
            raise UsageError(f"{flag} {record_path(resume or a.config)}: {e}") from None
        if (env, method) != (record["env"], record["method"]):
            raise UsageError("--env/--method differ from the --config record; drop them or the record")
        stated = dict(record["settings"], **stated)
    pick = lambda k, default: getattr(a, k) if getattr(a, k, None) is not None else run_rec.get(k, default)
    if a.out == "":   # e.g. an unset shell variable: not the default directory, silently
        raise UsageError("--out is empty; give a directory, or leave the flag out for the default")
    out = a.out or os.path.join("runs", f"{env}-{method}-{datetime.datetime.now():%Y%m%d-%H%M%S}")
    opts = runs.RunOptions(seed=pick("seed", 0), seeds=pick("seeds", getattr(a, "demo_seeds", 1)),
                           seed_index=pick("seed_index", None), seed_batch=pick("seed_batch", None), out=out,
                           checkpoint_every=a.checkpoint_every, quiet=a.quiet, overwrite=a.overwrite,
                           resume=bool(resume), tensorboard=a.tensorboard)
    try:
        settings = presets.resolve(env, method, a.total_steps, **stated)
        runs.check_options(opts)
        runs.prepare_out_dir(opts)
        cfg = presets.build(env, method, settings)
        memory.check_fits(cfg, opts.seed_batch or len(runs.seed_ids(opts)))
    except (presets.ConfigError, runs.RunError) as e:
        raise UsageError(str(e)) from None
    if resume:
        recorded = presets.completed(env, method, record["settings"])   # an older record
        now = cfg.recipe["settings"]
        moved = sorted(k for k in set(recorded) | set(now) if k not in recorded or recorded[k] != now.get(k))
        if moved:
            k = moved[0]
            raise UsageError(f"--resume {resume}: its config.json does not rebuild the same settings ("
                             + (f"{k}: {recorded[k]!r} -> {now.get(k)!r})" if k in recorded else
                                f"it predates the setting {k}, which it would now take from the preset)"))
    return cfg, opts


def _record(a: argparse.Namespace):
    """The recorded ``config.json`` that ``--resume`` or ``--config`` names (read once), or None."""
    resume = getattr(a, "resume", None)
    if resume:
        given = [k for k in ("env", "method", "config", "total_steps", "seed", "seeds", "seed_index",
                             "seed_batch") if getattr(a, k, None) is not None] + list(overrides(a))
        if given or a.out not in (None, resume) or a.overwrite:
            raise UsageError(f"--resume continues the recorded run as it was; drop --{given[0].replace('_', '-')}"
                             if given else "--resume takes the run directory; drop --out/--overwrite")
        if not os.path.exists(os.path.join(resume, "config.json")):
            raise UsageError(f"--resume {resume}: no config.json there, nothing to resume")
        a.out = resume
        return load_record(resume, "--resume")
    return load_record(a.config) if getattr(a, "config", None) else None


def config_record(cfg, opts) -> dict:
    """What ``config.json`` holds: the recipe the run was built from, how it ran, and the versions."""
    out = os.path.abspath(opts.out)
    return dict(cfg.recipe, run={"seed": opts.seed, "seeds": opts.seeds, "seed_index": opts.seed_index,
                                 "seed_batch": opts.seed_batch},
                versions=io.package_versions(), xla_flags=os.environ.get("XLA_FLAGS", ""),
                argv=sys.argv[1:], rerun=f"pgjax train --config {out}/config.json --out NEW_DIR",
                resume=f"pgjax train --resume {out}")


def _print_summary(s: dict, out: str) -> None:
    f = lambda v: "nan" if v is None or v != v else f"{v:.1f}"
    print(f"status: {s['status']}; eval return (deterministic policy): {f(s['eval_return_mean'])} ± "
          f"{f(s['eval_return_std'])} over {len(s['seeds'])} seeds (best mean {f(s['best_eval_return_mean'])})")
    print(f"env steps: {s['env_steps']:,} per seed, {s['env_steps_per_s']:,.0f} steps/s over all seeds")
    print(f"wall: {s['wall_s']:.1f} s (compile {s['compile_s']:.1f} s + run {s['run_s']:.1f} s)")
    print(f"artefacts: {out}/{{config.json, metrics.csv, summary.json, learning_curve.png, checkpoints/}}")


def run(a: argparse.Namespace) -> int:
    """``pgjax train`` / ``pgjax demo``: validate, record ``config.json``, run the driver."""
    if getattr(a, "demo_out", None):
        a.out = a.out or a.demo_out
    record = _record(a)
    run_rec = (record or {}).get("run") or {}   # a recorded run: its seeds decide, as they did when it first ran
    pick = lambda k: getattr(a, k) if getattr(a, k, None) is not None else run_rec.get(k)
    seeds = 1 if pick("seed_index") is not None else (pick("seeds") or getattr(a, "demo_seeds", 1))
    if (pick("seed_batch") or seeds) > 1:  # before JAX's first computation
        xla_cpu.enable_sweep_hang_workaround()   # through the module: tests replace it there
    cfg, opts = build(a, record)
    per_seed = cfg.num_iterations * cfg.num_envs * cfg.num_steps
    if a.total_steps is not None and per_seed != a.total_steps and not a.quiet:
        print(f"pgjax: --steps {a.total_steps:,} runs {per_seed:,} env steps per seed (whole chunks of "
              f"eval_every × num_envs × num_steps = {cfg.eval_every * cfg.num_envs * cfg.num_steps:,})",
              file=sys.stderr)
    why = multi_device_refusal(cfg.recipe["env"])
    if why:
        raise UsageError(why)
    io.write_json(os.path.join(opts.out, "config.json"), config_record(cfg, opts))
    set_cache(a.cache)
    try:
        summary, code = runs.run(cfg, opts)
    except io.WriteFailed as e:
        e.hint = f"continue with: pgjax train --resume {opts.out}"
        raise
    if summary is not None:
        _print_summary(summary, opts.out)
    return code
