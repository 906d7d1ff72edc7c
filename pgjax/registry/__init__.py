"""pgjax.registry: the only place that knows names — settings, methods and env presets.

A name becomes a function here, once; the CLI's flags, validation, ``--help``, ``pgjax list`` and
the README's tables derive from these tables. Research code extends them with ``register`` (each
table's own) and ``scratch()`` (a temporary registry: whatever is registered inside is gone after).
"""
import contextlib

from pgjax import envs
from pgjax.registry import methods, presets, settings
from pgjax.registry.methods import METHODS, Method, method, refusal
from pgjax.registry.presets import PRESETS, build, defaults, make_config, resolve
from pgjax.registry.settings import SETTINGS, ConfigError, Setting


@contextlib.contextmanager
def scratch():
    """A temporary registry: the env, method, settings and presets tables as they were on entry are
    restored on exit (in place, so every module's reference to them stays valid)."""
    saved = [(t, dict(t)) for t in (envs.ENVS, METHODS, SETTINGS, PRESETS)]
    try:
        yield
    finally:
        for t, old in saved:
            t.clear()
            t.update(old)


__all__ = ["methods", "presets", "settings", "METHODS", "Method", "method", "refusal", "SETTINGS", "Setting",
           "PRESETS", "ConfigError", "make_config", "resolve", "build", "defaults", "scratch"]
