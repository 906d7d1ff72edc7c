"""Hyperparameter × seed sweeps as vmapped programs: grids of settings on a run axis.

In memory: a sweep point is a dict of setting -> value. ``expand`` is the one cartesian product
(points from axes, last axis fastest), ``run_axis`` flattens ``HParams`` points × seeds into one run
axis (point-major: run r is point r // S, seed r % S, with seed s's key ``seed_keys(seed, S)[s]`` —
the key ``pgjax train --seeds S`` gives seed s), and ``run_sweep`` trains every run of the axis
with the one driver (``pgjax.runner.driver``), recording in memory.

On disk (``pgjax sweep``): ``plan`` resolves every point of a grid (any setting of
``pgjax.registry.presets.SETTINGS``) for each method before anything compiles, and splits the configs
into *programs*: configs whose non-``HParams`` settings (network sizes, batch shape, backend …)
agree share one compiled program, their numeric ``HParams`` leaves vmapped together with the
seeds. A program's run axis is cut into groups of ``batch`` runs (``choose_batch``: a measured
rule); the (program, group) units are dealt round-robin to the processes of the sweep (``pgjax.runner.peers``)
(one process: all of them), and each process trains its share of a program in one run directory
with ``pgjax.runner.runs.run`` (streamed ``metrics.csv`` rows labelled by config and seed, whole-state
checkpoints, exact resume). ``pgjax.runner.stats.summarise_sweep`` merges the directories into
``sweep.csv`` and figures.
"""
from __future__ import annotations

import dataclasses
import itertools
import json
import os
import queue
import subprocess
import sys
import threading
import time
from typing import Any, Callable, Dict, List, Mapping, NamedTuple, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.agents.train import HParams, TrainConfig, make_stages, seed_keys
from pgjax.registry import presets
from pgjax.registry.presets import SETTINGS, ConfigError
from pgjax.runner import io, runs
from pgjax.runner.driver import Driver, RunState, drive, finite_runs, mask_runs
from pgjax.runner.recorders import History
from pgjax.runner.xla_cpu import warn_if_sweep_may_hang

try:
    import tomllib
except ImportError:   # Python 3.10: sweep files in JSON only
    tomllib = None


def sweep_seeds(train, seed: int, num_seeds: int, hparams: Optional[HParams] = None,
                seed_batch: Optional[int] = None):
    """Run ``train`` for ``num_seeds`` seeds vmapped in one jitted program; leaves gain a leading
    ``[num_seeds]`` axis. Seed i uses ``seed_keys(seed, num_seeds)[i]``, so a single run of that key
    reproduces it.

    ``seed_batch=k`` vmaps k seeds at a time and runs the ``num_seeds / k`` groups one after
    another (same results): on a CPU, MJX's step costs about the same per env from 16 envs up,
    so vmapping the seeds of a large per-seed batch gains nothing. On XLA:CPU call
    ``pgjax.runner.xla_cpu.enable_sweep_hang_workaround()`` before JAX's first computation."""
    if seed_batch is None:
        seed_batch = num_seeds
    if seed_batch <= 0 or num_seeds % seed_batch:
        raise ValueError(f"seed_batch must be a positive divisor of num_seeds={num_seeds}, got {seed_batch}")
    warn_if_sweep_may_hang(seed_batch)
    keys = seed_keys(seed, num_seeds)
    hp = () if hparams is None else (hparams,)
    run = jax.jit(jax.vmap(train, in_axes=(0,) + (None,) * len(hp)))
    groups = [run(keys[i:i + seed_batch], *hp) for i in range(0, num_seeds, seed_batch)]
    if len(groups) == 1:
        return groups[0]
    return jax.tree.map(lambda *xs: jnp.concatenate(xs), *groups)


