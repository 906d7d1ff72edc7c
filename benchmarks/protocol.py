"""The comparison protocol of the locomotion benchmark: tuning seeds apart from held-out seeds, a
frozen choice per side, and the statistics a claim needs.

* **Seeds.** ``TUNING_SEEDS`` train the configs a side may choose among; ``HELDOUT_SEEDS`` train the
  chosen config only, after the choice is frozen. The two sets never meet (``check_seeds``), and a
  held-out run is refused when its seed trained any tuning run recorded under ``--out``
  (``refuse_seen_seed``): no tuning decision ever saw a held-out seed.
* **Choice.** ``choose`` ranks one side's tuning runs on one env by their last-10 % return (the
  tuning budget's own measure, never a held-out number) and ``freeze`` writes it, with the hash of
  the chosen settings, to ``<out>/frozen/<env>-<side>.json``; ``frozen_settings`` reads it back
  for the held-out phase and refuses settings that moved since.
* **Statistics** (per env and side): final and last-10 % mean, sample SD (n − 1), IQM with a 95 %
  bootstrap interval (``pgjax.runner.stats.interval_estimates``); per pair of sides: Welch's t and
  Mann–Whitney's U p values (scipy) and a verdict that says "ahead" only where the IQM intervals
  are apart and Welch's p < 0.05, else "tie"; across envs, the probability of improvement P(X > Y) + ½ P(X = Y)
  averaged over envs (rliable's definition) with a stratified bootstrap interval (runs resampled
  within each env and side).
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import statistics
from typing import Dict, Mapping, Sequence

import common
import numpy as np

TUNING_SEEDS = (100,)
"""One seed per tuning config (6 configs × 1 seed × the tuning budget per side and env)."""
HELDOUT_SEEDS = (1000, 1001, 1002, 1003, 1004)
"""Five fresh seeds per side and env; seeds 0–2 trained the earlier runs and the presets' tuning."""
SEEN_BEFORE = (0, 1, 2)
"""Seeds that earlier tuning decisions saw (``docs/results/locomotion/`` and the presets' sweeps)."""


def check_seeds(tuning: Sequence[int], heldout: Sequence[int], seen: Sequence[int] = SEEN_BEFORE) -> None:
    """Raise ``ValueError`` naming the seeds when held-out seeds meet tuning or earlier seeds."""
    clash = sorted(set(heldout) & (set(tuning) | set(seen)))
    if clash:
        raise ValueError(f"held-out seeds {clash} were seen by tuning; pick fresh ones")
    if len(set(heldout)) != len(heldout):
        raise ValueError(f"held-out seeds repeat: {sorted(heldout)}")


check_seeds(TUNING_SEEDS, HELDOUT_SEEDS)


def tuning_seeds_on_disk(out: str) -> set:
    """The seeds of every tuning run recorded under ``out/tuning/``."""
    folder = os.path.join(out, "tuning")
    seeds = set()
    for name in sorted(os.listdir(folder)) if os.path.isdir(folder) else []:
        if name.endswith(".json"):
            with open(os.path.join(folder, name)) as f:
                seeds.add(int(json.load(f)["seed"]))
    return seeds


def refuse_seen_seed(out: str, seed: int) -> None:
    """Raise ``ValueError`` when ``seed`` trained a tuning run under ``out`` or an earlier one."""
    if seed in tuning_seeds_on_disk(out) or seed in SEEN_BEFORE:
        raise ValueError(f"seed {seed} was seen by tuning: a held-out run needs a fresh seed")


def settings_hash(settings: Mapping) -> str:
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def last_fraction(curve: Sequence[Mapping], fraction: float = 0.1):
    """Mean eval return over the evals in the last ``fraction`` of the run's env steps (at least the
    final eval); None if any of them is missing."""
    end = curve[-1]["env_steps"]
    ys = [c["eval_return"] for c in curve if c["env_steps"] >= (1 - fraction) * end] or [curve[-1]["eval_return"]]
    return None if any(y is None for y in ys) else statistics.fmean(ys)


def choose(runs: Sequence[Mapping]) -> Mapping:
    """The tuning run (``{"config": id, "settings": {...}, "curve": [...]}``) whose last-10 % return
    is highest; a non-finite run never wins; ties go to the lower config id (the published start)."""
    def score(r):
        s = last_fraction(r["curve"])
        return -math.inf if s is None or not math.isfinite(s) else s
    if not runs:
        raise ValueError("no tuning runs to choose from")
    return max(sorted(runs, key=lambda r: r["config"]), key=score)


