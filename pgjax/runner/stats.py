"""Statistics of a sweep over seeds: point and interval estimates, ``sweep.csv`` and its figures.

``interval_estimates`` gives the mean, median and interquartile mean (IQM) of a set of per-seed
scores with 95% percentile-bootstrap confidence intervals, the estimators of Agarwal et al., "Deep
RL at the edge of the statistical precipice" (NeurIPS 2021). One env is one task, so their
stratified bootstrap is a plain one: seeds are resampled with replacement. The resampling is drawn
from a NumPy ``Generator`` seeded by the caller, so an interval is a function of (scores, reps,
seed, confidence) alone and a sweep's merge is deterministic. Only finite scores count: a diverged
run's score is NaN and is reported as diverged, never averaged in.

``summarise_sweep(out)`` reads every run directory of a ``pgjax sweep`` (``OUT/runs/*/metrics.csv``,
rows labelled by config and seed), and writes ``OUT/sweep.csv`` (one row per config, sorted by
config id: a deterministic merge, whichever process trained which run) and ``OUT/figures/``.
"""
from __future__ import annotations

import csv
import glob
import json
import math
import os
from typing import Dict, List, Mapping, Optional, Sequence

import numpy as np

STATISTICS = ("mean", "median", "iqm")

IQM_TRIM = 0.25
"""The fraction of the scores the IQM drops at each end (the lowest and the highest quarter)."""


def iqm(x) -> float:
    """Interquartile mean of all the scores in ``x`` (any shape, flattened: runs × tasks pooled, as
    rliable's ``aggregate_iqm``): ``scipy.stats.trim_mean(x, 0.25)``."""
    from scipy.stats import trim_mean   # scipy.stats adds ~0.6 s to every CLI start
    return float(trim_mean(np.asarray(x, float).reshape(-1), IQM_TRIM))


def _statistics(samples: np.ndarray) -> np.ndarray:
    """``[..., 3]``: mean, median and IQM along the last axis of ``samples [..., n]``."""
    from scipy.stats import trim_mean   # scipy.stats adds ~0.6 s to every CLI start
    return np.stack([samples.mean(-1), np.median(samples, -1), trim_mean(samples, IQM_TRIM, axis=-1)], -1)


def bootstrap_statistics(x: np.ndarray, reps: int, seed: int) -> np.ndarray:
    """``[reps, 3]``: the mean, median and IQM of ``reps`` resamples of ``x [n]`` drawn with
    replacement by ``numpy.random.default_rng(seed)``."""
    x = np.asarray(x, float)
    idx = np.random.default_rng(seed).integers(0, x.size, size=(reps, x.size))
    return _statistics(x[idx])


def interval_estimates(scores: Sequence[float], reps: int = 2000, seed: int = 0,
                       confidence: float = 0.95) -> Dict[str, tuple]:
    """``{"mean" | "median" | "iqm": (point, low, high)}`` of the finite ``scores`` (one per seed):
    percentile intervals (linear interpolation, as ``numpy.percentile``) of ``reps`` bootstrap
    resamples drawn by ``bootstrap_statistics(scores, reps, seed)``. NaN where no score is finite;
    with one finite score the interval is the point."""
    x = np.asarray(scores, float).reshape(-1)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {k: (math.nan,) * 3 for k in STATISTICS}
    if x.size == 1:
        return {k: (float(x[0]),) * 3 for k in STATISTICS}
    point = _statistics(x)
    alpha = (1.0 - confidence) / 2
    lo, hi = np.percentile(bootstrap_statistics(x, reps, seed), [100 * alpha, 100 * (1 - alpha)], axis=0)
    return {k: (float(point[i]), float(lo[i]), float(hi[i])) for i, k in enumerate(STATISTICS)}


def read_curves(out: str) -> Dict[tuple, Dict[str, np.ndarray]]:
    """``{(config, seed): {"env_steps": [C], "eval_return": [C]}}`` from every run directory of a
    sweep (the rows of ``metrics.csv`` that carry an evaluation)."""
    curves: Dict[tuple, Dict[str, list]] = {}
    for path in sorted(glob.glob(os.path.join(out, "runs", "*", "metrics.csv"))):
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                if row["eval_return"] == "":
                    continue
                c = curves.setdefault((int(row["config"]), int(row["seed"])), {"env_steps": [], "eval_return": []})
                c["env_steps"].append(int(row["env_steps"]))
                c["eval_return"].append(float(row["eval_return"]))
    return {k: {n: np.asarray(v) for n, v in c.items()} for k, c in curves.items()}


def _wall_by_config(out: str) -> Dict[int, float]:
    """Seconds (compile + run) of the run directories that trained each config, summed."""
    wall: Dict[int, float] = {}
    for d in sorted(glob.glob(os.path.join(out, "runs", "*"))):
        try:
            with open(os.path.join(d, "summary.json")) as f:
                s = json.load(f)
            with open(os.path.join(d, "labels.json")) as f:
                cfgs = set(json.load(f)["config"])
        except (OSError, ValueError):
            continue
        for c in cfgs:
            wall[c] = wall.get(c, 0.0) + float(s["wall_s"])
    return wall


