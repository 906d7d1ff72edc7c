"""pgjax.registry: the only place that knows names — methods, settings and env presets.

A name becomes a function here, once; the CLI's flags, validation, ``--help``, ``pgjax list`` and
the README's tables derive from these tables.
"""
from pgjax.registry import methods, presets
from pgjax.registry.methods import METHODS, Method, method, refusal
from pgjax.registry.presets import PRESETS, SETTINGS, ConfigError, build, defaults, make_config, resolve

__all__ = ["methods", "presets", "METHODS", "Method", "method", "refusal", "SETTINGS", "PRESETS", "ConfigError",
           "make_config", "resolve", "build", "defaults"]
