"""``pgjax sweep``: a grid of settings × seeds for one env and one or more methods, vmapped, sharded
over devices and over processes or hosts sharing one directory, resumable, with interval statistics."""
from __future__ import annotations

import datetime
import json
import os
import shutil
import sys

import jax

from pgjax import envs
from pgjax.cli._common import (UsageError, add_cache_flag, add_quiet_flag, add_settings_flags, overrides,
                               set_cache, writable_dir)
from pgjax.registry import methods, presets
from pgjax.runner import io, lock, memory, peers, runs, stats, sweep
from pgjax.runner.xla_cpu import enable_sweep_hang_workaround, multi_device_refusal


def add_parsers(sub) -> None:
    w = sub.add_parser("sweep", help="a grid of settings × seeds, vmapped, sharded, resumable, with statistics",
                       description="Train a grid (or list) of settings × seeds for one env and one or more "
                                   "methods: numeric HParams vmapped together, other settings as separate "
                                   "programs; writes OUT/sweep.json, OUT/runs/*/metrics.csv, OUT/sweep.csv "
                                   "and OUT/figures. Rerun the same command to continue an interrupted sweep.")
    w.add_argument("--env", default=None, help=f"environment: {', '.join(envs.ENVS)}, or a name registered with Brax")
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
    add_settings_flags(w)
    w.add_argument("--out", default=None, help="sweep directory (default runs/sweep-<env>-<timestamp>)")
    w.add_argument("--overwrite", action="store_true", help="replace the sweep already in --out")
    w.add_argument("--checkpoint-every", type=int, default=1, help="chunks between checkpoints (default 1)")
    w.add_argument("--reps", type=int, default=2000, help="bootstrap resamples of the intervals (default 2000)")
    add_cache_flag(w)
    add_quiet_flag(w, "no progress bars")
    g = w.add_argument_group("several processes or hosts sharing OUT (default: $JAX_NUM_PROCESSES, "
                             "$JAX_PROCESS_ID when set)")
    g.add_argument("--num-processes", type=int, default=None, help="processes in the sweep")
    g.add_argument("--process-id", type=int, default=None, help="this process's index, 0 … P-1")
    g.add_argument("--rendezvous-timeout", type=float, default=peers.RENDEZVOUS_TIMEOUT_S, metavar="SECONDS",
                   help=f"how long each process waits for all the others to start "
                        f"(default {peers.RENDEZVOUS_TIMEOUT_S:.0f})")
    w.set_defaults(run=run)


def _processes(a) -> tuple:
    """``(num_processes, process_id)`` from the flags, else the environment variables a
    ``jax.distributed`` launch script sets. The processes meet in ``--out`` (``pgjax.runner.peers``)."""
    env = os.environ
    try:
        n = a.num_processes if a.num_processes is not None else int(env.get("JAX_NUM_PROCESSES", 1))
        i = a.process_id if a.process_id is not None else int(env.get("JAX_PROCESS_ID", 0))
    except ValueError:
        raise UsageError("JAX_NUM_PROCESSES and JAX_PROCESS_ID must be integers") from None
    if n < 1 or not 0 <= i < n:
        raise UsageError(f"--process-id must be in [0, --num-processes) with --num-processes ≥ 1, got {i} of {n}")
    if not a.rendezvous_timeout > 0 or a.rendezvous_timeout == float("inf"):
        raise UsageError(f"--rendezvous-timeout must be a positive number of seconds, got {a.rendezvous_timeout}")
    if n > 1 and not a.out:
        raise UsageError("--num-processes > 1 needs --out: the one directory every process shares")
    return n, i


def sweep_spec(a) -> dict:
    """The sweep the command line (and ``--sweep-file``) asks for, validated: env, methods, points,
    swept names, seeds, seed, fixed settings, steps and batch. Raises ``UsageError``."""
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
        fixed = dict(spec.get("settings", {}), **overrides(a))
        seeds = a.seeds if a.seeds is not None else spec.get("seeds", 4)
        seed = a.seed if a.seed is not None else spec.get("seed", 0)
        steps = a.total_steps if a.total_steps is not None else spec.get("steps")
        if steps is not None and ("num_iterations" in fixed or "num_iterations" in swept):
            raise UsageError("give steps (--steps) or num_iterations, not both: steps sets the iterations")
        plan = sweep.plan(env, methods, points, seeds, seed, steps, **fixed)
        if envs.foreign(plan.env):   # a registered env's door (reset and step traced) before any work
            first = plan.programs[0]
            presets.build(plan.env, first.method, plan.configs[first.configs[0]].settings)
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