def sweep_rows(configs: Sequence[Mapping], swept: Sequence[str], curves, seeds: int,
               wall: Optional[Mapping[int, float]] = None, reps: int = 2000) -> List[dict]:
    """One ``sweep.csv`` row per config: its swept values, how many seeds finished and were finite,
    the env steps, and ``interval_estimates`` of the final and of the best evaluation."""
    rows = []
    for c in configs:
        runs = [curves[(c["id"], s)] for s in range(seeds) if (c["id"], s) in curves]
        n = min((len(r["eval_return"]) for r in runs), default=0)
        finals = [r["eval_return"][n - 1] for r in runs] if n else []
        bests = [float(np.max(r["eval_return"][:n])) if np.all(np.isfinite(r["eval_return"][:n])) else math.nan
                 for r in runs] if n else []
        row = {"method": c["method"], "config": c["id"], **{k: _cell(c["point"].get(k, "")) for k in swept},
               "seeds": len(runs), "finite_seeds": int(np.sum(np.isfinite(finals))),
               "env_steps": int(runs[0]["env_steps"][n - 1]) if n else 0}
        for name, xs in (("final", finals), ("best", bests)):
            est = interval_estimates(xs, reps=reps, seed=c["id"])
            for k in STATISTICS:
                row[f"{name}_{k}"], row[f"{name}_{k}_lo"], row[f"{name}_{k}_hi"] = est[k]
        row["wall_s"] = (wall or {}).get(c["id"], math.nan)
        rows.append(row)
    return rows


def _cell(v):
    return "x".join(map(str, v)) if isinstance(v, (list, tuple)) else v


def write_csv(path: str, rows: Sequence[Mapping]) -> None:
    """``rows`` as CSV (floats by ``repr``), written atomically."""
    tmp = path + ".tmp"
    cols = list(rows[0]) if rows else []
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow([repr(v) if isinstance(v, float) else v for v in (r[c] for c in cols)])
    os.replace(tmp, path)


def summarise_sweep(out: str, record: Mapping, reps: int = 2000, figures: bool = True) -> List[dict]:
    """Merge a sweep's run directories into ``OUT/sweep.csv`` (and ``OUT/figures/``); returns the rows.

    ``record`` is the sweep's ``sweep.json`` (its ``configs``, ``swept`` names and ``seeds``)."""
    curves = read_curves(out)
    rows = sweep_rows(record["configs"], record["swept"], curves, record["seeds"], _wall_by_config(out), reps)
    write_csv(os.path.join(out, "sweep.csv"), rows)
    if figures and rows:
        plot_sweep(os.path.join(out, "figures"), record, rows, curves)
    return rows


def plot_sweep(folder: str, record: Mapping, rows: Sequence[Mapping], curves) -> List[str]:
    """``final_vs_<setting>.png`` (final-return IQM with its 95% interval per config, against each
    swept setting, one colour per method) and ``curves_<method>.png`` (mean eval return per config
    over seeds with a min–max band). Returns the paths written."""
    import matplotlib   # heavy, and only a sweep with figures needs it
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt   # heavy, and only a sweep with figures needs it
    os.makedirs(folder, exist_ok=True)
    paths = []
    methods = list(dict.fromkeys(r["method"] for r in rows))
    for k in record["swept"]:
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for j, m in enumerate(methods):
            rs = [r for r in rows if r["method"] == m]
            labels = sorted({str(r[k]) for r in rs}, key=lambda v: (_num(v) is None, _num(v), v))
            pos = {v: i for i, v in enumerate(labels)}
            x = [pos[str(r[k])] + 0.08 * (j - (len(methods) - 1) / 2) for r in rs]
            y = np.asarray([r["final_iqm"] for r in rs], float)
            err = np.asarray([[r["final_iqm"] - r["final_iqm_lo"], r["final_iqm_hi"] - r["final_iqm"]] for r in rs],
                             float).T
            ax.errorbar(x, y, yerr=np.nan_to_num(err), fmt="o", capsize=3, label=m, alpha=0.8)
            ax.set_xticks(range(len(labels)), labels)
        ax.set_xlabel(k)
        ax.set_ylabel("final eval return (IQM, 95% CI)")
        ax.set_title(f"{record['env']}: {record['seeds']} seeds per config", fontsize=9)
        ax.legend(fontsize=7)
        fig.tight_layout()
        p = os.path.join(folder, f"final_vs_{k}.png")
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    for m in methods:
        fig, ax = plt.subplots(figsize=(6, 4))
        for c in (c for c in record["configs"] if c["method"] == m):
            runs = [curves[(c["id"], s)] for s in range(record["seeds"]) if (c["id"], s) in curves]
            if not runs:
                continue
            n = min(len(r["eval_return"]) for r in runs)
            y = np.stack([r["eval_return"][:n] for r in runs])
            x = runs[0]["env_steps"][:n]
            label = ", ".join(f"{k}={_cell(v)}" for k, v in c["point"].items()) or "preset"
            line, = ax.plot(x, np.nanmean(y, 0), lw=1.2, label=label)
            ax.fill_between(x, np.nanmin(y, 0), np.nanmax(y, 0), color=line.get_color(), alpha=0.15)
        ax.set_xlabel("env steps per run")
        ax.set_ylabel("eval return (mean, min–max over seeds)")
        ax.set_title(f"{record['env']} · {m}", fontsize=9)
        ax.legend(fontsize=6, ncol=2)
        fig.tight_layout()
        p = os.path.join(folder, f"curves_{m}.png")
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def _num(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


__all__ = ["interval_estimates", "iqm", "bootstrap_statistics", "read_curves", "sweep_rows", "summarise_sweep",
           "plot_sweep", "write_csv"]
