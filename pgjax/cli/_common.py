"""What every subcommand shares: the usage error, the one-line parser, flags declared once, the
write probe and the compilation cache."""
from __future__ import annotations

import argparse
import json
import os
from typing import Optional

from pgjax.registry.settings import SETTINGS, accepts, show
from pgjax.runner import io, runs
from pgjax.runner.programs import default_cache_dir, use_compilation_cache

class UsageError(Exception):
    """A bad command line: printed as one message, exit status 2, no traceback."""


class Parser(argparse.ArgumentParser):
    """argparse with its usage errors as one line (not the whole usage block), exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _hidden(text: str):
    try:
        return tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated layer sizes such as 64,64, got {text!r}")


def add_settings_flags(p: argparse.ArgumentParser) -> None:
    """One flag per row of the settings table (``pgjax.registry.settings.SETTINGS``; unset = the env's
    preset), its help from the row (what, accepted values, generic default), and ``--steps``."""
    g = p.add_argument_group("settings (default: the env's preset, `pgjax list --presets`; shown: "
                             "the generic preset; `pgjax list --settings` says who reads each)")
    for key, row in SETTINGS.items():
        shown = "unset" if row.default is None else show(row.default)
        what = f"{row.help}; {accepts(key)} (default: preset; generic {shown})"
        flags = [f"--{key.replace('_', '-')}", *row.flags]
        if row.type is bool:
            g.add_argument(*flags, dest=key, action=argparse.BooleanOptionalAction, default=None,
                           help=what)
        elif row.type is tuple:
            g.add_argument(*flags, dest=key, type=_hidden, default=None, metavar="N,N", help=what)
        else:
            g.add_argument(*flags, dest=key, type=row.type, default=None, help=what)
    g.add_argument("--steps", dest="total_steps", type=int, default=None,
                   help="env steps per seed; sets num_iterations (rounded up to whole chunks)")


def add_cache_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cache", default=None,
                   help="persistent XLA compilation cache dir ('' = off; default $PGJAX_CACHE_DIR "
                        "or ~/.cache/pgjax/xla)")


def add_quiet_flag(p: argparse.ArgumentParser, what: str = "no progress bar") -> None:
    p.add_argument("--quiet", action="store_true", help=what)


def overrides(a: argparse.Namespace) -> dict:
    """The settings the command line states (flags left unset are not overrides)."""
    return {k: getattr(a, k) for k in SETTINGS if getattr(a, k, None) is not None}


def record_path(path: str) -> str:
    """The ``config.json`` that ``path`` names (the file or its run directory)."""
    return os.path.join(path, "config.json") if os.path.isdir(path) else path


def load_record(path: str, flag: str = "--config") -> dict:
    """A run's ``config.json`` (``path`` = the file or its directory), else ``UsageError`` naming
    ``flag`` and the file (unreadable, not JSON, not a pgjax record, a setting this pgjax lacks)."""
    path = record_path(path)
    try:
        with open(path) as f:
            rec = json.load(f)
    except OSError as e:
        raise UsageError(f"{flag} {path}: cannot read a config.json ({e.strerror or e})") from None
    except ValueError as e:   # JSONDecodeError, UnicodeDecodeError
        raise UsageError(f"{flag} {path}: not valid JSON ({e}); edited by hand or damaged") from None
    try:
        runs.check_record(rec, path)
    except runs.RunError as e:
        raise UsageError(f"{flag} {e}") from None
    return rec


def int_list(flag: str, text: str) -> list:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{flag} must be comma-separated integers, got {text!r}") from None


def writable_dir(flag: str, path: str) -> None:
    """Create ``path`` and probe a write, else ``UsageError`` naming ``flag`` (before any work)."""
    try:
        io.make_writable_dir(path)
    except OSError as e:
        raise UsageError(f"{flag} {path} is not a writable directory: {e.strerror or e}") from None


def set_cache(path: Optional[str]) -> str:
    """Turn on JAX's persistent compilation cache at ``path`` (None: the default dir; '': off)."""
    where = default_cache_dir() if path is None else path
    if where:
        try:
            writable_dir("--cache", where)
        except UsageError as e:
            raise UsageError(f"{e}; pass --cache '' to run without the compilation cache") from None
    return use_compilation_cache(path)
