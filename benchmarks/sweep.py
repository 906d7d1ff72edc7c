"""``pgjax sweep`` against the same runs one after another, on 2 simulated CPU devices and on 2 processes.

Per per-run batch (``--num-envs``, default the ``inverted_pendulum`` preset's 64 and a small 16),
one 16-config × 4-seed ``gae`` sweep on ``inverted_pendulum`` (lr × λ, the preset otherwise, a
short budget: ``--iterations`` updates, evaluated at the start and the end), each side a fresh
``python -m pgjax sweep`` process without a compilation cache, in this order:

  * ``sequential``: ``--batch 1`` — the 64 runs one after another through one compiled program;
  * ``vmapped``: ``--batch auto`` — the measured batching rule (``pgjax.runner.sweep.choose_batch``);
  * ``vmapped-all``: ``--batch 64`` — every run in one group;
  * ``2 devices``: the rule's batch on ``--xla_force_host_platform_device_count=2`` (each group's
    run axis split over the two devices);
  * ``2 processes``: the rule's batch, ``--num-processes 2`` on localhost (``jax.distributed``),
    whose merged ``sweep.csv`` and metrics rows must equal the one-process ``vmapped`` sweep's.

Reported per side: the training time (the run directories' ``run_s``: chunks and evaluations,
compile excluded), the process wall time, and the speed-up over ``sequential`` on both; plus the
per-run cost of a training iteration at batch 1 and 16 (``probe_costs``), which says whether the
per-run cost falls with batch (an accelerator) or is flat (MJX on a CPU). JSON in ``--out``.

    .venv/bin/python benchmarks/sweep.py              # ≈ 15 minutes on 2 idle cores
    .venv/bin/python benchmarks/sweep.py --fast       # tiny: checks that it runs
"""
from __future__ import annotations

import argparse
import csv
import glob
import json
import os
import re
import subprocess
import sys
import time

import common

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
DEFAULT_OUT = os.path.join(ROOT, "docs", "results", "sweep")
GRID = ["lr=3e-4,1e-3,3e-3,1e-2", "lam=0.8,0.9,0.95,1.0"]


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="inverted_pendulum")
    p.add_argument("--num-envs", default="64,16", help="per-run batches (comma-separated)")
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--iterations", type=int, default=8)
    p.add_argument("--sides", default="sequential,vmapped,vmapped-all,2 devices,2 processes")
    p.add_argument("--other-sides", default="sequential,vmapped,vmapped-all",
                   help="sides at the --num-envs after the first (the parallel sides run at the first only)")
    p.add_argument("--out", default=DEFAULT_OUT)
    p.add_argument("--fast", action="store_true", help="tiny grid and budget (a smoke test)")
    return p.parse_args(argv)


def _run_side(side, base, work, rule_batch):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)
    out = os.path.join(work, side.replace(" ", "-"))
    batch = {"sequential": "1", "vmapped": "auto", "vmapped-all": "64"}.get(side, str(rule_batch))
    cmd = base + ["--out", out, "--batch", batch]
    t0 = time.perf_counter()
    if side == "2 processes":
        procs = [subprocess.Popen(cmd + ["--num-processes", "2",
                                         "--process-id", str(i)], env=env, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True) for i in range(2)]
        res = [p.communicate() for p in procs]
        codes = [p.returncode for p in procs]
        err = res[0][1] + res[1][1]
    else:
        if side == "2 devices":
            env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
        r = subprocess.run(cmd, env=env, capture_output=True, text=True)
        codes, err = [r.returncode], r.stderr
    wall = time.perf_counter() - t0
    refused = next((ln for ln in err.splitlines() if ln.startswith("pgjax: error:")), None)
    if codes == [2] and refused:      # e.g. several CPU devices with Brax physics: refused in one line
        return {"side": side, "refused": refused, "wall_s": wall, "train_s": None, "batch_arg": batch}
    if any(codes):
        raise SystemExit(f"{side}: pgjax sweep failed ({codes}):\n{err[-3000:]}")
    per_proc = {}   # process -> (run_s, compile_s) summed over its program dirs; processes run side by side
    for d in glob.glob(os.path.join(out, "runs", "*")):
        with open(os.path.join(d, "summary.json")) as f:
            s = json.load(f)
        m = re.search(r"-proc(\d+)of\d+$", d)
        r0, c0 = per_proc.get(m.group(1) if m else "0", (0.0, 0.0))
        per_proc[m.group(1) if m else "0"] = (r0 + s["run_s"], c0 + s["compile_s"])
    run_s = max(r for r, _ in per_proc.values())
    compile_s = max(c for _, c in per_proc.values())
    batch_line = next((ln for ln in err.splitlines() if ln.startswith("sweep:")), "")
    return {"side": side, "out": out, "wall_s": wall, "train_s": run_s, "compile_s": compile_s,
            "batch_arg": batch, "sweep_line": batch_line,
            "rule_lines": [ln for ln in err.splitlines() if ln.startswith("batching rule")]}


