"""Load a script from ``experiments/`` or ``benchmarks/`` as a module (the scripts are not a package),
for the tests; ``pgjax reproduce`` loads its experiment scripts the same way."""
import os

from pgjax.reproduce import EXPERIMENTS, load_experiment, load_module

__all__ = ["load_experiment", "load_benchmark", "EXPERIMENTS"]


def load_benchmark(name: str):
    """``benchmarks/<name>.py`` imported as a module; its ``import common`` gets the same helpers
    (``experiments/common.py`` re-exports ``benchmarks/common.py``)."""
    load_experiment("common")
    return load_module(f"bench_{name}", os.path.join(os.path.dirname(EXPERIMENTS), "benchmarks", f"{name}.py"))
