"""The ``pgjax`` command line: ``pgjax train``, ``sweep``, ``demo``, ``eval``, ``list``, ``--version``.

argv → overrides → ``pgjax.presets.make_config``: the CLI holds no defaults and no method or env
names of its own. Its settings flags are generated from ``presets.SETTINGS``, its choices from
``methods.METHODS`` and ``envs.ENVS``. Bad names and values fail before anything compiles, with
one line and exit status 2.
"""
from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import sys
from typing import Optional

import numpy as np

DEMO = dict(env="inverted_pendulum", method="gae", seeds=8, out="runs/demo")

# CLI spellings kept from earlier releases: flag -> setting
ALIASES = {"num_iterations": ["--iterations"], "num_epochs": ["--epochs"],
           "num_minibatches": ["--minibatches"]}


class UsageError(Exception):
    """A bad command line: printed as one message, exit status 2, no traceback."""


def _hidden(text: str):
    try:
        return tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated layer sizes such as 64,64, got {text!r}")


def _add_settings_flags(p: argparse.ArgumentParser) -> None:
    from pgjax.presets import SETTINGS, defaults
    g = p.add_argument_group("settings (default: the env's preset, `pgjax list --presets`; shown: "
                             "the generic preset)")
    generic = defaults("", "gae")   # an env without a preset row: HParams defaults + GENERIC
    for key, (typ, raw) in SETTINGS.items():
        d = generic.get(key)
        shown = (",".join(map(str, d)) if isinstance(d, tuple) else "brax envs: per preset" if key == "backend"
                 else "unset" if d is None else d)
        what = f"{raw} (default: preset; generic {shown})"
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
    p.add_argument("--seed-index", type=int, default=None, metavar="I",
                   help="run only seed I of the --seeds run (its metrics equal that seed's rows)")
    p.add_argument("--seed-batch", type=int, default=None,
                   help="vmap this many seeds at a time, groups one after another (default: all; "
                        "on a CPU, 1 is faster for large --num-envs, see BUILD_NOTES)")
    p.add_argument("--out", default=None,
                   help=f"output dir (default {DEMO['out'] if demo else 'runs/<env>-<method>-<timestamp>'})")
    p.add_argument("--overwrite", action="store_true", help="replace the run already in --out")
    p.add_argument("--checkpoint-every", type=int, default=1,
                   help="chunks between whole-run checkpoints (0 = at the end only; default 1)")
    p.add_argument("--tensorboard", action="store_true",
                   help="also write per-chunk metrics as TensorBoard events (needs tensorboardX)")
    p.add_argument("--cache", default=None,
                   help="persistent XLA compilation cache dir ('' = off; default $PGJAX_CACHE_DIR "
                        "or ~/.cache/pgjax/xla)")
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
    """The parsed command line → ``(TrainConfig, RunOptions)``; raises ``UsageError``.

    Order: settings validated (no env built), then the output directory checked, then the env and
    config built — all before anything compiles."""
    from pgjax import presets, runs
    overrides = _overrides(a)
    if a.total_steps is not None and "num_iterations" in overrides:
        raise UsageError("give --steps or --iterations (num_iterations), not both: --steps sets the iterations")
    resume = getattr(a, "resume", None)
    if resume:
        given = [k for k in ("env", "method", "config", "total_steps", "seed", "seeds", "seed_index",
                             "seed_batch") if getattr(a, k, None) is not None] + list(overrides)
        if given or a.out not in (None, resume) or a.overwrite:
            raise UsageError(f"--resume continues the recorded run as it was; drop --{given[0].replace('_', '-')}"
                             if given else "--resume takes the run directory; drop --out/--overwrite")
        if not os.path.exists(os.path.join(resume, "config.json")):
            raise UsageError(f"--resume {resume}: no config.json there, nothing to resume")
        a.config, a.out = resume, resume
    record = _load_record(a.config) if getattr(a, "config", None) else None
    env = a.env or (record or {}).get("env")
    method = a.method or (record or {}).get("method") or "gae"
    if env is None:
        raise UsageError("--env is required (or --config DIR/config.json)")
    run_rec = (record or {}).get("run", {})
    total_steps = a.total_steps
    if record is not None:
        if (a.env or env, a.method or method) != (record["env"], record["method"]):
            raise UsageError("--env/--method differ from the --config record; drop them or the record")
        overrides = dict(record["settings"], **overrides)
    pick = lambda k, default: getattr(a, k) if getattr(a, k, None) is not None else run_rec.get(k, default)
    seeds = pick("seeds", 1)
    out = a.out or os.path.join("runs", f"{env}-{method}-{datetime.datetime.now():%Y%m%d-%H%M%S}")
    opts = runs.RunOptions(seed=pick("seed", 0), seeds=seeds, seed_index=pick("seed_index", None),
                           seed_batch=pick("seed_batch", None), out=out,
                           checkpoint_every=a.checkpoint_every, quiet=a.quiet, overwrite=a.overwrite,
                           resume=bool(resume), tensorboard=a.tensorboard)
    try:
        settings = presets.resolve(env, method, total_steps, **overrides)
        runs.check_options(opts)
        runs.prepare_out_dir(opts)
        cfg = presets.build(env, method, settings)
    except (presets.ConfigError, runs.RunError) as e:
        raise UsageError(str(e)) from None
    if resume:
        recorded = presets.completed(env, method, _load_record(resume)["settings"])   # an older record
        now = cfg.recipe["settings"]
        moved = sorted(k for k in set(recorded) | set(now) if k not in recorded or recorded[k] != now.get(k))
        if moved:
            k = moved[0]
            raise UsageError(f"--resume {resume}: its config.json does not rebuild the same settings ("
                             + (f"{k}: {recorded[k]!r} -> {now.get(k)!r})" if k in recorded else
                                f"it predates the setting {k}, which it would now take from the preset)"))
    return cfg, opts


