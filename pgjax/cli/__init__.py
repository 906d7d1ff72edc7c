"""pgjax.cli: the ``pgjax`` command line, one module per subcommand (train and demo, eval, sweep,
diagnose, reproduce, list), flags shared by several declared once in ``_common``.

argv → overrides → ``pgjax.registry.presets``: the CLI holds no defaults and no method or env names
of its own; bad names and values fail before anything compiles, with one line and exit status 2.
"""
from pgjax.cli.command import console, main, parser

__all__ = ["main", "console", "parser"]
