"""pgjax's PPO and TRPO beside Brax's PPO and rejax's PPO on the MuJoCo locomotion tasks.

The fair protocol (the default; ``benchmarks/protocol.py`` holds its seeds, choice and statistics):
  * **tune**: every side (``SIDES``) trains the same ``CONFIGS`` configs per env — its own published
    settings, then the same five moves (step size ÷3 and ×3, the other discount, half the epochs,
    the other GAE λ) — for ``TUNE_STEPS`` on the tuning seed; the best last-10 % return is frozen
    (``<out>/frozen/``), pgjax's preset hashed with it;
  * **heldout**: the frozen choice trains the five ``protocol.HELDOUT_SEEDS`` for ``HELDOUT_STEPS``
    (a seed any tuning run saw is refused);
  * **controls**: the bare physics scan in each venv (``physics_control.py``; the jax versions
    differ), and a short throughput run per side with default networks and with matched ones;
  * **summary**: ``<out>/summary.json`` — per env and side final and last-10 % mean, sample SD and
    IQM with a 95 % bootstrap interval, wall with and without evals, compile (``common.CompileClock``,
    all programs, cold, the same measure on every side), pairwise Welch and Mann–Whitney verdicts,
    the probability of improvement across envs, the goals and the controls; ``make results``
    renders it into ``docs/results/locomotion.md``. An env that lacks a held-out seed on some side
    is *interim*: its rows are shown, but it counts in no aggregate or goal.
Every side evaluates its deterministic policy on ``EVAL_ENVS`` envs at the same env steps
(``EVAL_INTERVAL`` divides into every side's iteration); inside each config and seed the sides run
one after the other, so their timings meet the same load, which each run records. Every run is one
JSON file and a rerun skips what exists, so it resumes env by env, session by session.

    .venv/bin/python benchmarks/locomotion.py --envs hopper                  # all phases, every side
    .venv/bin/python benchmarks/locomotion.py --phase tune --envs hopper --sides pgjax_ppo,brax_ppo
    .venv/bin/python benchmarks/locomotion.py --phase summary
    .venv/bin/python benchmarks/locomotion.py --fast                         # tiny budgets: checks it runs

The earlier protocol (untuned Brax settings, seeds 0–2, no intervals) stays as ``--legacy`` to
rebuild its record in ``docs/results/locomotion/``:
  * pgjax: ``pgjax.registry.presets.make_config(env, method, total_steps=budget)`` with 16
    deterministic eval envs and an eval interval of ≈ 1% of the budget, through
    ``pgjax.runner.sweep.run_sweep`` (the one driver) on key ``seed_keys(0, S)[s]``;
  * Brax: ``brax.training.agents.ppo.train`` in ``benchmarks/.venv-brax`` (``brax_ppo_worker.py``)
    with ``BRAX``'s settings.

    .venv/bin/python benchmarks/locomotion.py --legacy --envs hopper --side pgjax --methods ppo,gae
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

from pgjax import envs
from pgjax.agents.train import seed_keys
from pgjax.registry import methods, presets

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
    print(f"[pgjax {env} {method} seed {seed}] {cfg.num_iterations} iterations of "
          f"{cfg.num_envs * cfg.num_steps:,} steps, eval every {cfg.eval_every}", file=sys.stderr, flush=True)

    def progress(c, row):
        print(f"[pgjax {env} {method} seed {seed}] {row['env_steps']:>9,} steps  "
              f"eval {float(row['eval_return'][0]):8.1f}", file=sys.stderr, flush=True)

    return {"method": method, **common.pgjax_run(cfg, keys, on_chunk=progress), "side": f"pgjax_{method}",
            "env": env, "seed": seed}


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
    return {**_subprocess_json(cmd, out + ".part", cache=a.cache), "seed": seed}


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


def legacy_main(argv=None):
    """The earlier protocol (untuned Brax settings, seeds 0–2, no intervals): kept to rebuild the
    record in ``docs/results/locomotion/``; ``main`` runs the fair one."""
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


# --- the fair protocol: equal tuning on tuning seeds, then held-out seeds -------------------------

import importlib.util  # noqa: E402


def _by_path(name):   # a sibling module by path: a test's load has no benchmarks/ on sys.path
    spec = importlib.util.spec_from_file_location(f"pgjax_bench_{name}", os.path.join(HERE, f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


protocol = _by_path("protocol")   # seeds, the frozen choice, the statistics
_results = _by_path("results")

FAIR_OUT = os.path.join(DEFAULT_OUT, "fair")
SIDES = ("pgjax_ppo", "pgjax_trpo", "brax_ppo", "rejax_ppo")
REJAX_PY = os.path.join(HERE, ".venv-rejax", "bin", "python")
REJAX_WORKER = os.path.join(HERE, "rejax_ppo_worker.py")
EVAL_INTERVAL = 245_760
"""Env steps between evals on every side: a multiple of every side's iteration (pgjax ppo 4,096,
trpo 16,384; Brax 20,480 or 61,440; rejax 1,024 or 4,096), so all sides evaluate at the same steps.
No tuning config changes an iteration's size."""
TUNE_STEPS = 4 * EVAL_INTERVAL        # 983,040: "1M" per tuning run
HELDOUT_STEPS = 12 * EVAL_INTERVAL    # 2,949,120: "3M" per held-out run
CONFIGS = 6
FAST_FAIR = dict(interval=512, tune=2, heldout=3, configs=2, episode_length=100, heldout_seeds=2)

