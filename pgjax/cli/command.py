"""The ``pgjax`` command: the parser assembled from the subcommand modules, ``main`` and ``console``."""
from __future__ import annotations

import argparse
import os
import sys

from pgjax.cli import diagnose, evaluate, listing, reproduce, sweep, train
from pgjax.cli._common import Parser, UsageError
from pgjax.runner import io, runs

SUBCOMMANDS = (train, evaluate, sweep, diagnose, reproduce, listing)
"""Each module adds its parsers (``add_parsers(sub)``) and sets ``run(args) -> exit status``."""


class _VersionAction(argparse.Action):
    """``pgjax --version``: pgjax's version and those of the libraries it was measured with."""
    def __init__(self, option_strings, dest, **kw):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        versions = io.package_versions()
        print(f"pgjax {versions.pop('pgjax')}")
        for name, v in versions.items():
            print(f"  {name} {v or 'not installed'}")
        parser.exit()


def parser() -> argparse.ArgumentParser:
    p = Parser(prog="pgjax", description="Policy-gradient training with pgjax.")
    p.add_argument("--version", action=_VersionAction,
                   help="print the versions of pgjax and of the libraries it uses, and exit")
    sub = p.add_subparsers(dest="cmd", required=True)
    for module in SUBCOMMANDS:
        module.add_parsers(sub)
    return p


def main(argv=None) -> int:
    """Parse ``argv`` and run the subcommand; a bad command line is one line on stderr and status 2,
    an artefact that could not be written (``io.WriteFailed``: a full disk) one line and status 74."""
    a = parser().parse_args(argv)
    try:
        return a.run(a)
    except (UsageError, runs.RunError) as e:
        print(f"pgjax: error: {e}", file=sys.stderr)
        return 2
    except io.WriteFailed as e:   # a full disk: not the input's fault, so not 2
        print(e.line(), file=sys.stderr)
        return io.EXIT_WRITE_FAILED
    except KeyboardInterrupt:
        print("pgjax: interrupted before training started", file=sys.stderr)
        return runs.EXIT_SIGINT


def console() -> None:
    """The ``pgjax`` command: ``main()``'s exit code; after a signal, exit without interpreter teardown
    (a Ctrl-C during an XLA compile had the teardown crash with SIGSEGV, rc −11, after the run's
    one-line message)."""
    code = main()
    if code in (runs.EXIT_SIGINT, runs.EXIT_SIGTERM):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
