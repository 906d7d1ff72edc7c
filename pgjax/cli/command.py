"""The ``pgjax`` command: the parser assembled from the subcommand modules, ``main`` and ``console``."""
from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

from pgjax.cli import diagnose, evaluate, listing, reproduce, sweep, train
from pgjax.cli._common import Parser, UsageError
from pgjax.runner import io, lock, peers, runs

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


def _terminate(signum, frame):
    raise runs.Interrupted(signum)


def main(argv=None) -> int:
    """Parse ``argv`` and run the subcommand; a bad command line is one line on stderr and status 2,
    an artefact that could not be written (``io.WriteFailed``: a full disk) one line and status 74,
    a sweep process whose peer stopped (``peers.PeerLost``) one line and status 75.
    Every run-directory lock the subcommand took is released on the way out, whatever the exit;
    a SIGTERM outside training (which ``runs.run`` handles itself) is one line and 143, like SIGINT's 130,
    so that the locks are released then too."""
    a = parser().parse_args(argv)
    main_thread = threading.current_thread() is threading.main_thread()   # signals are set there only
    old = signal.signal(signal.SIGTERM, _terminate) if main_thread else None
    try:
        return a.run(a)
    except (UsageError, runs.RunError) as e:
        print(f"pgjax: error: {e}", file=sys.stderr)
        return 2
    except io.WriteFailed as e:   # a full disk: not the input's fault, so not 2
        print(e.line(), file=sys.stderr)
        return io.EXIT_WRITE_FAILED
    except peers.PeerLost as e:   # another process of a sweep stopped: rerun, not 2
        print(f"pgjax: {e}", file=sys.stderr)
        return peers.EXIT_PEER_LOST
    except KeyboardInterrupt:
        print("pgjax: interrupted before training started", file=sys.stderr)
        return runs.EXIT_SIGINT
    except runs.Interrupted as e:
        print(f"pgjax: interrupted ({e}) outside training", file=sys.stderr)
        return e.code
    finally:
        lock.release_all()
        if main_thread:
            signal.signal(signal.SIGTERM, old)


def console() -> None:
    """The ``pgjax`` command: ``main()``'s exit code; after a signal, exit without interpreter teardown
    (a Ctrl-C during an XLA compile had the teardown crash with SIGSEGV, rc −11, after the run's
    one-line message)."""
    code = main()
    if code in (runs.EXIT_SIGINT, runs.EXIT_SIGTERM, peers.EXIT_PEER_LOST):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
