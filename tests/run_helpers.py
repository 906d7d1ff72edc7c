"""What the run-directory fault tests share: a small tabular run's command line and a stand-in
for a kill after chunk k (``runs.run``'s ``after_chunk`` hook raising a ``BaseException`` that
nothing in the run catches)."""
import functools

import pytest

from pgjax.cli import main
from pgjax.runner import runs


def tabular_argv(out, iterations=8, extra=()):
    """``pgjax train`` on the tabular MDP: ppo, 2 seeds, 8 envs, a chunk every 2 iterations."""
    return ["train", "--env", "tabular", "--method", "ppo", "--seeds", "2", "--seed", "1",
            "--num-envs", "8", "--iterations", str(iterations), "--eval-every", "2", "--out", str(out),
            "--quiet", *extra]


class Crash(BaseException):
    """Stands for a kill after a chunk: nothing after it runs (not even the run's own exception handling)."""


def crash_after(k, chunks_done):
    if chunks_done == k:
        raise Crash


def crash_run_after(monkeypatch, k, argv):
    """``pgjax train argv`` stopped by a ``Crash`` after chunk ``k``; ``runs.run`` restored after."""
    real_run = runs.run
    monkeypatch.setattr(runs, "run", functools.partial(real_run, on_chunk=functools.partial(crash_after, k)))
    with pytest.raises(Crash):
        main(argv)
    monkeypatch.setattr(runs, "run", real_run)