# Brax's published PPO starts, scaled to a 2-core CPU as BRAX is (256 envs; batch and minibatches
# so that a training step is 20-61k env steps): ant and halfcheetah from Brax's training notebook
# (BRAX above); hopper and walker2d from Playground's tuned DM Control hopper/walker PPO
# (dm_control_suite_params.brax_ppo_config: γ 0.995, lr 1e-3, entropy 1e-2, unroll 30, 16 updates
# per batch, reward scaling 10), batch 1,024 → 128 and 32 minibatches → 16 with 2,048 envs → 256.
_PLAYGROUND_LOCOMOTION = dict(reward_scaling=10.0, unroll_length=30, num_updates_per_batch=16, discounting=0.995,
                              learning_rate=1e-3, entropy_cost=1e-2, num_envs=256, batch_size=128,
                              num_minibatches=16)
BRAX_PUBLISHED = {"hopper": _PLAYGROUND_LOCOMOTION, "walker2d": _PLAYGROUND_LOCOMOTION,
                  "ant": BRAX["ant"], "halfcheetah": BRAX["halfcheetah"]}
# rejax's published, tuned PPO configs for Brax (github.com/keraJLi/rejax configs/brax/<env>.yaml,
# key "ppo"); total_timesteps and eval_freq are set per run.
_REJAX_SMALL = dict(num_envs=32, num_steps=32, num_epochs=2, num_minibatches=2, learning_rate=0.0017203361125365498,
                    max_grad_norm=5, gamma=0.99, gae_lambda=0.8, clip_eps=0.2, ent_coef=0.01, vf_coef=0.5)
REJAX_PUBLISHED = {
    "hopper": dict(num_envs=32, num_steps=32, num_epochs=9, num_minibatches=2, learning_rate=0.00025674088686342003,
                   max_grad_norm=1, gamma=0.995, gae_lambda=0.95, clip_eps=0.2, ent_coef=0.01, vf_coef=0.5),
    "walker2d": _REJAX_SMALL, "halfcheetah": _REJAX_SMALL,
    "ant": dict(num_envs=64, num_steps=64, num_epochs=8, num_minibatches=16, learning_rate=0.00010838581269344756,
                max_grad_norm=0.5, gamma=0.98, gae_lambda=0.8, clip_eps=0.2, ent_coef=0.01, vf_coef=0.5),
}
# Each side's names for the four knobs its tuning turns: step size, discount, epochs, GAE λ.
KNOBS = {"pgjax_ppo": ("lr", "gamma", "num_epochs", "lam"),
         "pgjax_trpo": ("max_kl", "gamma", "critic_epochs", "lam"),
         "brax_ppo": ("learning_rate", "discounting", "num_updates_per_batch", "gae_lambda"),
         "rejax_ppo": ("learning_rate", "gamma", "num_epochs", "gae_lambda")}


