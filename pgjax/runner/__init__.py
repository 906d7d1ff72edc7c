"""pgjax.runner: a run on disk — the one driver, checkpoints, recorders, sweeps and their statistics."""
from pgjax.runner import io, programs, runs, stats, sweep
from pgjax.runner.runs import RunError, RunOptions, evaluate_run, load_run, run
from pgjax.runner.stats import interval_estimates, iqm
from pgjax.runner.sweep import run_sweep, sweep_seeds

__all__ = ["io", "programs", "runs", "stats", "sweep", "run", "RunOptions", "RunError", "load_run", "evaluate_run",
           "run_sweep", "sweep_seeds", "iqm", "interval_estimates"]
