"""Short vmapped hyperparameter sweeps for a preset: points of ``HParams`` leaves × seeds, one program.

Prints, per point, the final and best eval return (mean ± std over seeds; a run whose params or
metrics went non-finite counts as diverged and scores nothing), and writes one JSON file with the
hardware record. Structural settings (``--set num_envs=128 hidden=64,64``) change the program, so
each ``--set`` is one sweep; numeric ``HParams`` leaves (``--grid lr=3e-4,1e-3 ent_coef=0,1e-3``)
are vmapped together.

    .venv/bin/python experiments/tune.py --env hopper --method ppo --steps 1000000 --seeds 2 \
        --grid lr=3e-4,1e-3 reward_scale=0.1,1 --set backend=spring normalize_obs=true
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import common

from pgjax.runner.xla_cpu import enable_sweep_hang_workaround

enable_sweep_hang_workaround()  # before JAX's first computation: vmapped runs on XLA:CPU

import numpy as np  # noqa: E402

from pgjax.registry import presets  # noqa: E402
from pgjax.runner import sweep  # noqa: E402


def _pairs(items, numeric=False):
    out = {}
    for item in items:
        if "=" not in item:
            raise SystemExit(f"error: expected NAME=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        out[k] = [float(x) for x in v.split(",")] if numeric else common.setting_value(v)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True)
    p.add_argument("--method", default="ppo")
    p.add_argument("--steps", type=int, default=1_000_000, help="env steps per run")
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--grid", nargs="*", default=[], help="HParams axes: NAME=V1,V2,...")
    p.add_argument("--set", nargs="*", default=[], help="structural overrides: NAME=VALUE")
    p.add_argument("--out", default=None, help="JSON file (default experiments/out/tune/...)")
    a = p.parse_args(argv)
    overrides = _pairs(a.set)
    try:
        cfg = presets.make_config(a.env, a.method, total_steps=a.steps, **overrides)
        points = sweep.expand(_pairs(a.grid, numeric=True))
        keys, hps = sweep.run_axis(cfg.hparams, points, a.seeds, a.seed)
    except ValueError as err:
        raise SystemExit(f"error: {err}")
    hw = common.hardware_record()
    print(common.hardware_line(hw), file=sys.stderr)
    print(f"{a.env}/{a.method}: {len(points)} points × {a.seeds} seeds, "
          f"{cfg.num_iterations // cfg.eval_every} chunks of "
          f"{cfg.num_envs * cfg.num_steps * cfg.eval_every:,} env steps", file=sys.stderr)
    t0 = time.perf_counter()

    def progress(c, row):
        ev = row["eval_return"].reshape(len(points), a.seeds)
        best = np.nanmax(np.nanmean(ev, 1)) if np.isfinite(ev).any() else float("nan")
        print(f"  chunk {c:>3}  {row['env_steps']:>10,} steps  {time.perf_counter() - t0:7.1f} s  "
              f"best point mean {best:8.1f}", file=sys.stderr, flush=True)

    res = sweep.run_sweep(cfg, keys, hps, on_chunk=progress)
    ev = res["eval_return"].reshape(len(res["eval_return"]), len(points), a.seeds)
    rows = []
    for i, pt in enumerate(points):
        fin, best = ev[-1, i], np.max(ev[1:, i], axis=0) if len(ev) > 1 else ev[-1, i]
        ok = np.isfinite(fin)
        rows.append(dict(pt, final_mean=float(np.mean(fin[ok])) if ok.any() else None,
                         final_std=float(np.std(fin[ok])) if ok.any() else None,
                         best_mean=float(np.mean(best[ok])) if ok.any() else None,
                         finite=int(ok.sum()), final_per_seed=[None if not np.isfinite(x) else float(x)
                                                              for x in fin]))
    steps_s = a.steps * len(points) * a.seeds / res["run_s"]
    print(f"compile {res['compile_s']:.1f} s, run {res['run_s']:.1f} s, "
          f"{steps_s:,.0f} env steps/s over all runs", file=sys.stderr)
    for r in sorted(rows, key=lambda r: -(r["final_mean"] if r["final_mean"] is not None else -1e30)):
        pt = " ".join(f"{k}={r[k]:g}" for k in points[0])
        fm = "diverged" if r["final_mean"] is None else f"{r['final_mean']:8.1f} ± {r['final_std']:6.1f}"
        bm = "" if r["best_mean"] is None else f"best {r['best_mean']:8.1f}"
        print(f"{pt:50s} final {fm}  {bm}  finite {r['finite']}/{a.seeds}")
    out = a.out or os.path.join(os.path.dirname(os.path.abspath(__file__)), "out", "tune",
                                f"{a.env}-{a.method}-{time.strftime('%Y%m%d-%H%M%S')}.json")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as f:
        json.dump({"env": a.env, "method": a.method, "steps": a.steps, "seeds": a.seeds,
                   "settings": cfg.recipe["settings"], "grid": a.grid, "rows": rows,
                   "eval_curve_mean": np.nanmean(ev, axis=2).tolist(),
                   "env_steps": res["env_steps"].tolist(), "compile_s": res["compile_s"],
                   "run_s": res["run_s"], "hardware": hw}, f, indent=1)
    print(f"wrote {out}", file=sys.stderr)


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:   # the sweep's JSON is written at the end only: nothing is kept
        print("tune: interrupted; nothing written", file=sys.stderr)
        sys.exit(130)
