"""pgjax.runner: a run on disk — the one driver, its recorders, checkpoints, sweeps and their statistics."""
from pgjax.runner import driver, io, programs, recorders, runs, stats, sweep
from pgjax.runner.driver import Driver, Recorder, RunState, drive, mask_runs, stop_run
from pgjax.runner.runs import RunError, RunOptions, evaluate_run, load_run, run
from pgjax.runner.stats import interval_estimates, iqm
from pgjax.runner.sweep import run_sweep, sweep_seeds

__all__ = ["driver", "io", "programs", "recorders", "runs", "stats", "sweep", "Driver", "Recorder", "RunState",
           "drive", "mask_runs", "stop_run", "run", "RunOptions", "RunError", "load_run", "evaluate_run",
           "run_sweep", "sweep_seeds", "iqm", "interval_estimates"]