def freeze(out: str, env: str, side: str, run: Mapping) -> str:
    """Write the chosen config to ``out/frozen/<env>-<side>.json``; refuses to overwrite another one."""
    path = os.path.join(out, "frozen", f"{env}-{side}.json")
    record = {"env": env, "side": side, "config": run["config"], "settings": run["settings"],
              "settings_hash": settings_hash(run["settings"]), "tuning_score": last_fraction(run["curve"])}
    if os.path.exists(path):
        with open(path) as f:
            old = json.load(f)
        if old["settings_hash"] != record["settings_hash"]:
            raise ValueError(f"{path} already freezes config {old['config']}; held-out runs may depend on it")
        return path
    common.write_json_atomic(path, record)
    return path


def frozen_settings(out: str, env: str, side: str, current: Mapping = None) -> Mapping:
    """The frozen settings of (env, side); with ``current`` (what the code would run now), refuses
    when they differ: a preset moved after the choice."""
    path = os.path.join(out, "frozen", f"{env}-{side}.json")
    if not os.path.exists(path):
        raise ValueError(f"{env} {side}: no frozen choice at {path}; run the tuning phase first")
    with open(path) as f:
        rec = json.load(f)
    if current is not None and settings_hash(current) != rec["settings_hash"]:
        raise ValueError(f"{env} {side}: the settings moved since they were frozen (config {rec['config']})")
    return rec["settings"]


def side_statistics(finals: Sequence[float], lasts: Sequence[float], seed: int = 0) -> Dict:
    """Mean, sample SD and IQM with its 95 % bootstrap interval, of the finals and the last-10 %s."""
    from pgjax.runner.stats import interval_estimates
    out = {"seeds": len(finals)}
    for name, xs in (("final", finals), ("last10", lasts)):
        x = np.asarray([math.nan if v is None else v for v in xs], float)
        f = x[np.isfinite(x)]
        out[name] = {"mean": float(f.mean()) if f.size else math.nan,
                     "sd": float(f.std(ddof=1)) if f.size > 1 else math.nan,
                     "iqm": list(interval_estimates(x, seed=seed)["iqm"]), "finite": int(f.size)}
    return out


def pairwise(a: Sequence[float], b: Sequence[float], iqm_a: Sequence[float], iqm_b: Sequence[float]) -> Dict:
    """Welch's and Mann–Whitney's two-sided p values of ``a`` vs ``b`` and the verdict of ``a``:
    "ahead" / "behind" where the IQM intervals ``(point, low, high)`` are apart and Welch's p < 0.05,
    else "tie"."""
    from scipy import stats
    a, b = np.asarray(a, float), np.asarray(b, float)
    welch = stats.ttest_ind(a, b, equal_var=False).pvalue if min(a.size, b.size) > 1 else math.nan
    mw = stats.mannwhitneyu(a, b, alternative="two-sided").pvalue if min(a.size, b.size) > 0 else math.nan
    apart = welch < 0.05   # both tests must agree: bootstrap intervals of a few seeds are narrow
    verdict = ("not measured" if not all(math.isfinite(v) for v in (*iqm_a, *iqm_b)) else
               "ahead" if iqm_a[1] > iqm_b[2] and apart else "behind" if iqm_a[2] < iqm_b[1] and apart else "tie")
    return {"welch_p": float(welch), "mann_whitney_p": float(mw), "verdict": verdict}


def _poi(xs: Sequence[np.ndarray], ys: Sequence[np.ndarray]) -> float:
    vals = []
    for x, y in zip(xs, ys):
        d = x[:, None] - y[None, :]
        vals.append(float(np.mean((d > 0) + 0.5 * (d == 0))))
    return float(np.mean(vals))


def probability_of_improvement(xs: Sequence[Sequence[float]], ys: Sequence[Sequence[float]], reps: int = 2000,
                               seed: int = 0, confidence: float = 0.95):
    """``(point, low, high)`` of P(X > Y) + ½ P(X = Y) averaged over envs, where ``xs[e]`` and
    ``ys[e]`` are the two sides' scores on env e; the interval resamples each side's runs within
    each env (stratified bootstrap, percentile interval)."""
    xs = [np.asarray(x, float) for x in xs]
    ys = [np.asarray(y, float) for y in ys]
    rng = np.random.default_rng(seed)
    boots = [_poi([x[rng.integers(0, x.size, x.size)] for x in xs], [y[rng.integers(0, y.size, y.size)] for y in ys])
             for _ in range(reps)]
    alpha = (1 - confidence) / 2
    lo, hi = np.percentile(boots, [100 * alpha, 100 * (1 - alpha)])
    return _poi(xs, ys), float(lo), float(hi)
