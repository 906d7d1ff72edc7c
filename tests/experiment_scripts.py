"""Load a script from ``experiments/`` as a module (the scripts are not a package), for the tests."""
import importlib.util
import pathlib

EXPERIMENTS = pathlib.Path(__file__).resolve().parents[1] / "experiments"


def load_experiment(name: str):
    """``experiments/<name>.py`` imported as a fresh module named ``<name>``."""
    spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
