"""The processes of a several-process sweep (``pgjax sweep --num-processes N``) and what they share.

They share the sweep's directory and nothing else: no collective, no coordination service. Each
process holds its own lock there (``lock_name(i)``, ``pgjax.runner.lock``), trains its own share of
the runs on its own devices and checkpoints its own run directories. Under ``OUT/.barrier/`` they:

- meet (``rendezvous``): each writes ``joined.<i>`` and waits for the others', each written by the
  live holder of that process's lock; a process that has not come within ``RENDEZVOUS_TIMEOUT_S``
  ends the wait. Process 0's marker names the attempt (its pid and start time), which every later
  file carries, so that files an earlier, interrupted attempt left behind never count;
- hand over process 0's batch sizes (``hand_over`` / ``receive``);
- wait for each other after training (``barrier``) before process 0 merges.

While a process waits after the rendezvous it watches the peers it waits for: a peer whose lock is
released or stale will never arrive — a dead pid on this host is seen within ``POLL_S``, a peer on
another host once its heartbeat is ``lock.STALE_AFTER_S`` old — and the waiter stops with
``PeerLost`` (one line, exit ``EXIT_PEER_LOST``) instead of waiting forever. A peer that is alive but
hung is waited for. Rerunning the same command on every process continues the sweep: finished run
directories are skipped and interrupted ones resumed from their checkpoints.

Why not ``jax.distributed``: once one process of a JAX job dies, its coordination service ends
every other one with a fatal C++ error and a stack trace (at once when process 0 dies, after the
heartbeat timeout otherwise; its ``initialize`` timing out does the same), which no Python code can
catch; the runs of a sweep are independent, so nothing needs it.
"""
from __future__ import annotations

import os
import time
from typing import Mapping, Optional

from pgjax.runner import io, lock

EXIT_PEER_LOST = 75          # sysexits.h's EX_TEMPFAIL: nothing was wrong with the input; rerun
RENDEZVOUS_TIMEOUT_S = 300.0  # how long a process waits for the others to start
POLL_S = 0.5
BARRIER_DIR = ".barrier"


class PeerLost(Exception):
    """Another process of the sweep stopped (or never came) while this one waited for it."""


def lock_name(process: int) -> str:
    """The lock process ``process`` of a sweep holds in the sweep directory (process 0: the
    directory's own lock, the one ``pgjax train`` takes too)."""
    return lock.LOCK_NAME if process == 0 else f"{lock.LOCK_NAME}-process{process}"


def _path(directory: str, name: str) -> str:
    return os.path.join(directory, BARRIER_DIR, name)


def _write(directory: str, name: str, record: dict) -> None:
    os.makedirs(os.path.join(directory, BARRIER_DIR), exist_ok=True)
    io.write_json(_path(directory, name), record)


def _read(directory: str, name: str) -> Optional[dict]:
    try:
        rec = io.read_json(_path(directory, name))
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def _live_pid(directory: str, process: int) -> Optional[int]:
    rec = lock.holder(directory, lock_name(process))
    return rec.get("pid") if rec else None


def _who(directory: str, process: int) -> str:
    rec = lock.record(directory, lock_name(process))
    where = f"pid {rec.get('pid')} on {rec.get('host')}" if rec else "no lock"
    return f"process {process} ({where}; its lock {os.path.join(directory, lock_name(process))} is released or stale)"


def rendezvous(directory: str, process: int, num_processes: int, timeout_s: Optional[float] = None,
               poll_s: float = POLL_S) -> str:
    """Meet the other processes in ``directory`` (see the module's docstring) and return the
    attempt's id. Call it holding this process's lock. ``PeerLost`` when not all of them came
    within ``timeout_s`` (default ``RENDEZVOUS_TIMEOUT_S``)."""
    timeout_s = RENDEZVOUS_TIMEOUT_S if timeout_s is None else timeout_s
    me = lock.holder(directory, lock_name(process)) or {}
    attempt = f"{me.get('pid')}@{me.get('host')}:{me.get('proc_start')}" if process == 0 else None
    _write(directory, f"joined.{process}", dict(pid=os.getpid(), attempt=attempt))
    deadline = time.monotonic() + timeout_s
    waiting = set(range(num_processes)) - {process}
    while waiting:
        for i in sorted(waiting):
            rec, pid = _read(directory, f"joined.{i}"), _live_pid(directory, i)
            if rec is not None and pid is not None and rec.get("pid") == pid:
                waiting.discard(i)
                if i == 0:
                    attempt = rec.get("attempt")
        if waiting and time.monotonic() > deadline:
            raise PeerLost(f"process {process} of {num_processes}: process(es) {', '.join(map(str, sorted(waiting)))} "
                           f"did not start within {timeout_s:.0f} s (none holds its lock in {directory}); "
                           f"start the same command on every process")
        if waiting:
            time.sleep(poll_s)
    return attempt


def _await(directory: str, names: Mapping[int, str], attempt: str, what: str, poll_s: float) -> dict:
    """Wait until every ``names[i]`` of this attempt is there, each written by process i, and return
    them; ``PeerLost`` once a process whose file is missing has stopped."""
    got = {}
    while True:
        for i, name in names.items():
            if i not in got:
                rec = _read(directory, name)
                if rec is not None and rec.get("attempt") == attempt:
                    got[i] = rec
        missing = [i for i in names if i not in got]
        if not missing:
            return got
        for i in missing:
            if _live_pid(directory, i) is None:
                rec = _read(directory, names[i])   # it may have written just before it left
                if rec is None or rec.get("attempt") != attempt:
                    raise PeerLost(f"{_who(directory, i)} stopped before {what}; rerun the same command on "
                                   f"every process to continue")
        time.sleep(poll_s)


def barrier(directory: str, name: str, process: int, num_processes: int, attempt: str,
            poll_s: float = POLL_S) -> None:
    """Wait until all ``num_processes`` processes of this attempt have reached barrier ``name``;
    ``PeerLost`` once a process that has not arrived has stopped."""
    _write(directory, f"{name}.{process}", dict(pid=os.getpid(), attempt=attempt))
    _await(directory, {i: f"{name}.{i}" for i in range(num_processes) if i != process}, attempt,
           f"barrier {name!r}", poll_s)


def hand_over(directory: str, name: str, value, attempt: str) -> None:
    """Process 0: publish ``value`` (JSON) to the other processes of this attempt as ``name``."""
    _write(directory, f"{name}.json", dict(attempt=attempt, value=value))


def receive(directory: str, name: str, attempt: str, poll_s: float = POLL_S):
    """Process i > 0: the value process 0 handed over as ``name`` in this attempt, once it is there;
    ``PeerLost`` when process 0 stopped first."""
    return _await(directory, {0: f"{name}.json"}, attempt, f"handing over {name}", poll_s)[0]["value"]


__all__ = ["EXIT_PEER_LOST", "RENDEZVOUS_TIMEOUT_S", "POLL_S", "PeerLost", "lock_name", "rendezvous",
           "barrier", "hand_over", "receive"]
