"""Load a script from ``experiments/`` as a module (the scripts are not a package), for the tests."""
import importlib.util
import pathlib
import sys

EXPERIMENTS = pathlib.Path(__file__).resolve().parents[1] / "experiments"


def _load(name: str, path: pathlib.Path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def load_experiment(name: str):
    """``experiments/<name>.py`` imported as a fresh module named ``<name>``.

    The scripts ``import common`` (``experiments/common.py``), found next to them when run as
    ``python experiments/x.py``; here it is loaded once under that name instead.
    """
    common = sys.modules.get("common")
    if common is None:
        sys.modules["common"] = _load("common", EXPERIMENTS / "common.py")
    elif pathlib.Path(common.__file__).resolve() != EXPERIMENTS / "common.py":
        raise RuntimeError(f"a module named 'common' from {common.__file__} is already imported")
    return _load(name, EXPERIMENTS / f"{name}.py")


def load_benchmark(name: str):
    """``benchmarks/<name>.py`` imported as a module; its ``import common`` gets the same helpers
    (``experiments/common.py`` re-exports ``benchmarks/common.py``)."""
    load_experiment("common")
    return _load(f"bench_{name}", EXPERIMENTS.parent / "benchmarks" / f"{name}.py")
