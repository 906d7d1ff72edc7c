"""pgjax's PPO beside each suite's peer, seed by seed: DM Control vs Brax's PPO, gymnax vs rejax's PPO.

Per task, on this machine, one process after the other, each side with its own published settings
and the same env-step budget, eval interval and eval (deterministic policy, ``EVAL_ENVS`` fresh
episodes, undiscounted return):
  * pgjax: ``pgjax.registry.presets.make_config(task, "ppo", total_steps=budget)`` — what
    ``pgjax train --env TASK --method ppo`` runs — with ``EVAL_ENVS`` eval envs and ten evals per
    run (DM Control: ``DM_CONTROL_BUDGET`` env steps, not the preset's 998,400); each seed is its
    own run (``pgjax.runner.sweep.run_sweep`` over key ``seed_keys(0, S)[s]``, as ``pgjax train
    --seeds S`` trains it), training and eval timed apart;
  * DM Control (MuJoCo Playground): Brax's ``ppo.train`` in ``benchmarks/.venv-brax``
    (``playground_ppo_worker.py``) with Playground's published settings,
    ``dm_control_suite_params.brax_ppo_config(task)``, read in that venv, scaled to the CPU the way
    pgjax's DM Control preset is (``DM_CONTROL_SCALE``: 64 envs, each unrolled 30 steps once per
    update, 4 minibatches, 10 evals), both sides ``DM_CONTROL_BUDGET`` env steps;
  * gymnax: rejax 0.1.3's PPO in ``benchmarks/.venv-rejax`` (``rejax_ppo_worker.py``) with rejax's
    published configs (``REJAX``; rejax publishes none for MinAtar, so its PPO class defaults run
    there), its ``eval_freq`` set to the shared eval interval.
Every run writes one JSON file under ``--out`` (default ``docs/results/suites/``:
``<task>-<side>-seed<s>.json``); a rerun skips what exists (``--redo`` reruns). ``summary.json``
— IQM with 95% bootstrap intervals of the final and of the last-10%-of-training returns, wall
time to the thresholds, train env steps/s, and the three goals of issue 28 item 4 — is computed
from whatever files exist, so the benchmark can run task by task, session by session.
``make results`` renders it as ``docs/results/suites.md``.

    .venv/bin/python benchmarks/suites.py                           # every task, 5 seeds per side: hours
    .venv/bin/python benchmarks/suites.py --tasks CartPole-v1 --seeds 5
    .venv/bin/python benchmarks/suites.py --summary                 # summary.json from the files only
    .venv/bin/python benchmarks/suites.py --fast                    # tiny budgets, 2 tasks: a few minutes
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import statistics
import subprocess
import sys

import common

HERE = os.path.dirname(os.path.abspath(__file__))
# results.py by path (``from results import`` needs benchmarks/ on sys.path, which a test's load lacks)
_spec = importlib.util.spec_from_file_location("pgjax_results", os.path.join(HERE, "results.py"))
_results = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_results)
provenance = _results.provenance
ROOT = os.path.dirname(HERE)
DEFAULT_OUT = os.path.join(ROOT, "docs", "results", "suites")
FAST_OUT = os.path.join(HERE, "out", "suites-fast")   # git-ignored: fast numbers mean nothing
BRAX_PY = os.path.join(HERE, ".venv-brax", "bin", "python")
REJAX_PY = os.path.join(HERE, ".venv-rejax", "bin", "python")
SEEDS = 5
EVAL_ENVS = 16
EVALS = 10
LAST_FRACTION = 0.1

SUITES = {
    "dm_control": ("CartpoleBalance", "CartpoleSwingup", "PendulumSwingup", "ReacherEasy", "AcrobotSwingup",
                   "CheetahRun", "WalkerWalk", "HopperHop", "SwimmerSwimmer6"),
    "gymnax": ("CartPole-v1", "Acrobot-v1", "Breakout-MinAtar", "SpaceInvaders-MinAtar"),
}
ALL_TASKS = tuple(t for ts in SUITES.values() for t in ts)
PEER = {"dm_control": "brax_ppo", "gymnax": "rejax_ppo"}
FAST_TASKS = ("CartpoleBalance", "CartPole-v1")

DM_CONTROL_BUDGET = 1_152_000
"""Both sides' DM Control budget: 600 updates of 64 × 30 env steps (pgjax's preset runs 520), the
nearest that Brax's PPO runs exactly with the published 10 resets per eval (10 evals × 10 resets ×
6 updates): Brax rounds each eval's updates up to a multiple of its resets."""
DM_CONTROL_SCALE = dict(num_envs=64, batch_size=16, num_minibatches=4, num_timesteps=DM_CONTROL_BUDGET,
                        num_evals=EVALS + 1, num_eval_envs=EVAL_ENVS)