def config_record(cfg, opts) -> dict:
    """What ``config.json`` holds: the recipe the run was built from, how it ran, and the versions."""
    from pgjax import io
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


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors as one line (not the whole usage block), exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def parser() -> argparse.ArgumentParser:
    from pgjax import envs, methods
    p = _Parser(prog="pgjax", description="Policy-gradient training with pgjax.")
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
    t.add_argument("--resume", default=None, metavar="DIR",
                   help="continue the run in DIR from its newest checkpoint (identical results)")
    _add_settings_flags(t)
    _add_run_flags(t, demo=False)
    d = sub.add_parser("demo", help="GAE actor-critic on Brax inverted_pendulum (MJX), 8 seeds",
                       description="GAE actor-critic on Brax inverted_pendulum (MJX backend), "
                                   "8 vmapped seeds, its preset; writes runs/demo.")
    d.add_argument("--steps", dest="total_steps", type=int, default=None,
                   help="env steps per seed (shorten the demo)")
    _add_run_flags(d, demo=True)
    e = sub.add_parser("eval", help="evaluate a saved run's params on fresh episodes",
                       description="Evaluate the newest checkpoint of a run directory on fresh episodes "
                                   "(deterministic policy); writes DIR/eval.json.")
    e.add_argument("run_dir", metavar="DIR")
    e.add_argument("--episodes", type=int, default=16, help="episodes per seed (default 16)")
    e.add_argument("--seed", type=int, default=0, help="key of the fresh episodes (default 0)")
    e.add_argument("--html", default=None, metavar="PATH",
                   help="Brax envs: also render one episode of the first seed to PATH (brax.io.html)")
    e.add_argument("--cache", default=None, help="persistent XLA compilation cache dir ('' = off)")
    w = sub.add_parser("sweep", help="a grid of settings × seeds, vmapped, sharded, resumable, with statistics",
                       description="Train a grid (or list) of settings × seeds for one env and one or more "
                                   "methods: numeric HParams vmapped together, other settings as separate "
                                   "programs; writes OUT/sweep.json, OUT/runs/*/metrics.csv, OUT/sweep.csv "
                                   "and OUT/figures. Rerun the same command to continue an interrupted sweep.")
    w.add_argument("--env", default=None, help=f"environment: {', '.join(envs.ENVS)}")
    w.add_argument("--method", "--methods", dest="method", default=None,
                   help=f"method(s), comma-separated, each its own programs (default gae): "
                        f"{', '.join(methods.METHODS)}")
    w.add_argument("--grid", nargs="+", default=None, metavar="NAME=V1,V2",
                   help="swept settings (any setting flag's name; layer sizes as 64x64), cartesian product")
    w.add_argument("--sweep-file", default=None, metavar="PATH",
                   help="a JSON (or TOML) sweep: env, methods, grid or points, seeds, settings, steps, batch")
    w.add_argument("--seeds", type=int, default=None, help="seeds per config (default 4)")
    w.add_argument("--seed", type=int, default=None, help="base seed (default 0): seed s = fold_in(seed, s)")
    w.add_argument("--batch", default=None, metavar="N|auto",
                   help="runs vmapped together per group (default auto: the measured batching rule, "
                        "remembered in the cache directory)")
    _add_settings_flags(w)
    w.add_argument("--out", default=None, help="sweep directory (default runs/sweep-<env>-<timestamp>)")
    w.add_argument("--overwrite", action="store_true", help="replace the sweep already in --out")
    w.add_argument("--checkpoint-every", type=int, default=1, help="chunks between checkpoints (default 1)")
    w.add_argument("--reps", type=int, default=2000, help="bootstrap resamples of the intervals (default 2000)")
    w.add_argument("--cache", default=None, help="persistent XLA compilation cache dir ('' = off)")
    w.add_argument("--quiet", action="store_true", help="no progress bars")
    g = w.add_argument_group("several hosts (jax.distributed; default: $JAX_COORDINATOR_ADDRESS, "
                             "$JAX_NUM_PROCESSES, $JAX_PROCESS_ID when set)")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT", help="address of process 0")
    g.add_argument("--num-processes", type=int, default=None, help="processes in the sweep")
    g.add_argument("--process-id", type=int, default=None, help="this process's index, 0 … P-1")
    dg = sub.add_parser("diagnose", help="bias, variance and cosine of estimators against the exact gradient",
                        description="For each method, estimate the policy gradient from N fresh episodes "
                                    "(M independent batches per N) on an env with an exact gradient and "
                                    "compare with it: per-component bias z-scores, tr Cov, mean cosine, the N "
                                    "for a target cosine. Writes OUT/diagnostics.csv, .json and .png.")
    dg.add_argument("--env", default="tabular", help="env with an exact gradient (default tabular): "
                    + ", ".join(n for n, s in envs.ENVS.items() if s.exact_gradient is not None))
    dg.add_argument("--methods", default="reinforce,reward_to_go,baseline,gae",
                    help="comma-separated methods (default reinforce,reward_to_go,baseline,gae)")
    dg.add_argument("--ns", default="1,4,16,64,256", help="episodes per estimate, ascending (default 1,4,16,64,256)")
    dg.add_argument("--batches", type=int, default=200, help="independent estimates per N (default 200)")
    dg.add_argument("--horizon", type=int, default=None, help="episode length T (default: the env preset's)")
    dg.add_argument("--gamma", type=float, default=1.0,
                    help="discount γ of the objective (default 1); < 1 adds the γᵗ-weighted variants")
    dg.add_argument("--cosine", type=float, default=0.9, help="target cosine for the sample count (default 0.9)")
    dg.add_argument("--seed", type=int, default=0, help="seed of the params and the episodes (default 0)")
    dg.add_argument("--out", default="runs/diagnose", help="output directory (default runs/diagnose)")
    dg.add_argument("--cache", default=None, help="persistent XLA compilation cache dir ('' = off)")
    rp = sub.add_parser("reproduce", help="one small experiment per claim of the lecture, written to OUT/REPORT.md",
                        description="Run one named experiment per claim of the lecture (pgjax.reproduce.CLAIMS) "
                                    "and write OUT/REPORT.md: section, equation, claim, reference, measured "
                                    "value, verdict and the command that reproduces each row.")
    rp.add_argument("--fast", action="store_true", help="fewer samples (the same code)")
    rp.add_argument("--only", default="", metavar="NAMES", help="comma-separated claim names (default: all)")
    rp.add_argument("--out", default="runs/reproduce", help="output directory (default runs/reproduce)")
    rp.add_argument("--cache", default=None, help="persistent XLA compilation cache dir ('' = off)")
    ls = sub.add_parser("list", help="list envs, methods and presets",
                        description="List envs, methods, refused pairs (and presets).")
    ls.add_argument("--presets", action="store_true", help="also print the presets table")
    return p


