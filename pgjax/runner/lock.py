"""One writer per run directory: a lock file that names its holder.

``acquire(directory, what)`` creates ``directory/.pgjax-lock`` atomically (``O_CREAT | O_EXCL``),
holds ``fcntl.flock`` on it for as long as the lock is held, and writes a JSON record into it:
pid, host, the process's start time (from ``/proc`` where there is one), when the lock was taken
and the command. While a live process holds it, every other ``acquire`` of that directory raises
``LockHeld``, one line naming the holder's pid, host and command; the commands call it before
they build or compile anything. ``release(directory)`` removes the file: ``runs.run`` releases its
run directory when it returns (finished, diverged, interrupted or failed) and the ``pgjax``
command releases every lock it still holds on its way out, after an error or a signal too.

A lock whose holder is gone never blocks. The kernel drops a killed process's ``flock``; the
record is then judged by what this host can check:

- written on this host: stale when its pid is dead, or alive with another start time (the pid
  was reused);
- written on another host (a shared filesystem), where its pid cannot be checked: the holder
  refreshes the file's mtime every ``HEARTBEAT_S`` seconds from a thread, and the lock is stale
  once that mtime is ``STALE_AFTER_S`` seconds old, read against a file written beside it now
  (the file server's clock, so clock skew between hosts does not matter).

A stale lock is taken over, with one line saying whose it was.

On NFS, ``O_EXCL`` creation is atomic (NFSv3 and later) and Linux maps ``flock`` onto NFS locks,
so two hosts exclude each other at once. A host that dies keeps its lock for ``STALE_AFTER_S``
after its last heartbeat, however long the server keeps the dead client's ``flock``: within that
time a ``--resume`` from another host is refused, naming the dead host. Where the filesystem has
no ``flock`` (NFS mounted ``nolock``, some Lustre or GPFS mounts) the record alone decides:
creation stays atomic, but two commands taking over the same stale lock at the same instant could
both go on (each rereads the record after writing it, which narrows that to a race of
microseconds). Hosts are told apart by hostname: containers sharing a hostname but not a pid
namespace are not.
"""
from __future__ import annotations

import errno
import fcntl
import json
import os
import shlex
import socket
import sys
import threading
import time
import uuid
from typing import Callable, Dict, Optional

from pgjax.runner.driver import RunError

LOCK_NAME = ".pgjax-lock"
HEARTBEAT_S = 30.0
STALE_AFTER_S = 600.0
"""A record of another host whose mtime is this old (ten missed heartbeats) is stale."""
_SETTLE_S = 5.0   # an empty record younger than this is being written by its creator: wait for it


class LockHeld(RunError):
    """A live process holds the lock; the message names its pid, host, start and command."""

    def __init__(self, what: str, record: dict, path: str):
        started = record.get("started")
        since = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(started)) if started else "an unknown time"
        who = (f"pid {record.get('pid')} on host {record.get('host')} since {since} "
               f"({record.get('command') or 'unknown command'})" if record else
               f"a process whose lock {path} names no holder")
        super().__init__(f"{what} is in use by {who}; one writer at a time: wait for it to end or stop it "
                         "(a stopped run's lock does not block the next command)")
        self.record = record


def _start_time(pid: int) -> Optional[str]:
    """The process's start time in clock ticks since boot (Linux ``/proc``), or None."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def _zombie(pid: int) -> bool:
    """Whether the process has exited and only waits for its parent to reap it (Linux ``/proc``
    state Z): a killed holder whose parent has not called ``wait`` yet, which ``kill(pid, 0)`` still finds."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except (OSError, IndexError):
        return False


def _command() -> str:
    argv = list(sys.argv)
    if argv and os.path.basename(argv[0]) == "__main__.py":   # python -m pgjax
        argv[0] = os.path.basename(os.path.dirname(argv[0]))
    elif argv:
        argv[0] = os.path.basename(argv[0])
    return shlex.join(argv)


def _read(fd: int) -> Optional[dict]:
    """The record in the open lock file, or None when it is empty or not a record (being written)."""
    try:
        text = os.pread(fd, 1 << 16, 0)
        rec = json.loads(text.decode())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and "pid" in rec and "host" in rec else None