"""Playground's published Brax PPO settings scaled to a 2-core CPU as pgjax's DM Control preset is:
64 envs instead of 2048 and batch 16 × 4 minibatches × unroll 30 = 1,920 env steps per update
(= 64 envs × 30: each env unrolled once, as pgjax's preset), the budget instead of 60M/100M, ten
evals after the initial one, 16 eval envs; unroll, updates per batch, γ, lr, entropy, reward
scaling, observation normalisation, episode length and resets per eval stay published."""

# rejax's published PPO configs (github.com/keraJLi/rejax, configs/gymnax/cartpole.yaml and
# acrobot.yaml, key "ppo"); env and eval_freq are set per run.
_REJAX_CLASSIC = dict(agent_kwargs={"activation": "tanh"}, num_envs=5, num_steps=100, num_epochs=5,
                      num_minibatches=5, learning_rate=0.00075, max_grad_norm=0.5, total_timesteps=100_000,
                      gamma=0.99, gae_lambda=0.95, clip_eps=0.2, ent_coef=0.01, vf_coef=0.5)
REJAX = {"CartPole-v1": _REJAX_CLASSIC, "Acrobot-v1": dict(_REJAX_CLASSIC, normalize_observations=True)}

THRESHOLDS = {"CartPole-v1": 500.0, "Acrobot-v1": -100.0}
"""Fixed levels timed beside the peer's final IQM, set by others rather than read off our runs: issue
28's CartPole-v1 goal (500 in under a minute) and Gymnasium's registered ``reward_threshold`` for
Acrobot-v1 (−100). MinAtar and DM Control publish no such level; their rows time the peer's final only."""
CARTPOLE_WALL_GOAL_S = 60.0


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default=None, help="comma-separated (default: every task; --fast: "
                   + ", ".join(FAST_TASKS) + ")")
    p.add_argument("--side", choices=("both", "pgjax", "peer"), default="both")
    p.add_argument("--seeds", type=int, default=None, help=f"seeds per side (default {SEEDS}; --fast: 2)")
    p.add_argument("--out", default=None, help="default docs/results/suites (--fast: benchmarks/out/suites-fast)")
    p.add_argument("--redo", action="store_true", help="rerun runs whose JSON exists")
    p.add_argument("--summary", action="store_true", help="only summarise the JSON files in --out")
    p.add_argument("--fast", action="store_true", help="tiny budgets and episodes (checks it all runs)")
    p.add_argument("--brax-python", default=BRAX_PY)
    p.add_argument("--rejax-python", default=REJAX_PY)
    a = p.parse_args(argv)
    a.tasks = a.tasks.split(",") if a.tasks else list(FAST_TASKS if a.fast else ALL_TASKS)
    a.seeds = a.seeds if a.seeds is not None else (2 if a.fast else SEEDS)
    a.out = a.out or (FAST_OUT if a.fast else DEFAULT_OUT)
    bad = [t for t in a.tasks if t not in ALL_TASKS]
    if bad:
        p.error(f"--tasks: unknown {', '.join(bad)}; valid: {', '.join(ALL_TASKS)}")
    if a.seeds < 1:
        p.error("--seeds must be positive")
    return a


def suite_of(task):
    return next(s for s, ts in SUITES.items() if task in ts)


def _path(out, task, side, seed):
    return os.path.join(out, f"{task}-{side}-seed{seed}.json")


def missing_row(task):
    """Why pgjax cannot run ``task`` here (no env-table row, or its suite not installed), or ""."""
    from pgjax import envs
    if task not in envs.ENVS:
        return f"pgjax has no env row {task!r} on this checkout (the {suite_of(task)} rows add it)"
    return envs.spec(task).unavailable


# --- pgjax side ---------------------------------------------------------------------------------