def _writable_dir(flag: str, path: str) -> None:
    """Create ``path`` and probe a write, else ``UsageError`` naming ``flag`` (before any work)."""
    from pgjax import io
    try:
        io.make_writable_dir(path)
    except OSError as e:
        raise UsageError(f"{flag} {path} is not a writable directory: {e.strerror or e}") from None


def _set_cache(path: Optional[str]) -> str:
    from pgjax.programs import default_cache_dir, use_compilation_cache   # imports jax: not before needed
    where = default_cache_dir() if path is None else path
    if where:
        try:
            _writable_dir("--cache", where)
        except UsageError as e:
            raise UsageError(f"{e}; pass --cache '' to run without the compilation cache") from None
    return use_compilation_cache(path)


def _distributed(a) -> tuple:
    """``(coordinator, num_processes, process_id)`` from the flags, else JAX's environment variables."""
    env = os.environ
    coord = a.coordinator or env.get("JAX_COORDINATOR_ADDRESS")
    try:
        n = a.num_processes if a.num_processes is not None else int(env.get("JAX_NUM_PROCESSES", 1))
        i = a.process_id if a.process_id is not None else int(env.get("JAX_PROCESS_ID", 0))
    except ValueError:
        raise UsageError("JAX_NUM_PROCESSES and JAX_PROCESS_ID must be integers") from None
    if n < 1 or not 0 <= i < n:
        raise UsageError(f"--process-id must be in [0, --num-processes) with --num-processes ≥ 1, got {i} of {n}")
    if n > 1 and not coord:
        raise UsageError("--num-processes > 1 needs --coordinator HOST:PORT (the address of process 0)")
    if coord and n == 1:
        raise UsageError("--coordinator needs --num-processes > 1")
    if coord and (":" not in coord or not coord.rsplit(":", 1)[1].isdigit()):
        raise UsageError(f"--coordinator must be HOST:PORT, got {coord!r}")
    return coord, n, i