def _fs_now(directory: str) -> float:
    """The current time by the clock of ``directory``'s filesystem (its file server's, on NFS)."""
    probe = os.path.join(directory, f"{LOCK_NAME}.clock-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except OSError:
        return time.time()
    try:
        return os.fstat(fd).st_mtime
    finally:
        os.close(fd)
        os.unlink(probe)


def alive(record: dict, directory: str, mtime: float) -> bool:
    """Whether the holder that wrote ``record`` (in a file last refreshed at ``mtime``) may still run."""
    if record.get("host") != socket.gethostname():
        return _fs_now(directory) - mtime < STALE_AFTER_S
    pid = record.get("pid")
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:   # alive, another user's process
        pass
    if _zombie(pid):
        return False
    started = record.get("proc_start")
    return started is None or _start_time(pid) in (None, started)


class Lock:
    """A held lock: the open file (its ``flock``), the record written into it and the heartbeat."""

    def __init__(self, path: str, fd: int, record: dict):
        self.path, self.fd, self.record = path, fd, record
        self._stop = threading.Event()
        self._beat = threading.Thread(target=self._heartbeat, name="pgjax-lock-heartbeat", daemon=True)
        self._beat.start()

    def _heartbeat(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            try:
                os.utime(self.fd)
            except OSError:
                pass

    def release(self) -> None:
        """Remove the file if it is still this lock's, then drop the ``flock``."""
        self._stop.set()
        try:
            if os.stat(self.path).st_ino == os.fstat(self.fd).st_ino and \
                    (_read(self.fd) or {}).get("token") == self.record["token"]:
                os.unlink(self.path)
        except OSError:
            pass
        finally:
            os.close(self.fd)


_held: Dict[str, Lock] = {}
_guard = threading.Lock()


def _key(directory: str) -> str:
    return os.path.realpath(directory)


def _open(path: str):
    """``(fd, created)``: the lock file opened read-write, created if absent; None if it vanished."""
    try:
        return os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644), True
    except FileExistsError:
        try:
            return os.open(path, os.O_RDWR), False
        except FileNotFoundError:
            return None


def _flock(fd: int) -> Optional[bool]:
    """True: locked; False: another open file holds it; None: the filesystem has no ``flock``."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        return False
    except OSError as e:
        if e.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
            return None
        raise


def _replace(path: str, stale: dict) -> None:
    """Move aside a stale lock whose ``flock`` is still held (a dead NFS client's), unless another
    process replaced it first (then put that one back)."""
    aside = f"{path}.stale-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        os.rename(path, aside)
    except FileNotFoundError:
        return
    with open(aside, "rb") as f:
        moved = f.read()
    try:
        if json.loads(moved.decode()).get("token") != stale.get("token"):
            os.link(aside, path)   # the same inode back, with its holder's flock
    except (ValueError, FileExistsError):
        pass
    os.unlink(aside)


def acquire(directory: str, what: str, say: Callable[[str], None] = lambda m: print(m, file=sys.stderr),
            name: str = LOCK_NAME, **extra) -> Lock:
    """Hold ``directory/name`` for this process, or raise ``LockHeld`` naming the live holder.

    ``directory`` must exist; ``what`` names it in messages (e.g. ``"--out runs/x"``); ``extra``
    goes into the record (a sweep's process index and count). Re-entrant within one process: the
    lock it already holds is returned."""
    key = os.path.join(_key(directory), name)
    with _guard:
        if key in _held:
            return _held[key]
        path = os.path.join(directory, name)
        deadline = time.monotonic() + 2 * _SETTLE_S
        while True:
            opened = _open(path)
            if opened is None:
                continue
            fd, created = opened
            got = _flock(fd)
            try:
                st = os.fstat(fd)
                if os.stat(path).st_ino != st.st_ino:   # released (unlinked) after we opened it
                    raise FileNotFoundError
            except FileNotFoundError:
                os.close(fd)
                continue
            rec = None if created else _read(fd)
            if not created and rec is None and time.time() - st.st_mtime < _SETTLE_S \
                    and time.monotonic() < deadline:
                os.close(fd)          # its creator is writing the record
                time.sleep(0.05)
                continue
            if got is False:
                os.close(fd)
                if rec is not None and rec.get("host") != socket.gethostname() and \
                        not alive(rec, directory, st.st_mtime):
                    say(f"pgjax: {what}: taking over the lock of pid {rec.get('pid')} on host {rec.get('host')} "
                        f"(no heartbeat for {STALE_AFTER_S:.0f} s)")
                    _replace(path, rec)
                    continue
                raise LockHeld(what, rec or {}, path)
            ours = rec is not None and (rec.get("pid"), rec.get("host")) == (os.getpid(), socket.gethostname())
            if rec is not None and not ours and alive(rec, directory, st.st_mtime):
                os.close(fd)
                raise LockHeld(what, rec, path)
            if rec is not None and not ours:
                say(f"pgjax: {what}: taking over the lock left by pid {rec.get('pid')} on host {rec.get('host')} "
                    "(the process is gone)")
            elif not created:
                say(f"pgjax: {what}: taking over {path}, which names no holder")
            mine = dict(pid=os.getpid(), host=socket.gethostname(), proc_start=_start_time(os.getpid()),
                        started=time.time(), command=_command(), token=uuid.uuid4().hex, **extra)
            data = json.dumps(mine, sort_keys=True).encode()
            os.ftruncate(fd, 0)
            os.pwrite(fd, data, 0)
            os.fsync(fd)
            if got is None and (_read(fd) or {}).get("token") != mine["token"]:   # no flock: who won?
                theirs = _read(fd) or {}
                os.close(fd)
                raise LockHeld(what, theirs, path)
            _held[key] = lock = Lock(path, fd, mine)
            return lock


def holder(directory: str, name: str = LOCK_NAME) -> Optional[dict]:
    """The record of the live process holding ``directory/name``, or None (absent or stale)."""
    path = os.path.join(directory, name)
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        rec = _read(fd)
        return rec if rec is not None and alive(rec, directory, os.fstat(fd).st_mtime) else None
    finally:
        os.close(fd)


def record(directory: str, name: str = LOCK_NAME) -> Optional[dict]:
    """The record in ``directory/name`` whether or not its holder still runs (None: absent or empty)."""
    try:
        fd = os.open(os.path.join(directory, name), os.O_RDONLY)
    except OSError:
        return None
    try:
        return _read(fd)
    finally:
        os.close(fd)


def release(directory: str, name: str = LOCK_NAME) -> None:
    """Release this process's lock on ``directory`` (nothing if it holds none)."""
    with _guard:
        lock = _held.pop(os.path.join(_key(directory), name), None)
    if lock is not None:
        lock.release()


def release_all() -> None:
    """Release every lock this process holds (the ``pgjax`` command, on its way out)."""
    with _guard:
        locks = list(_held.values())
        _held.clear()
    for lock in locks:
        lock.release()


__all__ = ["LOCK_NAME", "HEARTBEAT_S", "STALE_AFTER_S", "LockHeld", "Lock", "acquire", "alive", "holder",
           "record", "release", "release_all"]