def pgjax_config(task, fast):
    """(TrainConfig, budget): the task's ppo preset with ``EVALS`` evals and ``EVAL_ENVS`` eval envs."""
    from pgjax.registry import presets
    over = dict(eval_envs=8 if fast else EVAL_ENVS)
    if fast and suite_of(task) == "dm_control":
        over.update(episode_length=100, num_envs=8, num_steps=4, num_epochs=2, num_minibatches=4)
    s = presets.resolve(task, "ppo", **over)
    per_iter = s["num_envs"] * s["num_steps"]
    iters = 8 if fast else (DM_CONTROL_BUDGET // per_iter if suite_of(task) == "dm_control" else s["num_iterations"])
    over["eval_every"] = max(1, iters // (2 if fast else EVALS))
    budget = iters * per_iter
    return presets.make_config(task, "ppo", total_steps=budget, **over), budget


def run_pgjax(a, task, seed):
    from pgjax.agents.train import seed_keys
    cfg, budget = pgjax_config(task, a.fast)
    keys = seed_keys(0, a.seeds)[seed:seed + 1]
    print(f"[pgjax {task} seed {seed}] {cfg.num_iterations} iterations of {cfg.num_envs * cfg.num_steps:,} "
          f"steps, eval every {cfg.eval_every}", file=sys.stderr, flush=True)
    return {"side": "pgjax_ppo", "env": task, "suite": suite_of(task), "seed": seed, "budget": budget,
            **common.pgjax_run(cfg, keys)}


# --- peers (subprocesses in their own venvs) ------------------------------------------------------

def _worker(python, script, args, label):
    if not os.path.exists(python):
        setup = "setup_brax_venv.sh" if "brax" in python else "setup_rejax_venv.sh"
        raise SystemExit(f"no interpreter at {python}: run `bash benchmarks/{setup}` (or --side pgjax)")
    env = dict(os.environ)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)   # cold compiles, as pgjax's run_sweep here
    cmd = [python, os.path.join(HERE, script), *args]
    print(f"[{label}] {' '.join(cmd[2:])}", file=sys.stderr, flush=True)
    if subprocess.run(cmd, env=env).returncode != 0:
        raise SystemExit(f"{label}: worker failed")


def run_brax(a, task, seed, budget):
    scale = dict(DM_CONTROL_SCALE)
    if a.fast:
        scale.update(num_envs=8, batch_size=8, num_minibatches=4, unroll_length=4, num_updates_per_batch=2,
                     num_evals=3, num_eval_envs=8, episode_length=100, num_resets_per_eval=0)
    scale["num_timesteps"] = budget
    out = _path(a.out, task, "brax_ppo", seed) + ".part"
    _worker(a.brax_python, "playground_ppo_worker.py",
            ["--env", task, "--seed", str(seed), "--scale", json.dumps(scale), "--json", out],
            f"brax {task} seed {seed}")
    return _finish(out, task, seed, budget)


def rejax_config(task, budget, fast):
    """rejax's published PPO config for ``task`` (its class defaults where it publishes none) with
    the shared budget and eval interval."""
    c = dict(REJAX.get(task, {}), env=task, total_timesteps=budget)
    c["eval_freq"] = max(1, budget // (2 if fast else EVALS))
    return c


def run_rejax(a, task, seed, budget):
    out = _path(a.out, task, "rejax_ppo", seed) + ".part"
    _worker(a.rejax_python, "rejax_ppo_worker.py",
            ["--config", json.dumps(rejax_config(task, budget, a.fast)), "--seed", str(seed),
             "--eval-envs", str(8 if a.fast else EVAL_ENVS), "--json", out], f"rejax {task} seed {seed}")
    return _finish(out, task, seed, budget)


def _finish(part, task, seed, budget):
    with open(part) as f:
        res = json.load(f)
    os.remove(part)
    return {**res, "suite": suite_of(task), "seed": seed, "budget": budget, "published_source": (
        "mujoco_playground.config.dm_control_suite_params.brax_ppo_config" if suite_of(task) == "dm_control"
        else ("rejax configs/gymnax/" + {"CartPole-v1": "cartpole", "Acrobot-v1": "acrobot"}[task] + ".yaml (ppo)"
              if task in REJAX else "none published: rejax PPO class defaults"))}


# --- summary ------------------------------------------------------------------------------------

def _interval(xs, seed):
    from pgjax.runner.stats import interval_estimates
    return list(interval_estimates([math.nan if x is None else x for x in xs], seed=seed)["iqm"])


def _iqm_point(xs):
    """The IQM of the finite ``xs`` (NaN if none): the point of ``_interval(xs, ·)``, without its bootstrap."""
    from pgjax.runner.stats import iqm
    x = [v for v in xs if v is not None and math.isfinite(v)]
    return iqm(x) if x else math.nan


def _last_fraction(run):
    """Mean eval return over the evals in the last ``LAST_FRACTION`` of the run's env steps (at
    least the final eval)."""
    c = run["curve"]
    end = c[-1]["env_steps"]
    ys = [r["eval_return"] for r in c if r["env_steps"] >= (1 - LAST_FRACTION) * end] or [c[-1]["eval_return"]]
    return None if any(y is None for y in ys) else statistics.fmean(ys)


def _iqm_curve(runs):
    """[(env_steps, mean wall over seeds, IQM of eval return over seeds)] at the evals all seeds share."""
    from pgjax.runner.stats import iqm
    n = min(len(r["curve"]) for r in runs)
    out = []
    for i in range(n):
        ys = [r["curve"][i]["eval_return"] for r in runs]
        out.append((runs[0]["curve"][i]["env_steps"], statistics.fmean(r["curve"][i]["wall_s"] for r in runs),
                    iqm(ys) if all(y is not None for y in ys) else math.nan))
    return out


def _wall_to(curve, level):
    return next((w for _, w, y in curve if level is not None and math.isfinite(y) and y >= level), None)


def side_stats(rs, peer_final, task, seed):
    curve = _iqm_curve(rs)
    sps = [r["train_steps_per_s"] for r in rs if r.get("train_steps_per_s")]
    thr = THRESHOLDS.get(task)
    return {"seeds": len(rs), "env_steps": curve[-1][0] if curve else None,
            "final_iqm": _interval([r["curve"][-1]["eval_return"] for r in rs], seed),
            "last10_iqm": _interval([_last_fraction(r) for r in rs], seed + 1),
            "wall_s": statistics.fmean(r["curve"][-1]["wall_s"] for r in rs),
            "wall_to_peer_final_s": _wall_to(curve, peer_final),
            "threshold": thr, "wall_to_threshold_s": _wall_to(curve, thr),
            "train_steps_per_s": statistics.fmean(sps) if sps else None,
            "final_per_seed": [r["curve"][-1]["eval_return"] for r in rs]}


def _compare(p, q):
    """"higher" / "lower" where the 95% intervals are apart, else "tie"."""
    (pm, plo, phi), (qm, qlo, qhi) = p, q
    if any(not math.isfinite(x) for x in (pm, qm)):
        return "not measured"
    return "higher" if plo > qhi else "lower" if phi < qlo else "tie"


def _incomplete(tasks, expected, seeds):
    """{task: why} for each task of the suites whose two sides do not both have ``seeds`` runs yet."""
    out = {}
    for t in expected:
        have = [tasks[t]["sides"].get(side, {}).get("seeds", 0) for side in ("pgjax_ppo", PEER[suite_of(t)])
                ] if t in tasks else [0, 0]
        if min(have) < seeds:
            out[t] = "not run" if max(have) == 0 else f"{min(have)} of {seeds} seeds on a side"
    return out


def _every_task(incomplete, met_so_far):
    """A goal over every task: failed as soon as a measured task fails it; met only once no task is
    incomplete; otherwise undecided (None, "not yet" on the page)."""
    return False if not met_so_far else None if incomplete else True


def summarise(a, hw):
    runs = common.load_runs(a.out)
    tasks = {}
    for task, sides in sorted(runs.items()):
        peer = PEER[suite_of(task)]
        peer_rs = sides.get(peer)
        peer_final = _iqm_point([r["curve"][-1]["eval_return"] for r in peer_rs]) if peer_rs else None
        row = {"suite": suite_of(task), "peer": peer, "peer_final_iqm": peer_final, "sides": {}}
        for side, rs in sorted(sides.items()):
            row["sides"][side] = side_stats(rs, peer_final, task, common.stats_seed(task, side))
        pg, pe = row["sides"].get("pgjax_ppo"), row["sides"].get(peer)
        if pg and pe:
            row["return_vs_peer"] = _compare(pg["final_iqm"], pe["final_iqm"])
            row["wall_ratio_to_peer_final"] = (pg["wall_to_peer_final_s"] / pe["wall_s"]
                                               if pg["wall_to_peer_final_s"] is not None and pe["wall_s"] else None)
        tasks[task] = row
    both = {t: r for t, r in tasks.items() if "return_vs_peer" in r}
    ratios = {t: r["wall_ratio_to_peer_final"] for t, r in both.items()}
    cart = tasks.get("CartPole-v1", {}).get("sides", {}).get("pgjax_ppo")
    incomplete = _incomplete(tasks, FAST_TASKS if a.fast else ALL_TASKS, a.seeds)
    goals = {
        "incomplete": incomplete,
        "return_ge_peer": {"per_task": {t: r["return_vs_peer"] for t, r in both.items()},
                           "met": _every_task(incomplete, bool(both) and all(
                               v in ("higher", "tie") for v in (r["return_vs_peer"] for r in both.values())))},
        "wall_to_peer_final_le_half": {"per_task": ratios, "at_most": 0.5, "met": _every_task(
            incomplete, bool(ratios) and all(v is not None and v <= 0.5 for v in ratios.values()))},
        "cartpole_500_under_60s": {"wall_s": cart["wall_to_threshold_s"] if cart else None,
                                   "level": THRESHOLDS["CartPole-v1"], "limit_s": CARTPOLE_WALL_GOAL_S,
                                   "met": bool(cart) and cart["wall_to_threshold_s"] is not None
                                   and cart["wall_to_threshold_s"] < CARTPOLE_WALL_GOAL_S},
    }
    summary = {**provenance(__file__, a.argv), "fast": a.fast, "hardware": hw, "eval_envs": 8 if a.fast else EVAL_ENVS,
               "last_fraction": LAST_FRACTION, "dm_control_scale": DM_CONTROL_SCALE, "rejax_published": REJAX,
               "skipped": a.skipped, "tasks": tasks, "goals": goals}
    common.write_json_atomic(os.path.join(a.out, "summary.json"), summary)
    for task, row in tasks.items():
        for side, s in row["sides"].items():
            f, lt = s["final_iqm"], s["last10_iqm"]
            print(f"{task:24s} {side:10s} seeds {s['seeds']}  final IQM {f[0]:9.1f} [{f[1]:.1f}, {f[2]:.1f}]  "
                  f"last-10% IQM {lt[0]:9.1f}  wall {s['wall_s']:7.1f}s  train steps/s "
                  f"{s['train_steps_per_s'] or float('nan'):,.0f}")
        if "return_vs_peer" in row:
            print(f"{task:24s} pgjax vs {row['peer']}: {row['return_vs_peer']}, wall to peer's final ÷ peer's "
                  f"wall {row['wall_ratio_to_peer_final']}")
    print(json.dumps(goals))
    return summary


def main(argv=None):
    a = parse_args(argv)
    a.argv = list(sys.argv[1:] if argv is None else argv)
    a.skipped = {}
    hw = common.hardware_record(measure_speed=not a.fast)
    print(common.hardware_line(hw), flush=True)
    if not a.summary:
        for task in a.tasks:
            why = missing_row(task)
            if why:
                print(f"suites: skipping {task}: {why}", file=sys.stderr, flush=True)
                a.skipped[task] = why
                continue
            _, budget = pgjax_config(task, a.fast)
            for s in range(a.seeds):
                if a.side in ("both", "pgjax"):
                    path = _path(a.out, task, "pgjax_ppo", s)
                    if a.redo or not os.path.exists(path):
                        common.write_json_atomic(path, {**provenance(__file__, a.argv), **run_pgjax(a, task, s)})
                if a.side in ("both", "peer"):
                    peer = PEER[suite_of(task)]
                    path = _path(a.out, task, peer, s)
                    if a.redo or not os.path.exists(path):
                        run = run_brax if peer == "brax_ppo" else run_rejax
                        common.write_json_atomic(path, {**provenance(__file__, a.argv), **run(a, task, s, budget)})
    summarise(a, hw)
    return 0


if __name__ == "__main__":
    common.run_resumable(main, "suites")