def sweep_spec(a) -> dict:
    """The sweep the command line (and ``--sweep-file``) asks for, validated: env, methods, points,
    swept names, seeds, seed, fixed settings, steps and batch. Raises ``UsageError``."""
    from pgjax import presets, sweep
    spec = {}
    try:
        if a.sweep_file:
            if a.grid:
                raise UsageError("give --grid or --sweep-file, not both")
            spec = sweep.read_sweep_file(a.sweep_file)
        env = a.env or spec.get("env")
        if env is None:
            raise UsageError("--env is required (or \"env\" in --sweep-file)")
        methods = (a.method.split(",") if a.method else
                   [spec["method"]] if "method" in spec else list(spec.get("methods", ["gae"])))
        if len(set(methods)) != len(methods):
            raise UsageError(f"--method: a method is repeated in {','.join(methods)}")
        axes = sweep.parse_grid(a.grid) if a.grid else spec.get("grid")
        points = sweep.expand(axes, spec.get("points"))
        swept = list(dict.fromkeys(k for pt in points for k in pt))
        fixed = dict(spec.get("settings", {}), **_overrides(a))
        seeds = a.seeds if a.seeds is not None else spec.get("seeds", 4)
        seed = a.seed if a.seed is not None else spec.get("seed", 0)
        steps = a.total_steps if a.total_steps is not None else spec.get("steps")
        if steps is not None and ("num_iterations" in fixed or "num_iterations" in swept):
            raise UsageError("give steps (--steps) or num_iterations, not both: steps sets the iterations")
        plan = sweep.plan(env, methods, points, seeds, seed, steps, **fixed)
    except presets.ConfigError as e:
        raise UsageError(str(e)) from None
    batch = a.batch if a.batch is not None else spec.get("batch", "auto")
    if batch != "auto":
        try:
            batch = int(batch)
        except (TypeError, ValueError):
            raise UsageError(f"--batch must be a positive integer or auto, got {batch!r}") from None
        if batch < 1:
            raise UsageError(f"--batch must be a positive integer or auto, got {batch}")
    if a.checkpoint_every < 0 or a.reps < 100:
        raise UsageError("--checkpoint-every must be ≥ 0 and --reps ≥ 100")
    return dict(plan=plan, swept=swept, batch=batch, fixed=fixed, steps=steps)


