"""``pgjax eval``: the newest checkpoint of a run directory on fresh episodes."""
from __future__ import annotations

import os

from pgjax.cli._common import UsageError, add_cache_flag, set_cache, writable_dir
from pgjax.runner import io, runs


def add_parsers(sub) -> None:
    e = sub.add_parser("eval", help="evaluate a saved run's params on fresh episodes",
                       description="Evaluate the newest checkpoint of a run directory on fresh episodes "
                                   "(deterministic policy); writes DIR/eval.json.")
    e.add_argument("run_dir", metavar="DIR")
    e.add_argument("--episodes", type=int, default=16, help="episodes per seed (default 16)")
    e.add_argument("--seed", type=int, default=0, help="key of the fresh episodes (default 0)")
    e.add_argument("--html", default=None, metavar="PATH",
                   help="Brax envs: also render one episode of the first seed to PATH (brax.io.html)")
    add_cache_flag(e)
    e.set_defaults(run=run)


def run(a) -> int:
    if a.episodes < 1:
        raise UsageError(f"--episodes must be positive, got {a.episodes}")
    if not os.path.exists(os.path.join(a.run_dir, "config.json")):
        raise UsageError(f"{a.run_dir} holds no run (no config.json)")
    if "sweep" in runs.read_record(a.run_dir):
        raise UsageError(f"{a.run_dir} is a program directory of a pgjax sweep (its runs have "
                         "different settings); pgjax eval takes a pgjax train run")
    if io.latest_step(a.run_dir) is None:
        raise UsageError(f"{a.run_dir} has no checkpoint to evaluate")
    if a.html:
        if os.path.isdir(a.html):
            raise UsageError(f"--html {a.html} is a directory; give the file to write")
        writable_dir("--html's folder", os.path.dirname(os.path.abspath(a.html)))
    set_cache(a.cache)
    r = runs.evaluate_run(a.run_dir, a.episodes, a.seed, a.html)
    print(f"return over {a.episodes} fresh episodes per seed: {r['return_mean']:.1f} "
          f"(seeds: {', '.join(f'{v:.1f}' for v in r['return_per_seed'])}); {a.run_dir}/eval.json")
    return 0 if r["finite"] else runs.EXIT_DIVERGED
