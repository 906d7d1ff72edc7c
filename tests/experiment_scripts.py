"""Load a script from ``experiments/`` or ``benchmarks/`` as a module, for the tests (the scripts are
not a package; the library itself never loads a file by path)."""
import importlib.util
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXPERIMENTS = os.path.join(ROOT, "experiments")

__all__ = ["load_experiment", "load_benchmark", "load_module", "EXPERIMENTS"]


def load_module(name: str, path: str):
    """A Python file imported as a fresh module named ``name``."""
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def load_experiment(name: str):
    """``experiments/<name>.py`` as a module; its ``import common`` is served by
    ``experiments/common.py``, loaded once under that name."""
    common = sys.modules.get("common")
    if common is None:
        sys.modules["common"] = load_module("common", os.path.join(EXPERIMENTS, "common.py"))
    elif os.path.realpath(common.__file__) != os.path.realpath(os.path.join(EXPERIMENTS, "common.py")):
        raise RuntimeError(f"a module named 'common' from {common.__file__} is already imported")
    return load_module(name, os.path.join(EXPERIMENTS, f"{name}.py"))


def load_benchmark(name: str):
    """``benchmarks/<name>.py`` imported as a module; its ``import common`` gets the same helpers
    (``experiments/common.py`` re-exports ``benchmarks/common.py``)."""
    load_experiment("common")
    return load_module(f"bench_{name}", os.path.join(ROOT, "benchmarks", f"{name}.py"))