def sweep_command(a) -> int:
    """``pgjax sweep``: validate, (join the processes), choose batches, train this process's share,
    and on process 0 merge everything into ``sweep.csv`` and figures."""
    from pgjax import io, presets, runs, sweep
    from pgjax.xla_cpu import enable_sweep_hang_workaround
    enable_sweep_hang_workaround()          # before JAX's first computation
    coord, nproc, pid = _distributed(a)
    spec = sweep_spec(a)
    plan = spec["plan"]
    out = a.out or os.path.join("runs", f"sweep-{plan.env}-{datetime.datetime.now():%Y%m%d-%H%M%S}")
    record_path = os.path.join(out, "sweep.json")
    if os.path.exists(out) and not os.path.isdir(out):
        raise UsageError(f"--out {out} is a file, not a directory")
    old = io.read_json(record_path) if os.path.exists(record_path) else None
    if old is None and runs.holds_run(out):
        raise UsageError(f"--out {out} holds a pgjax train run, not a sweep; choose another --out")
    if a.overwrite and old is not None and pid == 0:
        import shutil
        for name in ("runs", "figures", "sweep.csv", "sweep.json"):
            path = os.path.join(out, name)
            shutil.rmtree(path) if os.path.isdir(path) else os.path.exists(path) and os.remove(path)
        old = None
    n_runs = len(plan.configs) * plan.seeds
    say = lambda m: print(m, file=sys.stderr, flush=True)
    _writable_dir("--out", out)
    if nproc > 1:
        import jax
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(coord, num_processes=nproc, process_id=pid)
    try:
        cache_dir = _set_cache(a.cache)
        import jax
        from pgjax.xla_cpu import multi_device_refusal
        why = multi_device_refusal(plan.env)
        if why:
            raise UsageError(why)
        devices = len(jax.local_devices())
        if old is not None and not a.overwrite:
            batch = {int(k): v for k, v in old["batch"].items()}
        else:
            batch = _sweep_batches(plan, spec["batch"], devices, cache_dir, say)
        if nproc > 1:                        # every process must cut the same groups: process 0's batches
            from jax.experimental import multihost_utils
            vec = multihost_utils.broadcast_one_to_all(np.asarray([batch[g.index] for g in plan.programs]))
            batch = {g.index: int(v) for g, v in zip(plan.programs, vec)}
        record = sweep.plan_record(plan, spec["swept"], batch, num_processes=nproc, fixed=spec["fixed"],
                                   total_steps=spec["steps"], versions=io.package_versions(), argv=sys.argv[1:])
        old_now = None if old is None else sweep.resolved_again(old)
        moved = None if old is None else sweep.sweep_difference(old_now, record)
        if moved and sweep.only_unstated_moved(old_now, record, list(spec["fixed"]) + list(spec["swept"])):
            say(f"sweep: a preset moved since this sweep began ({moved}); it continues with the "
                "settings sweep.json recorded")
            try:
                plan = sweep.plan_from_record(old)
            except presets.ConfigError as e:   # a recorded setting no longer applies or validates
                raise UsageError(f"--out {out} holds a sweep that no longer rebuilds ({e}); pass --overwrite "
                                 "to replace it or choose another --out") from None
            record = sweep.plan_record(plan, spec["swept"], batch, num_processes=nproc, fixed=spec["fixed"],
                                       total_steps=spec["steps"], versions=io.package_versions(),
                                       argv=sys.argv[1:])
            moved = sweep.sweep_difference(old_now, record)
        if moved:   # what the command states differs from the recorded sweep
            raise UsageError(f"--out {out} holds a different sweep ({moved}); pass --overwrite to replace "
                             "it or choose another --out")
        if pid == 0 and old is None:
            io.write_json(record_path, record)
        say(f"sweep: {len(plan.configs)} configs × {plan.seeds} seeds = {n_runs} runs in {len(plan.programs)} "
            f"program(s); batches {dict(batch)}; {devices} local device(s)"
            + (f"; process {pid} of {nproc}" if nproc > 1 else ""))
        code = sweep.execute(plan, out, batch, pid, nproc, a.checkpoint_every, a.quiet, say)
        if code:
            say(f"pgjax: sweep interrupted; rerun the same command to continue ({out})")
            return code
        if nproc > 1:
            _barrier("pgjax-sweep-trained")
        if pid == 0:
            from pgjax import stats
            rows = stats.summarise_sweep(out, record, reps=a.reps)
            _print_sweep(rows, spec["swept"], out)
        if nproc > 1:
            jax.distributed.shutdown()
        return 0
    except runs.RunError as e:
        raise UsageError(str(e)) from None


