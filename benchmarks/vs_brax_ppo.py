"""pgjax's on-policy training beside Brax's own PPO: wall time and env steps to an eval threshold.

For each env, one after the other on this machine and at the same CPU affinity:
  1. Brax PPO (``brax.training.agents.ppo.train``) in its own venv, ``benchmarks/.venv-brax``
     (``benchmarks/setup_brax_venv.sh``; Brax's trainers crash under pgjax's jax 0.10), started as a
     subprocess running ``benchmarks/brax_ppo_worker.py``: 256 envs, unroll 5, 8 minibatches × 4
     updates, batch 1024, lr 3e-4, γ 0.97, entropy 1e-2, reward scaling 10, normalised observations;
  2. pgjax with its env's preset (``pgjax.registry.presets.make_config``, i.e. what ``pgjax train``
     runs) for each estimator in ``--estimators`` (default ``ppo`` and ``gae``), 1 seed, run chunk
     by chunk (``pgjax.agents.train.make_parts``: ``init`` and ``run_chunk`` jitted, compiled ahead of time
     and timed separately), one eval per chunk.
Both sides use the same backend (mjx), episode length (1000), eval envs (16, deterministic policy)
and eval interval in env steps (40,960: Brax's env steps per training step), and stop after the
first eval at or above the threshold (``--full`` runs the whole budgets).

Measured per side: wall seconds from the start of training (``ppo.train`` called / pgjax's
``init`` jitted; env construction excluded on both) to the first eval ≥ threshold, env steps
then, training env steps/s (evals and compile excluded: Brax's ``training/sps`` after the first
epochs; pgjax's chunk time minus a separately timed eval), and compile: pgjax's is timed
directly (``init`` + ahead-of-time compile of ``run_chunk``), Brax's is an estimate (wall minus
epochs × steady epoch time minus evals × steady eval time). The pgjax estimator with the lower
wall time to threshold is the one the ratios use ("pgjax best").

    .venv/bin/python benchmarks/vs_brax_ppo.py                      # full: tens of minutes on 2 cores
    .venv/bin/python benchmarks/vs_brax_ppo.py --envs inverted_pendulum
    .venv/bin/python benchmarks/vs_brax_ppo.py --fast               # tiny budgets: checks it all runs
    .venv/bin/python benchmarks/vs_brax_ppo.py --rescore benchmarks/out/vs_brax_ppo.json \
        --envs inverted_double_pendulum --threshold 1500                # a saved run at another threshold
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time

import common
from results import provenance

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_BRAX_PY = os.path.join(HERE, ".venv-brax", "bin", "python")
WORKER = os.path.join(HERE, "brax_ppo_worker.py")

# Thresholds and Brax budgets. inverted_pendulum: 950 of a maximum 1000. inverted_double_pendulum
# (≈ 9.35 per step at most): 7000, a level both are expected to reach; the double-pendulum numbers
# (threshold and Brax's budget) are to be confirmed by a full run on an otherwise idle machine.
BENCH = {
    "inverted_pendulum": dict(threshold=950.0, brax_steps=2_000_000),
    "inverted_double_pendulum": dict(threshold=7000.0, brax_steps=5_000_000),
}
EVAL_INTERVAL = 40_960   # env steps between evals, both sides (= Brax's 1024 × 8 × 5 per training step)
EVAL_ENVS = 16

FAST_BRAX = dict(num_timesteps=1920, num_envs=32, batch_size=32, num_minibatches=4, num_evals=4,
                 num_eval_envs=4, episode_length=200)
FAST_PGJAX = dict(num_envs=16, num_steps=8, num_iterations=6, eval_every=2, episode_length=200,
                  eval_envs=4)


def first_reaching(curve, threshold):
    """The first curve row whose eval return is ≥ threshold, or None."""
    return next((r for r in curve if r["eval_return"] >= threshold), None)


# --- Brax side (subprocess in .venv-brax) --------------------------------------------------------

def run_brax(env_name, a, threshold):
    if not os.path.exists(a.brax_python):
        raise SystemExit(f"no interpreter at {a.brax_python}: run `bash benchmarks/setup_brax_venv.sh` "
                         "(or pass --brax-python, or --skip-brax)")
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "brax.json")
        cmd = [a.brax_python, WORKER, "--env", env_name, "--backend", a.backend, "--seed", str(a.seed),
               "--json", out]
        if a.fast:
            for k, v in FAST_BRAX.items():
                cmd += [f"--{k.replace('_', '-')}", str(v)]
        else:
            cmd += ["--num-timesteps", str(a.brax_steps or BENCH[env_name]["brax_steps"]),
                    "--eval-interval", str(EVAL_INTERVAL), "--num-eval-envs", str(EVAL_ENVS)]
        if not a.full:
            cmd += ["--threshold", str(threshold)]
        env = dict(os.environ)
        env.pop("JAX_COMPILATION_CACHE_DIR", None)   # cold compiles unless --cache
        if a.cache:
            env["JAX_COMPILATION_CACHE_DIR"] = os.path.abspath(a.cache)
        print(f"[brax {env_name}] {' '.join(cmd[1:])}", flush=True)
        # jaxlib 0.9.2 logs two lines per executable loaded from the persistent cache: "Target
        # machine feature +prefer-no-gather is not supported" (an LLVM tuning flag, not an ISA
        # feature; the cache was written on this host) and "Assume version compatibility". Those
        # lines are dropped, the rest passed on.
        proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
        dropped = 0
        for line in proc.stderr:
            if "cpu_aot_loader.cc" in line or "Assume version compatibility" in line:
                dropped += 1
            else:
                sys.stderr.write(line)
                sys.stderr.flush()
        if proc.wait() != 0:
            raise SystemExit(f"brax worker failed with exit status {proc.returncode}")
        if dropped:
            print(f"[brax {env_name}] ({dropped} jaxlib 'Loading XLA:CPU AOT result' cache-load "
                  "messages dropped)", file=sys.stderr)
        with open(out) as f:
            res = json.load(f)
    reached = first_reaching(res["curve"], threshold)
    return {"side": "brax", "method": "brax ppo", "threshold": threshold,
            "wall_to_threshold_s": reached["wall_s"] if reached else None,
            "steps_to_threshold": reached["env_steps"] if reached else None,
            "train_steps_per_s": res["train_steps_per_s"], "compile_s": res["overhead_s"],
            "compile_kind": "estimate: wall − epochs × steady epoch − evals × steady eval",
            "best_eval": max(r["eval_return"] for r in res["curve"]),
            "total_wall_s": res["total_wall_s"], "env_steps": res["env_steps"], "curve": res["curve"],
            "worker": {k: v for k, v in res.items() if k != "curve"}}


# --- pgjax side (this process) ------------------------------------------------------------------

def pgjax_config(env_name, estimator, a):
    """(TrainConfig, its settings) from the env's preset (what ``pgjax train`` runs), eval interval
    matched to Brax."""
    from pgjax.registry import presets
    d = presets.defaults(env_name, estimator)
    if a.fast:
        d.update(FAST_PGJAX)
    per_iter = d["num_envs"] * d["num_steps"]
    eval_every = d["eval_every"] if a.fast else max(1, round(EVAL_INTERVAL / per_iter))
    steps = a.pgjax_steps or d["num_iterations"] * per_iter
    cfg = presets.make_config(env_name, estimator, total_steps=steps, backend=a.backend,
                              eval_envs=d["eval_envs"] if a.fast else EVAL_ENVS,
                              eval_every=eval_every, episode_length=d["episode_length"],
                              num_envs=d["num_envs"], num_steps=d["num_steps"])
    return cfg, cfg.recipe["settings"]


def run_pgjax(env_name, estimator, a, threshold):
    import jax
    import numpy as np
    from pgjax.agents.rollout import evaluate
    from pgjax.agents.train import make_parts, seed_keys

    cfg, d = pgjax_config(env_name, estimator, a)
    hp = cfg.hparams
    key = seed_keys(a.seed, 1)[0]
    steps_per_chunk = cfg.num_envs * cfg.num_steps * cfg.eval_every
    num_chunks = cfg.num_iterations // cfg.eval_every
    print(f"[pgjax {env_name}/{estimator}] {cfg.num_envs} envs × {cfg.num_steps} steps, "
          f"{cfg.num_epochs}×{cfg.num_minibatches} minibatch epochs, lr {hp.lr}, γ {hp.gamma}, "
          f"{num_chunks} chunks of {steps_per_chunk:,} env steps", flush=True)

    t_start = time.perf_counter()
    init, run_chunk = make_parts(cfg)
    runner = jax.block_until_ready(jax.jit(init)(key, hp))
    compiled = jax.jit(run_chunk, donate_argnums=0).lower(runner, hp).compile()
    compile_s = time.perf_counter() - t_start
    print(f"[pgjax {env_name}/{estimator}] compiled in {compile_s:.1f} s", file=sys.stderr, flush=True)
    curve, chunk_s = [], []
    for c in range(num_chunks):
        t = time.perf_counter()
        runner, m = compiled(runner, hp)
        m = jax.device_get(m)                       # blocks on the chunk
        chunk_s.append(time.perf_counter() - t)
        row = {"env_steps": (c + 1) * steps_per_chunk, "wall_s": time.perf_counter() - t_start,
               "eval_return": float(np.mean(m["eval_return"])),
               "train_return": float(m["iter"]["train_return"][-1])}
        curve.append(row)
        print(f"[pgjax {env_name}/{estimator}] step {row['env_steps']:>9,}  wall {row['wall_s']:7.1f}s  "
              f"eval {row['eval_return']:8.1f}  chunk {chunk_s[-1]:.2f}s", file=sys.stderr, flush=True)
        if not a.full and row["eval_return"] >= threshold:
            break
    total_wall = time.perf_counter() - t_start

    # The eval inside each chunk, timed on its own so the train rate excludes it like Brax's sps.
    ev = jax.jit(lambda p, k: evaluate(cfg.env, cfg.policy, p, k, cfg.eval_envs, cfg.eval_steps,
                                       cfg.action_to_env))
    p_pol = runner.params["policy"]
    jax.block_until_ready(ev(p_pol, key))
    eval_times = []
    for i in range(2):
        t = time.perf_counter()
        jax.block_until_ready(ev(p_pol, jax.random.fold_in(key, i)))
        eval_times.append(time.perf_counter() - t)
    eval_s = min(eval_times)
    med_chunk = statistics.median(chunk_s)
    train_s = max(med_chunk - eval_s, 1e-9)
    reached = first_reaching(curve, threshold)
    return {"side": "pgjax", "method": f"pgjax {estimator}", "estimator": estimator,
            "threshold": threshold,
            "wall_to_threshold_s": reached["wall_s"] if reached else None,
            "steps_to_threshold": reached["env_steps"] if reached else None,
            "train_steps_per_s": steps_per_chunk / train_s, "compile_s": compile_s,
            "compile_kind": "measured: jit(init) + AOT compile of run_chunk",
            "overhead_s": total_wall - len(chunk_s) * med_chunk,
            "best_eval": max(r["eval_return"] for r in curve), "total_wall_s": total_wall,
            "env_steps": curve[-1]["env_steps"], "chunk_s": chunk_s, "eval_s": eval_s,
            "curve": curve,
            "config": {"num_envs": cfg.num_envs, "num_steps": cfg.num_steps,
                       "num_iterations": cfg.num_iterations, "eval_every": cfg.eval_every,
                       "eval_envs": cfg.eval_envs, "eval_steps": cfg.eval_steps,
                       "num_epochs": cfg.num_epochs, "num_minibatches": cfg.num_minibatches,
                       "anneal_lr": cfg.anneal_lr, "hparams": hp._asdict(),
                       "hidden": list(d["hidden"])}}


# --- report ---------------------------------------------------------------------------------------

def _best_pgjax(rows):
    """The pgjax row with the lowest wall time to threshold (else the highest best eval)."""
    reached = [r for r in rows if r["wall_to_threshold_s"] is not None]
    if reached:
        return min(reached, key=lambda r: r["wall_to_threshold_s"])
    return max(rows, key=lambda r: r["best_eval"])


def _fmt(v, spec):
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def _ratio(a, b):
    return None if a is None or b is None or b == 0 else a / b


def table(results) -> str:
    lines = ["| env | side | wall to threshold (s) | env steps to threshold | train env steps/s | "
             "compile (s) | best eval | total wall (s) |", "|---|---|---|---|---|---|---|---|"]
    for env_name, res in results.items():
        for r in ([res["brax"]] if res["brax"] else []) + res["pgjax"]:
            best = " (best)" if res["pgjax_best"] == r["method"] else ""
            lines.append(f"| {env_name} (≥ {r['threshold']:g}) | {r['method']}{best} | "
                         f"{_fmt(r['wall_to_threshold_s'], '.1f')} | {_fmt(r['steps_to_threshold'], ',')} | "
                         f"{_fmt(r['train_steps_per_s'], ',.0f')} | {_fmt(r['compile_s'], '.1f')} | "
                         f"{r['best_eval']:.1f} | {r['total_wall_s']:.1f} |")
        if res["ratios"]:
            q = res["ratios"]
            lines.append(f"| {env_name} | **pgjax best / Brax** | {_fmt(q['wall_to_threshold'], '.2f')} | "
                         f"{_fmt(q['steps_to_threshold'], '.2f')} | {_fmt(q['train_steps_per_s'], '.2f')} | "
                         f"{_fmt(q['compile'], '.2f')} | | |")
    return "\n".join(lines)


def plot(results, path):
    plt = common.pyplot()
    n = len(results)
    fig, axes = plt.subplots(2, n, figsize=(5.5 * n, 7), squeeze=False)
    for j, (env_name, res) in enumerate(results.items()):
        for r in ([res["brax"]] if res["brax"] else []) + res["pgjax"]:
            xs_w = [c["wall_s"] for c in r["curve"]]
            xs_s = [c["env_steps"] for c in r["curve"]]
            ys = [c["eval_return"] for c in r["curve"]]
            axes[0, j].plot(xs_w, ys, marker=".", label=r["method"])
            axes[1, j].plot(xs_s, ys, marker=".", label=r["method"])
        for ax, xl in ((axes[0, j], "wall s (incl. compile)"), (axes[1, j], "env steps")):
            ax.axhline(res["threshold"], color="grey", ls=":", lw=1)
            ax.set_xlabel(xl)
            ax.set_ylabel("eval return")
            ax.set_title(env_name)
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def compare(brax, rows, threshold):
    """One env's result: the pgjax row with the lowest wall to threshold, and its ratios to Brax."""
    best = _best_pgjax(rows)
    ratios = None
    if brax:
        ratios = {"wall_to_threshold": _ratio(best["wall_to_threshold_s"], brax["wall_to_threshold_s"]),
                  "steps_to_threshold": _ratio(best["steps_to_threshold"], brax["steps_to_threshold"]),
                  "train_steps_per_s": _ratio(best["train_steps_per_s"], brax["train_steps_per_s"]),
                  "compile": _ratio(best["compile_s"], brax["compile_s"])}
    return {"threshold": threshold, "brax": brax, "pgjax": rows, "pgjax_best": best["method"],
            "ratios": ratios}