def run(a) -> int:
    """``pgjax sweep``: validate, (join the processes), choose batches, train this process's share,
    and on process 0 merge everything into ``sweep.csv`` and figures."""
    enable_sweep_hang_workaround()          # before JAX's first computation
    nproc, pid = _processes(a)
    spec = sweep_spec(a)
    plan = spec["plan"]
    if a.out == "":   # e.g. an unset shell variable: not the default directory, silently
        raise UsageError("--out is empty; give a directory, or leave the flag out for the default")
    out = a.out or os.path.join("runs", f"sweep-{plan.env}-{datetime.datetime.now():%Y%m%d-%H%M%S}")
    record_path = os.path.join(out, "sweep.json")
    _lock_out(out, pid, nproc)
    old = _recorded_sweep(out, record_path, a.overwrite and pid == 0)
    n_runs = len(plan.configs) * plan.seeds
    say = lambda m: print(m, file=sys.stderr, flush=True)
    attempt = peers.rendezvous(out, pid, nproc, a.rendezvous_timeout) if nproc > 1 else None
    try:
        cache_dir = set_cache(a.cache)
        why = multi_device_refusal(plan.env)
        if why:
            raise UsageError(why)
        devices = len(jax.local_devices())
        cfgs = {g.index: presets.build(plan.env, g.method, plan.configs[g.configs[0]].settings) for g in plan.programs}
        _check_memory(plan, cfgs, {g.index: 1 for g in plan.programs})   # one run of each, before any probe
        if old is not None and not a.overwrite:
            batch = {int(k): v for k, v in old["batch"].items()}
        else:
            batch = _sweep_batches(plan, spec["batch"], devices, cache_dir, say)
        _check_memory(plan, cfgs, batch)
        if nproc > 1:                        # every process must cut the same groups: process 0's batches
            if pid == 0:
                peers.hand_over(out, "batch", {str(k): v for k, v in batch.items()}, attempt)
            else:
                batch = {int(k): int(v) for k, v in peers.receive(out, "batch", attempt).items()}
        plan, record = sweep.reconcile(old, plan, spec["swept"], spec["fixed"], batch, out, say,
                                       num_processes=nproc, fixed=spec["fixed"], total_steps=spec["steps"],
                                       versions=io.package_versions(), argv=sys.argv[1:])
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
            peers.barrier(out, "trained", pid, nproc, attempt)
        if pid == 0:
            rows = stats.summarise_sweep(out, record, reps=a.reps)
            _print_sweep(rows, spec["swept"], out)
        return 0
    except runs.RunError as e:
        raise UsageError(str(e)) from None


def _lock_out(out: str, pid: int, nproc: int) -> None:
    """Hold this process's lock on the sweep directory (``pgjax.runner.lock``) before anything in it
    is read or removed: process 0 the directory's own lock, which ``pgjax train`` takes too, process
    i > 0 a lock of its own; process i > 0 is also refused while the directory's own lock is held
    by anything but process 0 of a sweep with the same process count (it would wait for a process 0
    that never comes). The locks are released when the command ends (``cli.command.main``)."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise UsageError(f"--out {out} is a file, not a directory")
    writable_dir("--out", out)
    try:
        if pid > 0:
            first = lock.holder(out)
            if first is not None and (first.get("process"), first.get("num_processes")) != (0, nproc):
                raise lock.LockHeld(f"--out {out}", first, os.path.join(out, lock.LOCK_NAME))
        lock.acquire(out, f"--out {out}" + (f" (process {pid} of {nproc})" if nproc > 1 else ""),
                     name=peers.lock_name(pid),
                     process=pid, num_processes=nproc)
    except lock.LockHeld as e:
        raise UsageError(str(e)) from None


def _recorded_sweep(out: str, record_path: str, overwrite: bool):
    """The ``sweep.json`` already in ``out`` (None: a new sweep), after ``--overwrite`` (process 0)
    removed what an earlier sweep wrote; a file or a ``pgjax train`` run at ``out`` is refused."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise UsageError(f"--out {out} is a file, not a directory")
    old = io.read_json(record_path) if os.path.exists(record_path) else None
    if old is None and runs.holds_run(out):
        raise UsageError(f"--out {out} holds a pgjax train run, not a sweep; choose another --out")
    if overwrite and old is not None:
        for name in ("runs", "figures", "sweep.csv", "sweep.json"):
            path = os.path.join(out, name)
            shutil.rmtree(path) if os.path.isdir(path) else os.path.exists(path) and os.remove(path)
        old = None
    return old


def _check_memory(plan, cfgs, batch) -> None:
    """Refuse in one line a program (config ``cfgs[k]``) whose ``batch[k]`` runs vmapped at once
    cannot fit in this machine's memory (``pgjax.runner.memory``), before anything compiles."""
    for prog in plan.programs:
        try:
            memory.check_fits(cfgs[prog.index], batch[prog.index], lower="num_envs, num_steps or --batch")
        except runs.RunError as e:
            raise UsageError(f"{prog.method} (program {prog.index}): {e}") from None


def _sweep_batches(plan, batch, devices: int, cache_dir: str, say) -> dict:
    """Runs vmapped per group, per program: ``--batch`` as given, or the measured rule (rounded up
    to a multiple of the local devices so that a group splits evenly over them), remembered beside
    the compilation cache ``cache_dir`` ('' off: measured every time)."""
    out = {}
    for prog in plan.programs:
        r = len(prog.configs) * plan.seeds
        if batch == "auto":
            cfg = presets.build(plan.env, prog.method, plan.configs[prog.configs[0]].settings)
            dev = jax.local_devices()[0]
            shape = {k: v for k, v in prog.structure.items() if k not in ("num_iterations", "eval_every")}
            key = f"{plan.env}|{prog.method}|{dev.platform}:{dev.device_kind}|{json.dumps(shape, sort_keys=True)}"
            rule = os.path.join(cache_dir, "batch_rule.json") if cache_dir else None
            # a child process cannot rebuild an env registered in this one: that probe runs here
            probe = sweep.probe_costs if envs.foreign(plan.env) else sweep.probe_costs_isolated
            b, rec = sweep.choose_batch(cfg, r, key, rule, say=say, probe=probe)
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