def _barrier(name: str, timeout_s: float = 7 * 24 * 3600.0) -> None:
    """Wait until every process of ``jax.distributed`` arrives: the coordination service's barrier
    with an explicit (a week's) timeout — the processes' shares may take very different times —
    else a gloo collective (``multihost_utils.sync_global_devices``)."""
    from jax._src import distributed   # private: the client is not exported; guarded
    client = getattr(distributed.global_state, "client", None)
    if client is not None and hasattr(client, "wait_at_barrier"):
        client.wait_at_barrier(name, int(timeout_s * 1000))
    else:
        from jax.experimental import multihost_utils
        multihost_utils.sync_global_devices(name)


def _sweep_batches(plan, batch, devices: int, cache_dir: str, say) -> dict:
    """Runs vmapped per group, per program: ``--batch`` as given, or the measured rule (rounded up
    to a multiple of the local devices so that a group splits evenly over them), remembered beside
    the compilation cache ``cache_dir`` ('' off: measured every time)."""
    from pgjax import presets, sweep
    out = {}
    for prog in plan.programs:
        r = len(prog.configs) * plan.seeds
        if batch == "auto":
            cfg = presets.build(plan.env, prog.method, plan.configs[prog.configs[0]].settings)
            import jax
            dev = jax.local_devices()[0]
            shape = {k: v for k, v in prog.structure.items() if k not in ("num_iterations", "eval_every")}
            key = f"{plan.env}|{prog.method}|{dev.platform}:{dev.device_kind}|{json.dumps(shape, sort_keys=True)}"
            rule = os.path.join(cache_dir, "batch_rule.json") if cache_dir else None
            b, rec = sweep.choose_batch(cfg, r, key, rule, say=say, probe=sweep.probe_costs_isolated)
            say(f"batching rule for program {prog.index} ({key}): seconds per run "
                + ", ".join(f"{k}: {v:.3g}" for k, v in rec["seconds_per_run"].items()) + f" -> {b}")
        else:
            b = batch
        if devices > 1:
            b = min(-(-b // devices) * devices, max(devices, -(-r // devices) * devices))
        out[prog.index] = max(1, min(b, r))
    return out


def _print_sweep(rows, swept, out: str) -> None:
    f = lambda v: "nan" if v != v else f"{v:.1f}"
    best = sorted(rows, key=lambda r: -r["final_iqm"] if r["final_iqm"] == r["final_iqm"] else float("inf"))
    print(f"{len(rows)} configs; final eval return IQM [95% CI] over seeds, best first:")
    for r in best[:10]:
        pt = ", ".join(f"{k}={r[k]}" for k in swept) or "preset"
        div = f"  ({r['seeds'] - r['finite_seeds']} diverged)" if r["finite_seeds"] < r["seeds"] else ""
        print(f"  {r['method']:10s} {pt:40s} {f(r['final_iqm'])} [{f(r['final_iqm_lo'])}, {f(r['final_iqm_hi'])}]{div}")
    print(f"artefacts: {out}/{{sweep.json, sweep.csv, figures/, runs/*/metrics.csv}}")


def _int_list(flag: str, text: str) -> list:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{flag} must be comma-separated integers, got {text!r}") from None


def diagnose_command(a) -> int:
    """``pgjax diagnose``: rows streamed to OUT/diagnostics.csv as each (method, N) finishes."""
    from pgjax import diagnostics, io, runs, stats
    names = [m.strip() for m in a.methods.split(",") if m.strip()]
    ns = _int_list("--ns", a.ns)
    if not 0 < a.cosine < 1:
        raise UsageError(f"--cosine must be in (0, 1), got {a.cosine}")
    try:
        diagnostics.check_request(a.env, names, ns, a.batches, a.horizon, a.gamma)
    except (diagnostics.DiagnosticsError, ValueError) as e:
        raise UsageError(str(e)) from None
    _writable_dir("--out", a.out)
    _set_cache(a.cache)
    done = []
    print(f"{'method':24s} {'N':>5s} {'max|z|':>7s} {'tr Cov':>10s} {'N·trCov':>10s} {'cos':>6s}", flush=True)

    def progress(row):
        done.append(row)
        stats.write_csv(os.path.join(a.out, "diagnostics.csv"), done)
        print(f"{diagnostics.label(row):24s} {row['N']:5d} {row['bias_max_z']:7.2f} {row['var_trace']:10.4g} "
              f"{row['n_var_trace']:10.4g} {row['cosine']:6.3f}", flush=True)
    try:
        rows = diagnostics.diagnose(a.env, names, ns, a.batches, a.horizon, a.gamma, a.seed, a.cosine,
                                    progress=progress)
    except KeyboardInterrupt:
        print(f"pgjax: interrupted; {len(done)} finished rows in {a.out}/diagnostics.csv", file=sys.stderr)
        return runs.EXIT_SIGINT
    stats.write_csv(os.path.join(a.out, "diagnostics.csv"), rows)
    record = dict(env=a.env, methods=names, ns=ns, batches=a.batches, horizon=a.horizon, gamma=a.gamma,
                  seed=a.seed, cosine_target=a.cosine, rows=rows, versions=io.package_versions())
    io.write_json(os.path.join(a.out, "diagnostics.json"), record)
    diagnostics.plot(rows, os.path.join(a.out, "diagnostics.png"),
                     f"{a.env}: estimators against the exact ∇J (γ = {a.gamma}, {a.batches} estimates per N)")
    print(f"N for mean cosine ≥ {a.cosine}: " + ", ".join(
        f"{diagnostics.label(r)} " + (f"{r['n_for_cosine']:.3g}" if math.isfinite(r["n_for_cosine"])
                                      else f"> {ns[-1]}") for r in rows if r["N"] == ns[-1]))
    flagged = [f"{diagnostics.label(r)} at N={r['N']}" for r in rows if not r["unbiased"]]
    print("bias beyond the Bonferroni bound: " + (", ".join(flagged) or "none"))
    print(f"artefacts: {a.out}/{{diagnostics.csv, diagnostics.json, diagnostics.png}}")
    return 0


def reproduce_command(a) -> int:
    """``pgjax reproduce``: REPORT.md rewritten after every claim (an interrupted run keeps its rows)."""
    from pgjax import io, reproduce, runs
    try:
        names = reproduce.check_only([n.strip() for n in a.only.split(",") if n.strip()])
    except ValueError as e:
        raise UsageError(str(e)) from None
    _writable_dir("--out", a.out)
    _set_cache(a.cache)
    v = io.package_versions()
    header = (f"Written by `pgjax reproduce{' --fast' if a.fast else ''}` "
              f"(pgjax {v.get('pgjax')}, jax {v.get('jax')}). "
              "Verdicts: **holds**; **does not hold**; **erratum** — the lecture's statement as printed is "
              "wrong and the row says what is measured instead.")
    done = []

    def finished(results):            # after every claim: the report so far
        done[:] = results
        reproduce.write(a.out, results, a.fast, header)
    try:
        reproduce.run(names, a.fast, out=a.out, progress=lambda line: print(line, flush=True),
                      on_result=finished)
    except KeyboardInterrupt:
        print(f"pgjax: interrupted; {len(done)} finished rows in {a.out}/REPORT.md", file=sys.stderr)
        return runs.EXIT_SIGINT
    bad = [r["name"] for r in done if r["verdict"] in ("error", reproduce.FAILS)]
    print(f"report: {a.out}/REPORT.md; "
          + (f"not holding or failed: {', '.join(bad)}" if bad else "every claim checked"))
    return 1 if any(r["verdict"] == "error" for r in done) else 0


def main(argv=None) -> int:
    a = parser().parse_args(argv)
    from pgjax import io, runs
    try:
        if a.cmd == "list":
            print(list_text(a.presets))
            return 0
        if a.cmd == "eval":
            if a.episodes < 1:
                raise UsageError(f"--episodes must be positive, got {a.episodes}")
            if not os.path.exists(os.path.join(a.run_dir, "config.json")):
                raise UsageError(f"{a.run_dir} holds no run (no config.json)")
            if "sweep" in io.read_json(os.path.join(a.run_dir, "config.json")):
                raise UsageError(f"{a.run_dir} is a program directory of a pgjax sweep (its runs have "
                                 "different settings); pgjax eval takes a pgjax train run")
            if io.latest_step(a.run_dir) is None:
                raise UsageError(f"{a.run_dir} has no checkpoint to evaluate")
            if a.html:
                if os.path.isdir(a.html):
                    raise UsageError(f"--html {a.html} is a directory; give the file to write")
                _writable_dir("--html's folder", os.path.dirname(os.path.abspath(a.html)))
            _set_cache(a.cache)
            r = runs.evaluate_run(a.run_dir, a.episodes, a.seed, a.html)
            print(f"return over {a.episodes} fresh episodes per seed: {r['return_mean']:.1f} "
                  f"(seeds: {', '.join(f'{v:.1f}' for v in r['return_per_seed'])}); {a.run_dir}/eval.json")
            return 0 if r["finite"] else runs.EXIT_DIVERGED
        if a.cmd == "sweep":
            return sweep_command(a)
        if a.cmd == "diagnose":
            return diagnose_command(a)
        if a.cmd == "reproduce":
            return reproduce_command(a)
        if a.cmd == "demo":
            from pgjax.presets import SETTINGS
            for k in SETTINGS:
                setattr(a, k, None)
            a.env, a.method, a.config, a.resume = DEMO["env"], DEMO["method"], None, None
            a.seeds = DEMO["seeds"] if a.seeds is None else a.seeds
            a.out = a.out or DEMO["out"]
        run = {}        # a recorded run: its seeds decide, as they did when it first ran
        path = a.resume or a.config
        if path and os.path.exists(os.path.join(path, "config.json") if os.path.isdir(path) else path):
            run = _load_record(path).get("run") or {}
        pick = lambda k: getattr(a, k) if getattr(a, k, None) is not None else run.get(k)
        seeds = 1 if pick("seed_index") is not None else (pick("seeds") or 1)
        if (pick("seed_batch") or seeds) > 1:  # before JAX's first computation
            from pgjax.xla_cpu import enable_sweep_hang_workaround
            enable_sweep_hang_workaround()
        cfg, opts = build(a)
        per_seed = cfg.num_iterations * cfg.num_envs * cfg.num_steps
        if a.total_steps is not None and per_seed != a.total_steps and not a.quiet:
            print(f"pgjax: --steps {a.total_steps:,} runs {per_seed:,} env steps per seed (whole chunks of "
                  f"eval_every × num_envs × num_steps = {cfg.eval_every * cfg.num_envs * cfg.num_steps:,})",
                  file=sys.stderr)
        from pgjax.xla_cpu import multi_device_refusal
        why = multi_device_refusal(cfg.recipe["env"])
        if why:
            raise UsageError(why)
        io.write_json(os.path.join(opts.out, "config.json"), config_record(cfg, opts))
        _set_cache(a.cache)
        summary, code = runs.run(cfg, opts)
        if summary is not None:
            _print_summary(summary, opts.out)
        return code
    except (UsageError, runs.RunError) as e:
        print(f"pgjax: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pgjax: interrupted before training started", file=sys.stderr)
        return runs.EXIT_SIGINT


def console() -> None:
    """The ``pgjax`` command: ``main()``'s exit code; after a signal, exit without interpreter teardown
    (a Ctrl-C during an XLA compile had the teardown crash with SIGSEGV, rc −11, after the run's
    one-line message)."""
    from pgjax import runs
    code = main()
    if code in (runs.EXIT_SIGINT, runs.EXIT_SIGTERM):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    console()
