"""pgjax's PPO / TRPO / GAE beside Brax's own PPO on the MuJoCo locomotion tasks, seed by seed.

Per env, on this machine, one process after the other:
  * pgjax: ``pgjax.registry.presets.make_config(env, method, total_steps=budget)`` — the preset ``pgjax
    train`` runs — with 16 deterministic eval envs and a chunk (eval interval) of ≈ 1% of the
    budget; each seed is its own run (``pgjax.runner.sweep.run_sweep`` — the one driver, recording
    in memory — over one key, seed s =
    ``seed_keys(0, S)[s]``, as ``pgjax train --seeds S`` trains it), timed per chunk (training and
    eval apart);
  * Brax: ``brax.training.agents.ppo.train`` in ``benchmarks/.venv-brax`` (jax 0.9.2;
    ``benchmarks/brax_ppo_worker.py``) with Brax's published locomotion PPO settings, scaled to a
    CPU as ``BRAX`` says, on the same backend, episode length (1000), budget, eval envs (16,
    deterministic) and eval interval.
Every run writes one JSON file under ``--out`` (default ``docs/results/locomotion/``, committed:
``<env>-<side>-seed<s>.json``; a rerun skips what
exists unless ``--redo``); the summary (``summary.json``, a markdown table, one figure per env in
``docs/figures/locomotion_<env>.png`` — in ``--out`` when that is not the default: return vs env
steps and vs wall time, seed min–max bands)
is computed from whatever files exist, so the benchmark can run env by env, session by session.

    .venv/bin/python benchmarks/locomotion.py --envs hopper              # both sides, 3 seeds, 3M steps
    .venv/bin/python benchmarks/locomotion.py --envs hopper --side pgjax --methods ppo,gae
    .venv/bin/python benchmarks/locomotion.py --summary                   # table + figures only
    .venv/bin/python benchmarks/locomotion.py --fast                      # tiny budgets: checks it runs
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys

import common
import jax

from pgjax import envs
from pgjax.agents.train import seed_keys
from pgjax.registry import methods, presets
from pgjax.runner import sweep

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
WORKER = os.path.join(HERE, "brax_ppo_worker.py")
DEFAULT_OUT = os.path.join(ROOT, "docs", "results", "locomotion")   # tracked: a check can read them
FIGURES = os.path.join(ROOT, "docs", "figures")
EVAL_ENVS = 16
ENVS = ("hopper", "walker2d", "halfcheetah", "ant")
BUDGET = {"hopper": 3_000_000, "walker2d": 3_000_000, "halfcheetah": 3_000_000, "ant": 3_000_000}

# Brax's published PPO settings (brax/training/agents/ppo, the Brax training notebook): ant's for
# hopper and walker2d (Brax publishes SAC for those), halfcheetah's own. Scaled to a 2-core CPU:
# num_envs 2048/4096 -> 256 and batch_size / 8 with num_minibatches 32 -> 16, so that one
# training step is 10-40k env steps instead of 160-330k (a 3M budget would otherwise be 10-20
# updates of the policy); unroll, updates per batch, γ, lr, entropy and reward scaling unchanged.
_ANT = dict(reward_scaling=10.0, unroll_length=5, num_updates_per_batch=4, discounting=0.97,
            learning_rate=3e-4, entropy_cost=1e-2, num_envs=256, batch_size=256, num_minibatches=16)
BRAX = {"hopper": _ANT, "walker2d": _ANT, "ant": _ANT,
        "halfcheetah": dict(reward_scaling=1.0, unroll_length=20, num_updates_per_batch=8, discounting=0.95,
                            learning_rate=3e-4, entropy_cost=1e-3, num_envs=256, batch_size=64,
                            num_minibatches=16)}
FAST = dict(steps=4096, episode_length=100)
GOAL = {"hopper": 1000.0}
"""A level of the issue's goals per env (hopper: ``pgjax train --env hopper`` reaches 1,000), timed
beside Brax's final mean: the untrained hopper's deterministic policy already scores ≈ 450 by
standing until it falls, so "Brax's final mean" (431) is reached at step 0."""


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", default=",".join(ENVS))
    p.add_argument("--methods", default="ppo", help="pgjax methods (comma-separated): ppo, trpo, gae")
    p.add_argument("--side", choices=("both", "pgjax", "brax"), default="both")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--steps", type=int, default=None, help="env-step budget per run (default: BUDGET)")
    p.add_argument("--out", default=DEFAULT_OUT)
    p.add_argument("--redo", action="store_true", help="rerun runs whose JSON exists")
    p.add_argument("--summary", action="store_true", help="only summarise the JSON files in --out")
    p.add_argument("--fast", action="store_true", help="tiny budgets and episodes (a smoke test)")
    p.add_argument("--brax-python", default=os.path.join(HERE, ".venv-brax", "bin", "python"))
    p.add_argument("--cache", default=None, help="persistent compilation cache for both sides (default off)")
    return p.parse_args(argv)


def _path(a, env, side, seed):
    return os.path.join(a.out, f"{env}-{side}-seed{seed}.json")


# --- pgjax side ---------------------------------------------------------------------------------

def pgjax_config(env, method, budget, fast):
    over = dict(eval_envs=4 if fast else EVAL_ENVS)
    if fast:
        over.update(num_envs=8, num_steps=8, episode_length=FAST["episode_length"], hidden=(16,))
        if "num_minibatches" in presets.applicable(env, method):
            over.update(num_epochs=1, num_minibatches=2)
    s = presets.resolve(env, method, **over)
    per_iter = s["num_envs"] * s["num_steps"]
    over["eval_every"] = max(1, round(0.01 * budget / per_iter)) if not fast else 2
    return presets.make_config(env, method, total_steps=budget, **over)


def run_pgjax(a, env, method, seed, budget):
    cfg = pgjax_config(env, method, budget, a.fast)
    keys = seed_keys(0, a.seeds)[seed:seed + 1]
    hp = jax.tree.map(lambda x: jax.numpy.asarray([x], jax.numpy.float32), cfg.hparams)
    print(f"[pgjax {env} {method} seed {seed}] {cfg.num_iterations} iterations of "
          f"{cfg.num_envs * cfg.num_steps:,} steps, eval every {cfg.eval_every}", file=sys.stderr, flush=True)

    def progress(c, row):
        print(f"[pgjax {env} {method} seed {seed}] {row['env_steps']:>9,} steps  "
              f"eval {float(row['eval_return'][0]):8.1f}", file=sys.stderr, flush=True)

    res = sweep.run_sweep(cfg, keys, hp, on_chunk=progress)
    ev = [None if not math.isfinite(x) else float(x) for x in res["eval_return"][:, 0]]
    per_chunk = cfg.num_envs * cfg.num_steps * cfg.eval_every
    return {"side": f"pgjax_{method}", "env": env, "method": method, "seed": seed,
            "settings": cfg.recipe["settings"], "finite": bool(res["finite"][0]),
            "curve": [{"env_steps": int(s), "wall_s": float(w), "eval_return": e}
                      for s, w, e in zip(res["env_steps"], res["wall_s"], ev)],
            "compile_s": res["compile_s"], "train_s": res["train_s"].tolist(), "eval_s": res["eval_s"].tolist(),
            "train_steps_per_s": per_chunk / statistics.median(res["train_s"]) if len(res["train_s"]) else None,
            "hardware": common.hardware_record(measure_speed=False)}


# --- Brax side ----------------------------------------------------------------------------------

def run_brax(a, env, seed, budget, backend):
    if not os.path.exists(a.brax_python):
        raise SystemExit(f"no interpreter at {a.brax_python}: run `bash benchmarks/setup_brax_venv.sh`")
    s = dict(BRAX[env])
    if a.fast:
        s.update(num_envs=8, batch_size=8, num_minibatches=4, unroll_length=4)
    steps_per_train = s["batch_size"] * s["num_minibatches"] * s["unroll_length"]
    interval = max(steps_per_train, round(0.01 * budget / steps_per_train) * steps_per_train)
    out = _path(a, env, "brax_ppo", seed)
    cmd = [a.brax_python, WORKER, "--env", env, "--backend", backend, "--seed", str(seed),
           "--num-timesteps", str(budget), "--eval-interval", str(interval),
           "--num-eval-envs", str(4 if a.fast else EVAL_ENVS), "--json", out + ".part",
           "--episode-length", str(FAST["episode_length"] if a.fast else 1000)]
    for k, v in s.items():
        cmd += [f"--{k.replace('_', '-')}", str(v)]
    env_vars = dict(os.environ)
    env_vars.pop("JAX_COMPILATION_CACHE_DIR", None)
    if a.cache:
        env_vars["JAX_COMPILATION_CACHE_DIR"] = os.path.abspath(a.cache)
    print(f"[brax {env} seed {seed}] {' '.join(cmd[2:])}", file=sys.stderr, flush=True)
    proc = subprocess.run(cmd, env=env_vars)
    if proc.returncode != 0:
        raise SystemExit(f"brax worker failed with exit status {proc.returncode}")
    with open(out + ".part") as f:
        res = json.load(f)
    os.remove(out + ".part")
    res["seed"] = seed
    return res


# --- summary ------------------------------------------------------------------------------------

def _mean_curve(runs):
    """(env_steps, mean wall, mean return) over seeds at the evals all seeds share; NaN if any seed diverged."""
    n = min(len(r["curve"]) for r in runs)
    rows = []
    for i in range(n):
        vals = [r["curve"][i]["eval_return"] for r in runs]
        ret = statistics.fmean(vals) if all(v is not None for v in vals) else float("nan")
        rows.append((runs[0]["curve"][i]["env_steps"], statistics.fmean(r["curve"][i]["wall_s"] for r in runs), ret))
    return rows


def _final_best(runs):
    fin = [r["curve"][-1]["eval_return"] for r in runs]
    best = [max((c["eval_return"] for c in r["curve"][1:] if c["eval_return"] is not None), default=None)
            for r in runs]
    ok = lambda xs: [x for x in xs if x is not None]
    ms = lambda xs: (statistics.fmean(ok(xs)), statistics.pstdev(ok(xs))) if ok(xs) else (None, None)
    return ms(fin), ms(best), len(ok(fin))


def summarise(a):
    runs = common.load_runs(a.out)
    table, summary = [], {}
    for env, sides in runs.items():
        brax = sides.get("brax_ppo")
        target = _final_best(brax)[0][0] if brax else None
        brax_wall = statistics.fmean(r["curve"][-1]["wall_s"] for r in brax) if brax else None
        summary[env] = {}
        for side, rs in sorted(sides.items()):
            (fm, fs), (bm, bs), nfin = _final_best(rs)
            curve = _mean_curve(rs)
            reach = next(((s, w) for s, w, r in curve if target is not None and r >= target), None)
            goal = next(((s, w) for s, w, r in curve if env in GOAL and r >= GOAL[env]), None)
            sps = [r["train_steps_per_s"] for r in rs if r.get("train_steps_per_s")]
            comp = [r.get("compile_s", r.get("compile_train_s")) for r in rs]
            row = {"seeds": len(rs), "finite_seeds": nfin, "final_mean": fm, "final_std": fs,
                   "best_mean": bm, "best_std": bs, "env_steps": rs[0]["curve"][-1]["env_steps"],
                   "wall_s": statistics.fmean(r["curve"][-1]["wall_s"] for r in rs),
                   "train_steps_per_s": statistics.fmean(sps) if sps else None,
                   "compile_s": statistics.fmean(c for c in comp if c is not None) if any(
                       c is not None for c in comp) else None,
                   "steps_to_brax_final": reach[0] if reach else None,
                   "wall_to_brax_final": reach[1] if reach else None,
                   "wall_ratio_to_brax": reach[1] / brax_wall if reach and brax_wall else None,
                   "goal": GOAL.get(env), "steps_to_goal": goal[0] if goal else None,
                   "wall_to_goal": goal[1] if goal else None,
                   "final_per_seed": [r["curve"][-1]["eval_return"] for r in rs]}
            summary[env][side] = row
            f = lambda x, d=0: "—" if x is None else f"{x:,.{d}f}"
            table.append([env, side, f"{row['seeds']} ({nfin} finite)", f"{f(fm)} ± {f(fs)}",
                          f"{f(bm)} ± {f(bs)}", f(row["env_steps"]), f(row["wall_s"]),
                          f(row["train_steps_per_s"]), f(row["compile_s"], 1),
                          f(row["steps_to_brax_final"]), f(row["wall_to_brax_final"]),
                          f(row["wall_ratio_to_brax"], 2),
                          "—" if env not in GOAL else f"{f(row['steps_to_goal'])} / {f(row['wall_to_goal'])}"])
        _figure(env, sides, FIGURES if a.out == DEFAULT_OUT else a.out)   # a trial run keeps docs/ as they are
    header = ["env", "side", "seeds", "final", "best", "env steps", "wall s", "train steps/s",
              "compile s", "steps to Brax final", "wall to Brax final", "wall / Brax wall",
              "steps / wall to goal level (mean curve)"]
    print(common.markdown_table(header, table))
    common.write_json_atomic(os.path.join(a.out, "summary.json"), {"envs": summary, "hardware": common.hardware_record(
        measure_speed=not a.fast)})
    return summary


def _figure(env, sides, folder):
    plt = common.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for side, rs in sorted(sides.items()):
        n = min(len(r["curve"]) for r in rs)
        steps = [rs[0]["curve"][i]["env_steps"] for i in range(n)]
        vals = [[r["curve"][i]["eval_return"] for r in rs] for i in range(n)]
        vals = [[float("nan") if v is None else v for v in row] for row in vals]
        mean = [statistics.fmean(v) for v in vals]
        lo, hi = [min(v) for v in vals], [max(v) for v in vals]
        wall = [statistics.fmean(r["curve"][i]["wall_s"] for r in rs) for i in range(n)]
        label = f"{side} ({len(rs)} seeds)"
        for ax, x in ((axes[0], steps), (axes[1], wall)):
            line, = ax.plot(x, mean, label=label)
            if len(rs) > 1:
                ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2)
    axes[0].set_xlabel("env steps")
    axes[1].set_xlabel("wall seconds (compile included, mean over seeds)")
    for ax in axes:
        ax.set_ylabel("eval return (deterministic, 16 envs)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{env}: pgjax vs Brax PPO (band: seed min–max)")
    fig.tight_layout()
    os.makedirs(folder, exist_ok=True)
    fig.savefig(os.path.join(folder, f"locomotion_{env}.png"), dpi=110)
    plt.close(fig)


def main(argv=None):
    a = parse_args(argv)
    for env in a.envs.split(","):
        if env not in envs.BRAX_ENVS or envs.spec(env).unavailable:
            raise SystemExit(f"error: --envs: {env!r} is not a runnable Brax env; valid: "
                             f"{', '.join(n for n in envs.BRAX_ENVS if not envs.spec(n).unavailable)}")
    for m in a.methods.split(","):
        if m not in methods.METHODS:
            raise SystemExit(f"error: --methods: unknown method {m!r}; valid: {', '.join(methods.METHODS)}")
    if a.seeds < 1 or (a.steps is not None and a.steps < 1):
        raise SystemExit("error: --seeds and --steps must be positive")
    if a.fast:
        a.out = os.path.join(HERE, "out", "locomotion-fast") if a.out == DEFAULT_OUT else a.out
    if not a.summary:
        common.use_compilation_cache(a.cache)
        for env in a.envs.split(","):
            budget = a.steps or (FAST["steps"] if a.fast else BUDGET.get(env, 3_000_000))
            for s in range(a.seeds):
                for method in a.methods.split(",") if a.side in ("both", "pgjax") else []:
                    path = _path(a, env, f"pgjax_{method}", s)
                    if a.redo or not os.path.exists(path):
                        common.write_json_atomic(path, run_pgjax(a, env, method, s, budget))
                if a.side in ("both", "brax"):
                    path = _path(a, env, "brax_ppo", s)
                    if a.redo or not os.path.exists(path):
                        backend = presets.resolve(env, "ppo")["backend"]
                        common.write_json_atomic(path, run_brax(a, env, s, budget, backend))
    summarise(a)
    return 0


if __name__ == "__main__":
    common.run_resumable(main, "locomotion")
