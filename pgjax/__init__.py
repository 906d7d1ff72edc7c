"""pgjax: policy-gradient methods as pure, composable JAX functions (Lecture 11, Policy Gradients).

The package is a stack of layers, each importing only the layers below it (``LAYERS``, lowest
first); ``pgjax.core`` is usable alone. The names below are loaded lazily, so ``import pgjax.core``
pulls in nothing of the layers above it::

    core      estimators, natural-gradient maths, policies, networks, normalisation, argument checks
    lecture   the lecture's own algorithms: back-propagation, LQR, DDP/iLQR, CPI, exact tabular quantities
    envs      Brax-protocol environments and the env table
    agents    make_train(config) -> train(key, hparams): rollout, objectives, updates, APG
    registry  methods, settings and presets: the only place that knows names
    runner    the one driver of a run on disk: checkpoints, recorders, sweeps, statistics
    studies   diagnostics against exact gradients and the claim table (``pgjax reproduce``)
    cli       the ``pgjax`` command
"""
import importlib

__version__ = "0.2.0"

LAYERS = ("core", "lecture", "envs", "agents", "registry", "runner", "studies", "cli")
"""The sub-packages, lowest first: each imports only those before it (``tests/test_layers.py``)."""

_NAMES = {
    "make_train": "agents", "HParams": "agents", "TrainConfig": "agents", "Policy": "core",
    "Objective": "agents", "OBJECTIVES": "agents", "make_config": "registry", "METHODS": "registry",
}

__all__ = list(LAYERS[:-1]) + list(_NAMES) + ["LAYERS", "__version__"]


def __getattr__(name):
    if name in LAYERS:
        return importlib.import_module(f"pgjax.{name}")
    if name in _NAMES:
        return getattr(importlib.import_module(f"pgjax.{_NAMES[name]}"), name)
    raise AttributeError(f"module 'pgjax' has no attribute {name!r}")


def __dir__():
    return sorted(__all__)