def run_axis(base: HParams, points: Sequence[Mapping[str, float]], num_seeds: int,
             seed: int = 0) -> Tuple[jax.Array, HParams]:
    """``(keys [P·S, 2], hparams with leaves [P·S])`` for ``points`` (``HParams`` field -> value; a
    point's missing fields: ``base``) × ``num_seeds`` seeds; a name that is not an ``HParams`` field
    is refused (a structural setting needs its own program: ``plan``)."""
    if not points:
        raise ValueError("a sweep needs at least one point")
    unknown = sorted({k for p in points for k in p} - set(HParams._fields))
    if unknown:
        raise ValueError(f"{unknown[0]!r} is not an HParams field; sweepable: {', '.join(HParams._fields)}")
    keys = jnp.tile(seed_keys(seed, num_seeds), (len(points), 1))
    cols = {f: np.repeat(np.asarray([p.get(f, getattr(base, f)) for p in points], np.float32), num_seeds)
            for f in HParams._fields}
    return keys, HParams(**{f: jnp.asarray(v) for f, v in cols.items()})


def run_sweep(config: TrainConfig, keys: jax.Array, hparams: HParams,
              on_chunk: Optional[Callable[[int, dict], None]] = None) -> dict:
    """Train every run of the axis (``keys [R]``, ``hparams`` leaves ``[R]``) with the one driver,
    chunk by chunk, recording in memory (nothing on disk, no signal handling).

    Returns numpy arrays: ``eval_return [C+1, R]`` (mean over eval envs, chunk 0 = before
    training; NaN where the run's params or loss are non-finite — a diverged run scores NaN,
    never a number), ``env_steps [C+1]`` (per run), ``finite [R]`` (params and every metric
    finite throughout), ``iter`` (per-iteration metrics ``[num_iterations, R]``), ``wall_s [C+1]``,
    ``train_s``/``eval_s [C]`` and ``compile_s``/``run_s``. ``on_chunk(c, row)`` is called after
    each chunk with the chunk's ``eval_return [R]`` and ``env_steps``.
    """
    t0 = time.perf_counter()
    driver = Driver(config, keys, hparams)
    state = RunState(config, range(int(keys.shape[0])), {"run": list(range(int(keys.shape[0])))}, masked=True)
    state.diverged = ~finite_runs(driver.params())
    t_initial = time.perf_counter()
    state.initial = np.where(state.diverged, np.nan, driver.evaluate().mean(-1))
    state.compiled(t0, t_initial)     # init + chunk compile + the step-0 evaluation (its compile too)
    history = History(on_chunk)
    drive(driver, state, [history], mask_runs)
    return history.result(state)


# --- sweeps on disk: plan, batching rule, execution -------------------------------------------

class SweepConfig(NamedTuple):
    """One point of a sweep for one method: ``point`` the swept settings as given, ``settings``
    all resolved settings (``presets.resolve``), ``program`` the index of its compiled program."""
    id: int
    method: str
    point: Dict[str, Any]
    settings: Dict[str, Any]
    program: int


class Program(NamedTuple):
    """Configs that share every non-``HParams`` setting: one ``TrainConfig``, one compiled chunk."""
    index: int
    method: str
    structure: Dict[str, Any]
    configs: Tuple[int, ...]


class Plan(NamedTuple):
    env: str
    methods: Tuple[str, ...]
    configs: Tuple[SweepConfig, ...]
    programs: Tuple[Program, ...]
    seeds: int
    seed: int


def parse_grid(items: Sequence[str]) -> Dict[str, list]:
    """``["lr=1e-3,3e-4", "hidden=64x64,32x32"]`` -> ``{"lr": [0.001, 0.0003], "hidden": [[64, 64], [32, 32]]}``.

    Values are typed by ``presets.SETTINGS`` (layer sizes written ``64x64``; booleans
    ``true``/``false``); raises ``presets.ConfigError`` with one line naming the item."""
    axes: Dict[str, list] = {}
    for item in items:
        name, eq, text = item.partition("=")
        name = name.strip().replace("-", "_")
        if not eq or not text:
            raise ConfigError(f"--grid {item!r}: expected NAME=V1,V2,… such as lr=1e-3,3e-4")
        if name not in SETTINGS:
            raise ConfigError(f"--grid {item!r}: unknown setting {name!r}; valid settings: {', '.join(SETTINGS)}")
        if name in axes:
            raise ConfigError(f"--grid: {name} is given twice")
        typ = SETTINGS[name][0]
        vals = []
        for v in text.split(","):
            v = v.strip()
            try:
                if typ is bool:
                    if v.lower() not in ("true", "false"):
                        raise ValueError
                    vals.append(v.lower() == "true")
                elif typ is tuple:
                    vals.append([int(x) for x in v.split("x")])
                elif typ is str:
                    vals.append(v)
                else:
                    vals.append(float(v) if typ is float else int(v))
            except ValueError:
                what = "layer list like 64x64" if typ is tuple else typ.__name__
                raise ConfigError(f"--grid {item!r}: {v!r} is not a {what}") from None
        if len(set(map(json.dumps, vals))) != len(vals):
            raise ConfigError(f"--grid {item!r}: a value is repeated")
        axes[name] = vals
    return axes