def rethreshold(row, threshold):
    """``row`` scored at another threshold from its recorded learning curve.

    Valid for any threshold when the run used its whole budget (it reached none), and for a lower
    threshold otherwise (a run stopped at its first eval ≥ the old threshold holds every eval
    before it).
    """
    stopped_early = row["wall_to_threshold_s"] is not None and row["env_steps"] == row["steps_to_threshold"]
    if stopped_early and threshold > row["threshold"]:
        raise SystemExit(f"{row['method']} stopped at its first eval ≥ {row['threshold']:g}; it cannot be "
                         f"scored at a higher threshold {threshold:g}: rerun with --threshold or --full")
    reached = first_reaching(row["curve"], threshold)
    return {**row, "threshold": threshold, "wall_to_threshold_s": reached["wall_s"] if reached else None,
            "steps_to_threshold": reached["env_steps"] if reached else None}


def rescore(a, argv=None):
    """``--rescore FILE``: the table of a saved run at ``--threshold`` (for the envs in ``--envs``); the
    saved run's commit and command stay, the rescoring's own are added as ``rescored_by``."""
    with open(a.rescore) as f:
        saved = json.load(f)
    results = {}
    for env_name, res in saved["results"].items():
        if env_name not in a.envs:
            continue
        thr = a.threshold if a.threshold is not None else res["threshold"]
        brax = rethreshold(res["brax"], thr) if res["brax"] else None
        results[env_name] = compare(brax, [rethreshold(r, thr) for r in res["pgjax"]], thr)
    hw = saved["hardware"]
    print(f"rescored {a.rescore} (measured on {hw.get('cpu_model', hw.get('processor'))}, {hw['cpu_count']} "
          f"CPUs, load average at "
          f"start {hw['loadavg']}, at end {saved.get('loadavg_end')})")
    print(table(results))
    out = os.path.splitext(a.rescore)[0] + "_rescored.json"
    with open(out, "w") as f:
        json.dump({**saved, "results": results, "rescored_from": a.rescore,
                   "rescored_by": provenance(__file__, argv)}, f, indent=1)
    print(f"saved {out}")
    return results


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=list(BENCH), choices=list(BENCH))
    p.add_argument("--estimators", nargs="+", default=["ppo", "gae"])
    p.add_argument("--backend", default="mjx")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threshold", type=float, default=None, help="override the per-env threshold")
    p.add_argument("--brax-steps", type=int, default=None, help="override Brax's env-step budget")
    p.add_argument("--pgjax-steps", type=int, default=None,
                   help="override pgjax's env-step budget (default: the CLI's per-env iterations)")
    p.add_argument("--full", action="store_true", help="run the whole budgets (no stop at threshold)")
    p.add_argument("--skip-brax", action="store_true", help="pgjax side only")
    p.add_argument("--brax-python", default=DEFAULT_BRAX_PY)
    p.add_argument("--cache", default=None,
                   help="persistent XLA compilation cache dir for both sides (default off; --fast: .jax_cache)")
    p.add_argument("--fast", action="store_true",
                   help="tiny budgets, inverted_pendulum, pgjax ppo only (unless --envs/--estimators): "
                        "checks that everything runs; its numbers mean nothing")
    p.add_argument("--out", default=os.path.join(HERE, "out"))
    p.add_argument("--rescore", metavar="JSON", default=None,
                   help="print the table of a saved run (its JSON) at --threshold instead of running")
    a = p.parse_args(argv)
    given = argv if argv is not None else sys.argv[1:]
    if a.fast:
        if "--envs" not in given:
            a.envs = ["inverted_pendulum"]
        if "--estimators" not in given:
            a.estimators = ["ppo"]
        a.cache = a.cache if a.cache is not None else ".jax_cache"
        a.full = True          # tiny budgets reach no threshold: run every chunk

    common.use_compilation_cache(a.cache)
    hw = common.hardware_record(measure_speed=not (a.fast or a.rescore))
    print(common.hardware_line(hw), flush=True)
    if a.cache:
        print(f"compilation cache: {a.cache} (compile figures are not cold)", flush=True)
    if a.rescore:
        return rescore(a, argv)
    results = {}
    for env_name in a.envs:
        thr = a.threshold if a.threshold is not None else BENCH[env_name]["threshold"]
        brax = None if a.skip_brax else run_brax(env_name, a, thr)
        rows = [run_pgjax(env_name, est, a, thr) for est in a.estimators]
        results[env_name] = compare(brax, rows, thr)
    hw_end = common.loadavg()
    print()
    print(f"{common.hardware_line(hw)}; load average at end {hw_end}")
    print(table(results))
    print("\ncompile: pgjax measured (jit init + AOT compile of run_chunk); Brax estimated (wall − "
          "epochs × steady epoch − evals × steady eval). train env steps/s exclude evals and compile.")
    os.makedirs(a.out, exist_ok=True)
    name = "vs_brax_ppo_fast" if a.fast else "vs_brax_ppo"
    with open(os.path.join(a.out, name + ".json"), "w") as f:
        json.dump({**provenance(__file__, argv), "args": vars(a), "hardware": hw, "loadavg_end": hw_end,
                   "results": results}, f, indent=1)
    plot(results, os.path.join(a.out, name + ".png"))
    print(f"saved {a.out}/{name}.json and {name}.png")
    return results


if __name__ == "__main__":
    main()