def published(side, env):
    """The side's own published settings for ``env`` (pgjax: its preset's tunable values)."""
    if side.startswith("pgjax_"):
        s = presets.resolve(env, side[len("pgjax_"):])
        return {k: s[k] for k in KNOBS[side]}
    if side == "brax_ppo":
        return {"gae_lambda": 0.95, **BRAX_PUBLISHED[env]}   # 0.95: ppo.train's default
    return dict(REJAX_PUBLISHED[env])


def tuning_configs(side, env, n=CONFIGS):
    """``[(id, role, settings)]``: the published settings, then step size ÷3 and ×3, the other
    discount (0.99 ↔ 0.995), half the epochs, the other λ (0.95 ↔ 0.8): the same six moves on
    every side, none of which changes an iteration's size."""
    base = published(side, env)
    step, gamma, epochs, lam = KNOBS[side]
    moves = [("published", {}), ("step ÷ 3", {step: base[step] / 3}), ("step × 3", {step: base[step] * 3}),
             ("discount", {gamma: 0.99 if base[gamma] >= 0.995 else 0.995}),
             ("epochs ÷ 2", {epochs: max(1, int(base[epochs]) // 2)}),
             ("λ", {lam: 0.8 if base[lam] > 0.8 else 0.95})]
    return [(k, role, {**base, **change}) for k, (role, change) in enumerate(moves[:n])]


def _fair(a):
    return dict(FAST_FAIR) if a.fast else dict(interval=EVAL_INTERVAL, tune=TUNE_STEPS // EVAL_INTERVAL,
                                               heldout=HELDOUT_STEPS // EVAL_INTERVAL, configs=CONFIGS,
                                               episode_length=1000)


def _heldout_seeds(f):
    """The held-out seeds a run of the protocol ``f`` trains (``--fast``: the first few)."""
    return protocol.HELDOUT_SEEDS[:f.get("heldout_seeds")]


def _pgjax_fair(a, env, method, seed, settings, budget, interval):
    over = dict(settings, eval_envs=4 if a.fast else EVAL_ENVS)
    if a.fast:
        over.update(num_envs=8, num_steps=8, episode_length=FAST_FAIR["episode_length"], hidden=(16,))
        over.update({k: 2 for k in ("num_minibatches", "critic_minibatches") if k in presets.applicable(env, method)})
    s = presets.resolve(env, method, **over)
    per_iter = s["num_envs"] * s["num_steps"]
    if interval % per_iter or budget % interval:
        raise SystemExit(f"pgjax {env} {method}: an iteration of {per_iter} steps does not divide {interval}")
    cfg = presets.make_config(env, method, num_iterations=budget // per_iter, eval_every=interval // per_iter,
                              **over)
    return {**common.pgjax_run(cfg, seed_keys(seed, 1)), "side": f"pgjax_{method}", "env": env, "seed": seed}


def _subprocess_json(cmd, part, cache=None):
    """Run a peer's worker (``cmd``) and return the JSON it wrote to ``part``; cold compiles unless
    ``cache`` names a compilation cache (the fair protocol measures compile the same way: cold)."""
    print("[" + " ".join(os.path.basename(c) for c in cmd[:2]) + "] " + " ".join(cmd[2:]), file=sys.stderr, flush=True)
    env_vars = dict(os.environ)
    env_vars.pop("JAX_COMPILATION_CACHE_DIR", None)
    if cache:
        env_vars["JAX_COMPILATION_CACHE_DIR"] = os.path.abspath(cache)
    proc = subprocess.run(cmd, env=env_vars)
    if proc.returncode != 0:
        raise SystemExit(f"{os.path.basename(cmd[1])} failed with exit status {proc.returncode}")
    with open(part) as f:
        res = json.load(f)
    os.remove(part)
    return res


def _brax_fair(a, env, seed, settings, budget, interval, part):
    s = dict(settings)
    if a.fast:
        s.update(num_envs=8, batch_size=8, num_minibatches=4, unroll_length=4)
    cmd = [a.brax_python, WORKER, "--env", env, "--backend", presets.resolve(env, "ppo")["backend"],
           "--seed", str(seed), "--num-timesteps", str(budget), "--eval-interval", str(interval),
           "--num-eval-envs", str(4 if a.fast else EVAL_ENVS), "--json", part,
           "--episode-length", str(_fair(a)["episode_length"])]
    for k, v in s.items():
        cmd += [f"--{k.replace('_', '-')}", str(v)]
    return _subprocess_json(cmd, part)


def _rejax_fair(a, env, seed, settings, budget, interval, part):
    c = dict(settings, env=f"brax/{env}", total_timesteps=budget, eval_freq=interval, normalize_observations=True,
             agent_kwargs={"activation": "tanh"},
             env_params={"backend": presets.resolve(env, "ppo")["backend"],
                         "episode_length": _fair(a)["episode_length"]})
    if a.fast:
        c.update(num_envs=4, num_steps=8, num_minibatches=2)
    cmd = [a.rejax_python, REJAX_WORKER, "--config", json.dumps(c), "--seed", str(seed),
           "--eval-envs", str(4 if a.fast else EVAL_ENVS), "--json", part]
    res = _subprocess_json(cmd, part)
    res["env"] = env
    return res


def _preset_hash(side, env):
    """What a pgjax side runs besides its tuned knobs (its preset), hashed: frozen with the choice."""
    return protocol.settings_hash(presets.resolve(env, side[len("pgjax_"):])) if side.startswith("pgjax_") else None


def _run_one(a, env, side, seed, settings, budget, interval, path, config=None, **extra):
    load, prov = common.loadavg(), _results.provenance(__file__, a.argv)   # the load and commit it starts from
    if side.startswith("pgjax_"):
        res = _pgjax_fair(a, env, side[len("pgjax_"):], seed, settings, budget, interval)
    elif side == "brax_ppo":
        res = _brax_fair(a, env, seed, settings, budget, interval, path + ".part")
    else:
        res = _rejax_fair(a, env, seed, settings, budget, interval, path + ".part")
    res.update(side=side, env=env, seed=seed, tuned_settings=settings, tuning_config=config,
               preset_hash=_preset_hash(side, env), load_before=load, **extra)
    common.write_json_atomic(path, {**prov, **res})


def _load(folder):
    out = []
    for name in sorted(os.listdir(folder)) if os.path.isdir(folder) else []:
        if name.endswith(".json"):
            with open(os.path.join(folder, name)) as f:
                out.append(json.load(f))
    return out


# --- controls: the physics per venv, and throughput with matched networks --------------------------

PHYSICS_WORKER = os.path.join(HERE, "physics_control.py")
CONTROL_ROUNDS = 3
MATCHED_HIDDEN = (64, 64)
"""Policy and critic sizes of the matched-network row: pgjax's presets' (and rejax's defaults), given
to Brax's PPO too in place of its 4 × 32 policy and 5 × 256 value network."""
THROUGHPUT_INTERVALS = 6
"""A throughput run: six intervals of about 60k env steps (each side's own multiple of its
iteration), published settings, evals only at the interval ends; steps/s as each worker reports it
(training alone, from the third interval on where the worker can tell)."""


def _iteration_steps(side, env, settings):
    if side.startswith("pgjax_"):
        s = presets.resolve(env, side[len("pgjax_"):], **{k: v for k, v in settings.items() if k in KNOBS[side]})
        return s["num_envs"] * s["num_steps"]
    if side == "brax_ppo":
        return settings["batch_size"] * settings["num_minibatches"] * settings["unroll_length"]
    return settings["num_envs"] * settings["num_steps"]


def controls(a, f):
    """``<out>/controls/``: the bare physics scan in each venv (``CONTROL_ROUNDS`` rounds, venv after
    venv inside each), then one throughput run per env and side with the default networks and one
    for Brax with ``MATCHED_HIDDEN`` (pgjax's and rejax's defaults are those sizes already)."""
    folder = os.path.join(a.out, "controls")
    venvs = {"pgjax": sys.executable, "brax": a.brax_python, "rejax": a.rejax_python}
    for env in a.envs.split(","):
        backend = presets.resolve(env, "ppo")["backend"]
        for r in range(1 if a.fast else CONTROL_ROUNDS):
            for venv, py in venvs.items():
                path = os.path.join(folder, f"physics-{env}-{venv}-round{r}.json")
                if not os.path.exists(path):
                    load, prov = common.loadavg(), _results.provenance(__file__, a.argv)   # as it starts
                    res = _subprocess_json([py, PHYSICS_WORKER, "--env", env, "--backend", backend, "--json",
                                            path + ".part"] + (["--steps", "20", "--reps", "1"] if a.fast else []),
                                           path + ".part")
                    common.write_json_atomic(path, {**prov, **res, "venv": venv,
                                                    "round": r, "load_before": load})
        runs = [(side, "default", published(side, env)) for side in a.sides.split(",")]
        if "brax_ppo" in a.sides.split(","):
            hidden = ",".join(map(str, MATCHED_HIDDEN))
            runs.append(("brax_ppo", "matched", dict(published("brax_ppo", env), policy_hidden=hidden,
                                                     value_hidden=hidden)))
        for side, network, settings in runs:
            path = os.path.join(folder, f"throughput-{env}-{side}-{network}.json")
            if not os.path.exists(path):
                it = _iteration_steps(side, env, settings)
                interval = f["interval"] if a.fast else -(-60_000 // it) * it
                print(f"[controls {env} {side} {network} networks]", file=sys.stderr, flush=True)
                _run_one(a, env, side, protocol.TUNING_SEEDS[0], settings,
                         (2 if a.fast else THROUGHPUT_INTERVALS) * interval, interval, path, network=network)


def controls_summary(folder):
    """Per env: each venv's physics steps/s (median over rounds) and its ratio to pgjax's venv; the
    train steps/s of each side with default and with matched networks and pgjax's ratio to Brax's."""
    out = {}
    for r in _load(folder):
        env = out.setdefault(r["env"], {"physics": {}, "throughput": {}})
        if "venv" in r:
            env["physics"].setdefault(r["venv"], {"steps_per_s": [], "load_before": [],
                                                  "jax": r["hardware"]["versions"].get("jax")})
            env["physics"][r["venv"]]["steps_per_s"].append(r["steps_per_s"])
            env["physics"][r["venv"]]["rounds"] = len(env["physics"][r["venv"]]["steps_per_s"])
            env["physics"][r["venv"]]["load_before"].append(r["load_before"])
        elif "network" in r:
            env["throughput"][f"{r['side']} ({r['network']})"] = {
                "train_steps_per_s": r.get("train_steps_per_s"), "load_before": r.get("load_before"),
                "compile_total_s": (r.get("compile") or {}).get("total_s")}
    for env in out.values():
        base = env["physics"].get("pgjax")
        ref = statistics.median(base["steps_per_s"]) if base else None
        for v in env["physics"].values():
            v["median_steps_per_s"] = statistics.median(v["steps_per_s"])
            v["ratio_to_pgjax_venv"] = v["median_steps_per_s"] / ref if ref else None
        t = env["throughput"]
        for net in ("default", "matched"):
            brax = (t.get(f"brax_ppo ({net})") or {}).get("train_steps_per_s")
            ours = (t.get("pgjax_ppo (default)") or {}).get("train_steps_per_s")
            env[f"pgjax_ppo_over_brax_{net}"] = ours / brax if ours and brax else None
    return out


def fair_summary(a, f):
    """summary.json: per env and side the held-out statistics, pairwise comparisons of pgjax's
    sides with each baseline, and the probability of improvement across envs."""
    runs = {}
    for r in _load(os.path.join(a.out, "heldout")):
        runs.setdefault(r["env"], {}).setdefault(r["side"], []).append(r)
    expected = sorted(_heldout_seeds(f))
    envs_out = {}
    for env, sides in sorted(runs.items()):
        row = {}
        for side, rs in sorted(sides.items()):
            finals = [r["curve"][-1]["eval_return"] for r in rs]
            lasts = [protocol.last_fraction(r["curve"]) for r in rs]
            mean_of = lambda get: statistics.fmean(get(r) for r in rs) if all(get(r) is not None for r in rs) else None
            stats = protocol.side_statistics(finals, lasts, seed=common.stats_seed(env, side))
            row[side] = {**stats, "seeds_run": sorted(r["seed"] for r in rs),
                         "final_per_seed": finals, "last10_per_seed": lasts,
                         "eval_steps": [c["env_steps"] for c in rs[0]["curve"]],
                         "wall_s": statistics.fmean(r["curve"][-1]["wall_s"] for r in rs),
                         "wall_without_eval_s": mean_of(lambda r: r.get("wall_without_eval_s")),
                         "compile_total_s": mean_of(lambda r: (r.get("compile") or {}).get("total_s")),
                         "load_before": [r.get("load_before") for r in rs],
                         "train_steps_per_s": statistics.fmean(r["train_steps_per_s"] for r in rs
                                                               if r.get("train_steps_per_s")) if any(
                             r.get("train_steps_per_s") for r in rs) else None}
        pairs = {}
        for ours in (s for s in row if s.startswith("pgjax_")):
            for base in (s for s in row if not s.startswith("pgjax_")):
                pairs[f"{ours} vs {base}"] = protocol.pairwise(
                    row[ours]["final_per_seed"], row[base]["final_per_seed"], row[ours]["final"]["iqm"],
                    row[base]["final"]["iqm"])
        steps = {json.dumps([c["env_steps"] for c in r["curve"]]) for rs in sides.values() for r in rs}
        # interim until every side has every held-out seed: its rows are shown, no aggregate or goal counts it
        complete = all(st["seeds_run"] == expected for st in row.values())
        envs_out[env] = {"sides": row, "pairs": pairs, "eval_steps_equal": len(steps) == 1, "complete": complete}
    poi = {}
    for ours in ("pgjax_ppo", "pgjax_trpo"):
        for base in ("brax_ppo", "rejax_ppo"):
            both = [e for e, r in envs_out.items() if r["complete"] and ours in r["sides"] and base in r["sides"]]
            if both:
                poi[f"{ours} vs {base}"] = {"envs": both, "poi": protocol.probability_of_improvement(
                    [envs_out[e]["sides"][ours]["final_per_seed"] for e in both],
                    [envs_out[e]["sides"][base]["final_per_seed"] for e in both])}
    ctrl = controls_summary(os.path.join(a.out, "controls"))
    summary = {**_results.provenance(__file__, a.argv), "fast": a.fast, "goals": fair_goals(runs, envs_out, ctrl),
               "protocol": {
        "eval_interval": f["interval"], "tune_steps": f["tune"] * f["interval"],
        "heldout_steps": f["heldout"] * f["interval"], "configs_per_side": f["configs"],
        "tuning_seeds": list(protocol.TUNING_SEEDS), "heldout_seeds": list(protocol.HELDOUT_SEEDS),
        "eval": f"deterministic policy, {4 if a.fast else EVAL_ENVS} envs, undiscounted return"},
        "frozen": _load(os.path.join(a.out, "frozen")), "envs": envs_out, "probability_of_improvement": poi,
        "controls": ctrl,
        "hardware": common.hardware_record(measure_speed=not a.fast)}
    common.write_json_atomic(os.path.join(a.out, "summary.json"), summary)
    for env, r in envs_out.items():
        for side, st in r["sides"].items():
            print(f"{env:12s} {side:11s} final IQM {st['final']['iqm'][0]:9.1f} "
                  f"[{st['final']['iqm'][1]:.1f}, {st['final']['iqm'][2]:.1f}]  mean {st['final']['mean']:9.1f} "
                  f"± {st['final']['sd']:.1f} (sample SD)")
        for pair, v in r["pairs"].items():
            print(f"{env:12s} {pair}: {v['verdict']} (Welch p {v['welch_p']:.3g}, Mann-Whitney p "
                  f"{v['mann_whitney_p']:.3g})")
    return summary


GOAL_WALL_RATIO = 0.5
GOAL_MATCHED_THROUGHPUT = 1.5


def _iqm_wall_curve(runs):
    """[(mean wall over seeds, IQM of the eval return over seeds)] at each eval all seeds share."""
    from pgjax.runner.stats import iqm
    n = min(len(r["curve"]) for r in runs)
    return [(statistics.fmean(r["curve"][i]["wall_s"] for r in runs),
             iqm([math.nan if r["curve"][i]["eval_return"] is None else r["curve"][i]["eval_return"] for r in runs]))
            for i in range(n)]


def fair_goals(runs, envs_out, ctrl):
    """Issue 29's goals from the held-out runs and the controls, each with its measured value:
    pgjax's held-out final IQM ≥ the best baseline's on every env and "ahead" on at least two;
    pgjax's wall to the best baseline's final IQM ≤ ``GOAL_WALL_RATIO`` × that baseline's wall;
    matched-network train steps/s ≥ ``GOAL_MATCHED_THROUGHPUT`` × Brax's. An env whose held-out
    seeds are not all run on every side is listed in ``interim`` and counts in no goal."""
    per_env = {}
    for env, r in envs_out.items():
        sides = r["sides"]
        if not r["complete"]:
            continue
        bases = [b for b in ("brax_ppo", "rejax_ppo") if b in sides]
        if "pgjax_ppo" not in sides or not bases:
            continue
        best = max(bases, key=lambda b: sides[b]["final"]["iqm"][0])
        target = sides[best]["final"]["iqm"][0]
        reach = next((w for w, y in _iqm_wall_curve(runs[env]["pgjax_ppo"]) if y >= target), None)
        base_wall = sides[best]["wall_s"]
        per_env[env] = {"best_baseline": best, "baseline_final_iqm": sides[best]["final"]["iqm"],
                        "pgjax_final_iqm": sides["pgjax_ppo"]["final"]["iqm"],
                        "iqm_ge_best": sides["pgjax_ppo"]["final"]["iqm"][0] >= target,
                        "verdict": r["pairs"][f"pgjax_ppo vs {best}"]["verdict"],
                        "wall_ratio_to_best_final": reach / base_wall if reach is not None else None}
    thr = {e: c.get("pgjax_ppo_over_brax_matched") for e, c in ctrl.items()}
    ratios = [v["wall_ratio_to_best_final"] for v in per_env.values()]
    measured = lambda ok: ok() if per_env else None   # None: no held-out env yet, not "not met"
    return {"per_env": per_env, "interim": [e for e, r in envs_out.items() if not r["complete"]],
            "iqm_ge_best_every_env": measured(lambda: all(v["iqm_ge_best"] for v in per_env.values())),
            "ahead_on": [e for e, v in per_env.items() if v["verdict"] == "ahead"],
            "ahead_on_two": measured(lambda: sum(v["verdict"] == "ahead" for v in per_env.values()) >= 2),
            "wall_ratio_at_most": GOAL_WALL_RATIO,
            "wall_ratio_met": measured(lambda: all(x is not None and x <= GOAL_WALL_RATIO for x in ratios)),
            "matched_throughput_at_least": GOAL_MATCHED_THROUGHPUT, "matched_throughput_ratio": thr,
            "matched_throughput_met": all(x is not None and x >= GOAL_MATCHED_THROUGHPUT for x in thr.values())
            if thr else None}


def parse_fair(argv):
    p = argparse.ArgumentParser(description="The locomotion benchmark under the fair protocol: each side "
                                "tunes the same number of configs on tuning seeds, then its frozen choice "
                                "trains 5 held-out seeds.")
    p.add_argument("--phase", choices=("tune", "heldout", "controls", "summary", "all"), default="all")
    p.add_argument("--envs", default=",".join(ENVS))
    p.add_argument("--sides", default=",".join(SIDES))
    p.add_argument("--out", default=None, help="default docs/results/locomotion/fair (--fast: benchmarks/out/…)")
    p.add_argument("--fast", action="store_true", help="tiny budgets, two configs: checks that it all runs")
    p.add_argument("--brax-python", default=os.path.join(HERE, ".venv-brax", "bin", "python"))
    p.add_argument("--rejax-python", default=REJAX_PY)
    a = p.parse_args(argv)
    a.argv = list(argv or [])
    a.out = a.out or (os.path.join(HERE, "out", "locomotion-fair-fast") if a.fast else FAIR_OUT)
    for e in a.envs.split(","):
        if e not in ENVS:
            p.error(f"--envs: {e!r} is not one of {', '.join(ENVS)}")
    for s in a.sides.split(","):
        if s not in SIDES:
            p.error(f"--sides: {s!r} is not one of {', '.join(SIDES)}")
    return a


def main(argv=None):
    if argv is None:
        argv = sys.argv[1:]
    if argv[:1] == ["--legacy"]:
        return legacy_main(argv[1:])
    a = parse_fair(argv)
    f = _fair(a)
    protocol.check_seeds(protocol.TUNING_SEEDS, protocol.HELDOUT_SEEDS)
    sides = a.sides.split(",")
    for env in a.envs.split(","):
        # side after side inside each config and seed, so that every side's timing meets the same
        # machine load (interleaved; each run records the load it started under)
        if a.phase in ("tune", "all"):
            for cid in range(f["configs"]):
                for seed in protocol.TUNING_SEEDS:
                    for side in sides:
                        _, role, settings = tuning_configs(side, env, f["configs"])[cid]
                        path = os.path.join(a.out, "tuning", f"{env}-{side}-config{cid}-seed{seed}.json")
                        if not os.path.exists(path):
                            print(f"[tune {env} {side} config {cid} ({role}) seed {seed}]", file=sys.stderr, flush=True)
                            _run_one(a, env, side, seed, settings, f["tune"] * f["interval"], f["interval"], path,
                                     config=cid)
            for side in sides:
                tuned = [{"config": int(x["tuning_config"]), "settings": x["tuned_settings"], "curve": x["curve"]}
                         for x in _load(os.path.join(a.out, "tuning")) if x["env"] == env and x["side"] == side]
                if len(tuned) == f["configs"] * len(protocol.TUNING_SEEDS):
                    protocol.freeze(a.out, env, side, protocol.choose(tuned))
        if a.phase in ("heldout", "all"):
            chosen = {}
            for side in sides:
                try:
                    chosen[side] = protocol.frozen_settings(a.out, env, side)
                    tuned_preset = {x.get("preset_hash") for x in _load(os.path.join(a.out, "tuning"))
                                    if x["env"] == env and x["side"] == side}
                    if tuned_preset != {_preset_hash(side, env)}:
                        raise ValueError(f"{env} {side}: pgjax's preset moved after its tuning runs")
                except ValueError as e:
                    print(f"locomotion: {e}", file=sys.stderr)
            for seed in _heldout_seeds(f):
                protocol.refuse_seen_seed(a.out, seed)
                for side, settings in chosen.items():
                    path = os.path.join(a.out, "heldout", f"{env}-{side}-seed{seed}.json")
                    if not os.path.exists(path):
                        print(f"[held-out {env} {side} seed {seed}]", file=sys.stderr, flush=True)
                        _run_one(a, env, side, seed, settings, f["heldout"] * f["interval"], f["interval"], path)
    if a.phase in ("controls", "all"):
        controls(a, f)
    fair_summary(a, f)
    return 0


if __name__ == "__main__":
    common.run_resumable(main, "locomotion")