def read_sweep_file(path: str) -> Dict[str, Any]:
    """A sweep file (JSON, or TOML on Python ≥ 3.11): ``{"env", "methods" | "method", "grid": {name:
    [values]} | "points": [{name: value}], "seeds", "seed", "settings": {name: value}, "steps", "batch"}``."""
    if path.endswith(".toml") and tomllib is None:
        raise ConfigError(f"--sweep-file {path}: TOML needs Python ≥ 3.11; write it as JSON")
    try:
        with open(path, "rb") as f:
            raw = f.read()
        spec = tomllib.loads(raw.decode()) if path.endswith(".toml") else json.loads(raw)
    except (OSError, ValueError) as e:
        raise ConfigError(f"--sweep-file {path}: cannot read it ({e})") from None
    known = {"env", "method", "methods", "grid", "points", "seeds", "seed", "settings", "steps", "batch"}
    if not isinstance(spec, dict) or set(spec) - known:
        bad = sorted(set(spec) - known) if isinstance(spec, dict) else ["(not a table)"]
        raise ConfigError(f"--sweep-file {path}: unknown key {bad[0]!r}; valid keys: {', '.join(sorted(known))}")
    return spec


def expand(grid_axes: Optional[Mapping[str, Sequence]] = None,
           points: Optional[Sequence[Mapping[str, Any]]] = None) -> List[Dict[str, Any]]:
    """The points of a sweep: the cartesian product of ``grid_axes`` (last axis fastest), or the
    list ``points`` as given, or one empty point (the preset itself)."""
    if grid_axes and points:
        raise ConfigError("give a grid or a list of points, not both")
    if points:
        return [dict(p) for p in points]
    if not grid_axes:
        return [{}]
    for k, vs in grid_axes.items():
        if len(vs) == 0:
            raise ConfigError(f"sweep axis {k!r} has no values")
    names = list(grid_axes)
    return [dict(zip(names, vals)) for vals in itertools.product(*(grid_axes[k] for k in names))]


def plan(env: str, methods: Sequence[str], points: Sequence[Mapping[str, Any]], seeds: int = 1,
         seed: int = 0, total_steps: Optional[int] = None, **fixed) -> Plan:
    """Resolve every (method, point) with ``presets.resolve`` (one-line ``ConfigError`` on the first
    bad one, before anything compiles) and group the configs into programs."""
    if not methods:
        raise ConfigError("a sweep needs at least one method")
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ConfigError(f"seeds must be a positive integer, got {seeds!r}")
    configs, programs, by_structure = [], [], {}
    for method in methods:
        for point in points:
            clash = sorted(set(point) & set(fixed))
            if clash:
                raise ConfigError(f"{clash[0]} is both swept and fixed; give it once")
            try:
                s = presets.resolve(env, method, total_steps, **fixed, **point)
            except ConfigError as e:
                raise ConfigError(f"{method} at {_point_text(point)}: {e}") from None
            structure = {k: v for k, v in presets._jsonable(s).items() if k not in HParams._fields}
            key = (method, json.dumps(structure, sort_keys=True))
            if key not in by_structure:
                by_structure[key] = len(programs)
                programs.append(Program(len(programs), method, structure, ()))
            k = by_structure[key]
            programs[k] = programs[k]._replace(configs=programs[k].configs + (len(configs),))
            configs.append(SweepConfig(len(configs), method, dict(point), s, k))
    return Plan(env, tuple(methods), tuple(configs), tuple(programs), seeds, seed)


def _point_text(point: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in point.items()) or "the preset"