def _metrics(out):
    rows = {}
    for path in glob.glob(os.path.join(out, "runs", "*", "metrics.csv")):
        with open(path, newline="") as f:
            for r in csv.DictReader(f):
                rows[(r["config"], r["seed"], r["iteration"])] = r
    return rows


def _sweep_csv(out):
    with open(os.path.join(out, "sweep.csv"), newline="") as f:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]


def _save(a, grid, results, hw):
    rec = {"env": a.env, "method": "gae", "grid": grid, "seeds": a.seeds, "results": results, "hardware": hw,
           "when": time.strftime("%Y-%m-%d %H:%M")}
    path = os.path.join(a.out, f"sweep-{a.env}.json")
    with open(path + ".tmp", "w") as f:
        json.dump(rec, f, indent=1)
    os.replace(path + ".tmp", path)
    return path


def main(argv=None):
    a = parse_args(argv)
    from pgjax import envs
    known = {"sequential", "vmapped", "vmapped-all", "2 devices", "2 processes"}
    try:
        sizes = [int(x) for x in a.num_envs.split(",")]
    except ValueError:
        raise SystemExit(f"error: --num-envs: expected comma-separated integers, got {a.num_envs!r}") from None
    bad = sorted(set(a.sides.split(",")) - known) + sorted(set(a.other_sides.split(",")) - known)
    if a.env not in envs.ENVS or bad or min(sizes) < 1 or a.seeds < 1 or a.iterations < 1:
        raise SystemExit(f"error: bad arguments (env {a.env!r} must be one of pgjax list's envs; sides from "
                         f"{', '.join(sorted(known))}{'; unknown ' + ', '.join(bad) if bad else ''}; "
                         "--num-envs, --seeds, --iterations positive)")
    from pgjax.runner.xla_cpu import enable_sweep_hang_workaround
    enable_sweep_hang_workaround()   # the probe below vmaps 16 MJX runs in this process (it hung without)
    from pgjax.registry import presets
    from pgjax.runner import sweep
    if a.fast:
        a.num_envs, a.seeds, a.iterations = "8", 2, 2
        grid = ["lr=1e-3,3e-3", "lam=0.9,0.95"]
        a.out = os.path.join(HERE, "out", "sweep-fast") if a.out == DEFAULT_OUT else a.out
    else:
        grid = GRID
    hw = common.hardware_record(measure_speed=not a.fast)
    print(common.hardware_line(hw), file=sys.stderr)
    os.makedirs(a.out, exist_ok=True)
    results = []
    for j, n in enumerate(int(x) for x in a.num_envs.split(",")):
        sides = a.sides.split(",") if j == 0 else a.other_sides.split(",")
        over = dict(num_envs=n, num_iterations=a.iterations, eval_every=a.iterations,
                    **({"episode_length": 100, "eval_envs": 2} if a.fast else {}))
        settings = [f"--{k.replace('_', '-')}={v}" for k, v in over.items()]
        base = [sys.executable, "-m", "pgjax", "sweep", "--env", a.env, "--method", "gae", "--grid", *grid,
                "--seeds", str(a.seeds), *settings, "--quiet", "--cache", ""]
        cfg = presets.make_config(a.env, "gae", **over)
        costs = sweep.probe_costs(cfg, [1, 16])
        rule_batch = 16   # replaced by the batch the vmapped side's own rule chooses
        work = os.path.join(a.out, f"work-{a.env}-{n}envs")
        sides_res = []
        for side in sides:
            if os.path.exists(os.path.join(work, side.replace(" ", "-"))):
                import shutil
                shutil.rmtree(os.path.join(work, side.replace(" ", "-")))
            print(f"[{n} envs per run] {side} …", file=sys.stderr, flush=True)
            sides_res.append(_run_side(side, base, work, rule_batch))
            if side == "vmapped":     # the batch the sweep's own rule chose: the later sides use it
                m = re.search(r"batches \{0: (\d+)\}", sides_res[-1]["sweep_line"])
                rule_batch = int(m.group(1)) if m else rule_batch
            r = sides_res[-1]
            print(f"  refused: {r['refused']}" if r.get("refused") else
                  f"  train {r['train_s']:.1f} s, wall {r['wall_s']:.1f} s; {r['sweep_line']}",
                  file=sys.stderr, flush=True)
        by = {r["side"]: r for r in sides_res}
        check = None
        if "vmapped" in by and "2 processes" in by:
            same = _metrics(by["vmapped"]["out"]) == _metrics(by["2 processes"]["out"]) and \
                _sweep_csv(by["vmapped"]["out"]) == _sweep_csv(by["2 processes"]["out"])
            check = bool(same)
        seq = by.get("sequential")
        for r in sides_res:
            ok = seq and r.get("train_s")
            r["speedup_train"] = seq["train_s"] / r["train_s"] if ok else None
            r["speedup_wall"] = seq["wall_s"] / r["wall_s"] if ok else None
        results.append({"num_envs": n, "runs": 16 * a.seeds, "iterations": a.iterations,
                        "seconds_per_run_at_batch": {str(k): v for k, v in costs.items()},
                        "per_env_cost_ratio_16_vs_1": costs[16] / costs[1], "rule_batch": rule_batch,
                        "two_processes_identical_to_one": check, "sides": sides_res})
        _save(a, grid, results, hw)   # after every setting: an interrupted benchmark keeps the finished ones
    path = _save(a, grid, results, hw)
    rows = []
    for res in results:
        regime = "falls with batch" if res["per_env_cost_ratio_16_vs_1"] < 0.8 else "flat or rising"
        for r in res["sides"]:
            if r.get("refused"):
                rows.append([res["num_envs"], r["side"], r["batch_arg"], "refused", "—", "—", "—", r["refused"][:60]])
                continue
            rows.append([res["num_envs"], r["side"], r["batch_arg"], f"{r['train_s']:.1f}", f"{r['wall_s']:.1f}",
                         f"{r['speedup_train']:.2f}×", f"{r['speedup_wall']:.2f}×",
                         f"{res['per_env_cost_ratio_16_vs_1']:.2f} ({regime})"])
    common.print_table("pgjax sweep vs one after another (16 configs × seeds)",
                       ["envs/run", "side", "--batch", "train s", "wall s", "speed-up train", "speed-up wall",
                        "per-run iteration cost 16 vs 1"], rows)
    for res in results:
        print(f"{res['num_envs']} envs: 2 processes identical to one: {res['two_processes_identical_to_one']}")
    print(f"written {path}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        print("sweep benchmark: interrupted (nothing written for the setting in progress)", file=sys.stderr,
              flush=True)
        os._exit(130)   # a normal exit segfaulted in JAX's teardown while a compile was in flight (seen)