def units(p: Plan, batch: Mapping[int, int]) -> List[Tuple[int, int, int]]:
    """``(program, first run, end run)`` per group: each program's run axis (its configs × seeds,
    config-major) cut into groups of ``batch[program]`` runs, the last possibly smaller."""
    out = []
    for prog in p.programs:
        r, b = len(prog.configs) * p.seeds, batch[prog.index]
        out += [(prog.index, a, min(a + b, r)) for a in range(0, r, b)]
    return out


def share(all_units: Sequence[Tuple[int, int, int]], process_id: int, num_processes: int):
    """This process's units: every ``num_processes``-th, from ``process_id`` (round-robin)."""
    return list(all_units[process_id::num_processes])


def program_axis(p: Plan, prog: Program, spans: Sequence[Tuple[int, int]]):
    """``pgjax.runner.runs.RunAxis`` of the runs ``[a, b)`` of ``prog`` for each span: keys, ``HParams``
    rows and the ``config``/``seed`` labels (run r of the program = config r // S, seed r % S)."""
    keys_all = seed_keys(p.seed, p.seeds)
    members = [r for a, b in spans for r in range(a, b)]
    cfgs = [p.configs[prog.configs[r // p.seeds]] for r in members]
    seeds = [r % p.seeds for r in members]
    hp = HParams(**{f: jnp.asarray(np.asarray([c.settings.get(f, getattr(HParams(), f)) for c in cfgs],
                                              np.float32)) for f in HParams._fields})
    return runs.RunAxis(keys=keys_all[np.asarray(seeds)], hparams=hp,
                        labels={"config": [c.id for c in cfgs], "seed": seeds})


def run_dir(out: str, prog: Program, process_id: int = 0, num_processes: int = 1) -> str:
    """Where a process writes its share of a program: ``OUT/runs/<method>-p<k>[-proc<i>of<P>]``."""
    tail = f"-proc{process_id}of{num_processes}" if num_processes > 1 else ""
    return os.path.join(out, "runs", f"{prog.method}-p{prog.index}{tail}")


# --- the batching rule -------------------------------------------------------------------------

def probe_costs(cfg: TrainConfig, batches: Sequence[int], repeats: int = 2) -> Dict[int, float]:
    """Seconds per run of one training iteration (rollout and update, as ``train_chunk`` runs them)
    of ``b`` runs vmapped together, for each ``b`` of ``batches``: the best of ``repeats`` calls
    after a warm-up call, divided by b. One compile per b (what makes the probe cost tens of
    seconds on MJX; ``choose_batch`` remembers the result)."""
    one = dataclasses.replace(cfg, num_iterations=1, eval_every=1)
    init, train_chunk, _ = make_stages(one)
    out = {}
    for b in batches:
        keys = seed_keys(0, b)
        f_init = jax.jit(jax.vmap(init, in_axes=(0, None)))
        f = jax.jit(jax.vmap(train_chunk, in_axes=(0, None)))
        runner = jax.block_until_ready(f_init(keys, cfg.hparams))
        runner = jax.block_until_ready(f(runner, cfg.hparams)[0])
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            runner = jax.block_until_ready(f(runner, cfg.hparams)[0])
            best = min(best, time.perf_counter() - t0)
        out[b] = best / b
    return out


_PROBE_CHILD = r"""
import json, sys
from pgjax.runner.xla_cpu import enable_sweep_hang_workaround
enable_sweep_hang_workaround()
recipe, batches, cache = json.loads(sys.argv[1]), json.loads(sys.argv[2]), sys.argv[3]
from pgjax.registry import presets
from pgjax.runner import programs
from pgjax.runner import sweep
programs.use_compilation_cache(cache)
cfg = presets.config_from_recipe(recipe)
for b in batches:
    print(json.dumps({str(b): sweep.probe_costs(cfg, [b])[b]}), flush=True)
"""


class ProbeHung(RuntimeError):
    """The batching-rule probe produced nothing within its time limit (and was killed)."""


def probe_costs_isolated(cfg: TrainConfig, batches: Sequence[int], timeout_s: float = 300.0,
                         command: Optional[Sequence[str]] = None) -> Dict[int, float]:
    """``probe_costs`` in a child process that is killed when one batch takes over ``timeout_s``
    (compile included): the seed-vmapped MJX programs have deadlocked XLA:CPU
    (``benchmarks/sweep_hang_repro.py``), a probe once hung 25 minutes, and a hung thread cannot be
    stopped from inside. Needs ``cfg.recipe`` (the child rebuilds the config from it); raises
    ``ProbeHung``."""
    if cfg.recipe is None:
        raise ValueError("probe_costs_isolated needs a config built by pgjax.registry.presets (its recipe)")
    cmd = list(command) if command else [sys.executable, "-c", _PROBE_CHILD]
    cache = jax.config.jax_compilation_cache_dir or ""
    child = subprocess.Popen(cmd + [json.dumps(cfg.recipe), json.dumps(list(batches)), cache],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: "queue.Queue[Optional[str]]" = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in child.stdout] + [lines.put(None)], daemon=True).start()
    err: List[str] = []
    reader = threading.Thread(target=lambda: err.extend(child.stderr), daemon=True)
    reader.start()
    out: Dict[int, float] = {}
    try:
        while len(out) < len(batches):
            try:
                line = lines.get(timeout=timeout_s)
            except queue.Empty:
                raise ProbeHung(f"the batching-rule probe gave no result for batch {batches[len(out)]} "
                                f"within {timeout_s:g} s") from None
            if line is None:
                child.wait()
                reader.join(timeout=10)           # stdout can close before stderr is read through
                raise RuntimeError(f"the batching-rule probe failed (exit {child.returncode}): "
                                   + "".join(err[-5:]).strip()[-500:])
            if line.startswith("{"):
                out.update({int(k): float(v) for k, v in json.loads(line).items()})
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    return out


def batch_from_costs(costs: Mapping[int, float], tolerance: float = 0.05) -> int:
    """The largest probed batch whose per-run cost is within ``tolerance`` of the cheapest: never
    (beyond the tolerance) slower per run than any other probed batch, the unbatched 1 included."""
    best = min(costs.values())
    return max(b for b, c in costs.items() if c <= (1 + tolerance) * best)


def choose_batch(cfg: TrainConfig, num_runs: int, key: str, cache_path: Optional[str] = None,
                 max_probe: int = 16, say: Callable[[str], None] = lambda m: None,
                 probe: Optional[Callable] = None) -> Tuple[int, dict]:
    """``(batch, record)``: how many runs of ``cfg``'s program to vmap together (``batch_from_costs``
    over 1, 4, 16 and ``min(num_runs, max_probe)``), measured once per ``key`` — (env, backend,
    device, program structure) — and remembered in the JSON file ``cache_path``. ``probe``
    (default ``probe_costs``) measures; a ``ProbeHung`` probe gives batch 1, not remembered."""
    probe = probe or probe_costs
    cands = sorted({b for b in (1, 4, 16, 64) if b <= min(num_runs, max_probe)} | {min(num_runs, max_probe)})
    table = {}
    if cache_path and os.path.exists(cache_path):
        try:
            with open(cache_path) as f:
                table = json.load(f)
        except (OSError, ValueError):
            table = {}
    rec = table.get(key)
    if rec is None or not set(map(str, cands)) <= set(rec["seconds_per_run"]):
        say(f"measuring the batching rule for {key} (batches {cands})")
        try:
            costs = probe(cfg, cands)
        except ProbeHung as e:
            say(f"{e}: killed; this program's runs go one at a time (batch 1), nothing remembered")
            return 1, {"seconds_per_run": {}, "hung": str(e)}
        rec = {"seconds_per_run": {str(b): c for b, c in costs.items()}, "measured": time.strftime("%Y-%m-%d %H:%M")}
        if cache_path:
            table[key] = rec
            os.makedirs(os.path.dirname(os.path.abspath(cache_path)), exist_ok=True)
            tmp = cache_path + f".tmp{os.getpid()}"
            with open(tmp, "w") as f:
                json.dump(table, f, indent=1)
            os.replace(tmp, cache_path)
    costs = {int(b): c for b, c in rec["seconds_per_run"].items() if int(b) in cands}
    return batch_from_costs(costs), rec


# --- execution ---------------------------------------------------------------------------------

def plan_record(p: Plan, swept: Sequence[str], batch: Mapping[int, int], **extra) -> dict:
    """What ``sweep.json`` holds: the configs (id, method, swept point, resolved settings, program),
    the programs, the seeds and the batch per program — enough to resume and to merge."""
    return dict(env=p.env, methods=list(p.methods), swept=list(swept), seeds=p.seeds, seed=p.seed,
                configs=[dict(id=c.id, method=c.method, point=presets._jsonable(c.point),
                              settings=presets._jsonable(c.settings),
                              program=c.program) for c in p.configs],
                programs=[dict(index=g.index, method=g.method, structure=g.structure, configs=list(g.configs))
                          for g in p.programs],
                batch={str(k): int(v) for k, v in batch.items()}, **extra)


_SAME_SWEEP_KEYS = ("env", "methods", "seeds", "seed", "configs", "batch", "num_processes")


def sweep_difference(a: Mapping, b: Mapping) -> Optional[str]:
    """The first way two ``sweep.json`` records describe different runs, in a few words (e.g.
    ``"config 0's lr: 0.001 -> 0.0003"``, after a preset changed); None: the same runs."""
    txt = lambda v: json.dumps(v, sort_keys=True)
    for k in _SAME_SWEEP_KEYS:
        x, y = a.get(k), b.get(k)
        if txt(x) == txt(y):
            continue
        if k != "configs":
            return f"{k}: {txt(x)} -> {txt(y)}"
        if len(x or []) != len(y or []):
            return f"{len(x or [])} configs -> {len(y or [])}"
        for cx, cy in zip(x, y):   # the config's own fields (method, point, program), then its settings
            sx, sy = cx.get("settings") or {}, cy.get("settings") or {}
            pairs = [(n, cx.get(n), cy.get(n)) for n in sorted((set(cx) | set(cy)) - {"settings"})]
            for name, u, v in pairs + [(n, sx.get(n), sy.get(n)) for n in sorted(set(sx) | set(sy))]:
                if txt(u) != txt(v):
                    return f"config {cx.get('id')}'s {name}: {txt(u)} -> {txt(v)}"
    return None


def resolved_again(record: Mapping) -> dict:
    """``record`` (a ``sweep.json``) with each config's settings completed by the rules that derive a
    setting added since from the recorded ones (``presets.completed``: ``critic_hidden`` = the
    recorded ``hidden``), so a sweep from before it still continues. Any other setting the record lacks stays
    missing, and so differs: a preset's value today need not be what the sweep ran with."""
    return dict(record, configs=[dict(c, settings=presets.completed(record.get("env"), c.get("method"),
                                                             c.get("settings") or {}))
                                 for c in record.get("configs") or []])


def only_unstated_moved(old: Mapping, new: Mapping, stated: Sequence[str]) -> bool:
    """Whether two ``sweep.json`` records differ only in the values of settings the command did not
    state (``stated``: its fixed and swept settings), i.e. a preset moved since the sweep began. A
    setting ``old`` lacks (pass ``resolved_again(old)``) is not a moved value: its run is unknown."""
    keep = set(stated)
    pairs = list(zip(old.get("configs") or [], new.get("configs") or []))
    if any(set(n.get("settings") or {}) != set(o.get("settings") or {}) for o, n in pairs):
        return False            # a setting one side lacks: not a moved value

    def stated_only(record):
        return dict(record, configs=[dict(c, settings={k: v for k, v in (c.get("settings") or {}).items()
                                                       if k in keep}) for c in record.get("configs") or []])
    return (old.get("total_steps") == new.get("total_steps")
            and sweep_difference(stated_only(old), stated_only(new)) is None)


def plan_from_record(record: Mapping) -> Plan:
    """The ``Plan`` a ``sweep.json`` recorded, each config's settings as recorded (``presets.resolve``
    only checks and types them: every setting is given), so a sweep begun before a preset moved
    finishes as it began."""
    configs = tuple(SweepConfig(int(c["id"]), c["method"], dict(c["point"]),
                                presets.resolve(record["env"], c["method"], **presets.completed(
                                    record["env"], c["method"], c["settings"])), int(c["program"]))
                    for c in record["configs"])
    programs = tuple(Program(int(g["index"]), g["method"], dict(g["structure"]), tuple(g["configs"]))
                     for g in record["programs"])
    return Plan(record["env"], tuple(record["methods"]), configs, programs, int(record["seeds"]),
                int(record["seed"]))


def reconcile(old: Optional[Mapping], p: Plan, swept: Sequence[str], stated: Sequence[str],
              batch: Mapping[int, int], out: str, say: Callable[[str], None], **extra) -> Tuple[Plan, dict]:
    """``(plan, sweep.json record)`` the command runs: its own when ``old`` (the record already in
    ``out``, or None) describes the same runs; the recorded plan when only settings the command did
    not state moved (``stated``: the settings it fixed or swept; a preset changed since the sweep
    began: it finishes as it began, said once);
    ``RunError`` naming the first difference otherwise. ``extra`` goes into the record."""
    record = plan_record(p, swept, batch, **extra)
    if old is None:
        return p, record
    old_now = resolved_again(old)
    moved = sweep_difference(old_now, record)
    if moved and only_unstated_moved(old_now, record, list(stated) + list(swept)):
        say(f"sweep: a preset moved since this sweep began ({moved}); it continues with the "
            "settings sweep.json recorded")
        try:
            p = plan_from_record(old)
        except ConfigError as e:   # a recorded setting no longer applies or validates
            raise runs.RunError(f"--out {out} holds a sweep that no longer rebuilds ({e}); pass --overwrite "
                                "to replace it or choose another --out") from None
        record = plan_record(p, swept, batch, **extra)
        moved = sweep_difference(old_now, record)
    if moved:
        raise runs.RunError(f"--out {out} holds a different sweep ({moved}); pass --overwrite to replace "
                            "it or choose another --out")
    return p, record


def execute(p: Plan, out: str, batch: Mapping[int, int], process_id: int = 0, num_processes: int = 1,
            checkpoint_every: int = 1, quiet: bool = False,
            say: Callable[[str], None] = lambda m: None) -> int:
    """Train this process's share of the sweep, program after program, one run directory each
    (``run_dir``); a finished directory is skipped, an interrupted one resumed exactly. Returns 0,
    or the exit status of an interrupted run (130/143: rerun the same command to continue)."""
    mine = share(units(p, batch), process_id, num_processes)
    for prog in p.programs:
        spans = [(a, b) for k, a, b in mine if k == prog.index]
        if not spans:
            continue
        d = run_dir(out, prog, process_id, num_processes)
        summary = os.path.join(d, "summary.json")
        if os.path.exists(summary) and io.read_json(summary).get("status") == "finished":
            say(f"{os.path.relpath(d, out)}: finished earlier, skipped")
            continue
        resume = os.path.exists(os.path.join(d, "config.json"))   # written last of the two below
        opts = runs.RunOptions(out=d, seed_batch=batch[prog.index], checkpoint_every=checkpoint_every,
                               quiet=quiet, resume=resume)
        runs.prepare_out_dir(opts)
        cfg = presets.build(p.env, prog.method, p.configs[prog.configs[0]].settings)
        axis = program_axis(p, prog, spans)
        if not resume:
            io.write_json(os.path.join(d, "labels.json"), axis.labels)
            io.write_json(os.path.join(d, "config.json"), dict(cfg.recipe, sweep={
                "program": prog.index, "note": "a sweep program: each run's HParams are in ../../sweep.json "
                                               "(config ids per run in labels.json)"}))
        say(f"{os.path.relpath(d, out)}: {len(axis.labels['seed'])} runs ({len(set(axis.labels['config']))} "
            f"configs × seeds), {batch[prog.index]} vmapped at a time" + (" — resuming" if resume else ""))
        _, code = runs.run(cfg, opts, say, axis=axis)
        if code in (runs.EXIT_SIGINT, runs.EXIT_SIGTERM):
            return code
    return 0


__all__ = ["run_axis", "run_sweep", "parse_grid", "plan_record", "sweep_difference",
           "resolved_again", "only_unstated_moved", "plan_from_record", "execute",
           "read_sweep_file", "expand", "plan", "units", "share", "program_axis", "run_dir", "probe_costs",
           "probe_costs_isolated", "ProbeHung", "batch_from_costs", "choose_batch", "SweepConfig", "Program", "Plan"]
