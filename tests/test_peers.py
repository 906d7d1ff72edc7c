"""A several-process sweep's processes meet and wait through files in OUT (``pgjax.runner.peers``):
by fault injection, a waiter whose peer is killed stops in one line instead of waiting forever
(at the barrier and at the hand-over), files an earlier attempt left do not count, a process that
never starts ends the rendezvous after its stated timeout, and the command exits 75 in one line.
The peers here are bare processes that write a lock record and sleep (a live pid is all a lock
check on one host reads); the end-to-end SIGKILL of a real two-process sweep is
tests/test_sweep_faults.py (long)."""
import os
import subprocess
import sys
import threading
import time

import pytest
from test_lock import _sweep

from pgjax.cli import main
from pgjax.cli import sweep as sweep_cli
from pgjax.runner import lock, peers


class Peer:
    """Another process of the sweep: it writes its lock record at ``path`` and sleeps until killed."""
    PROG = ("import json, os, socket, sys, time\n"
            "open(sys.argv[1], 'w').write(json.dumps(dict(pid=os.getpid(), host=socket.gethostname())))\n"
            "print('ready', flush=True)\n"
            "time.sleep(600)")

    def __init__(self, out, process):
        self.p = subprocess.Popen([sys.executable, "-c", self.PROG, os.path.join(out, peers.lock_name(process))],
                                  stdout=subprocess.PIPE, text=True)
        assert self.p.stdout.readline().strip() == "ready"
        self.pid = self.p.pid

    def kill(self):
        self.p.kill()
        self.p.wait()


def _in_thread(fn, *args):
    """Run ``fn`` in a daemon thread (a wait that never ends must not hang the suite); returns the
    thread and a dict that receives the exception or the result."""
    out = {}

    def target():
        try:
            out["result"] = fn(*args)
        except Exception as e:   # the test inspects it
            out["error"] = e
    t = threading.Thread(target=target, daemon=True)
    t.start()
    return t, out


@pytest.fixture
def two(tmp_path):
    """OUT with this process as process 0 and a Holder as process 1, both joined."""
    out = str(tmp_path)
    peer = Peer(out, 1)
    lock.acquire(out, "test", name=peers.lock_name(0), process=0, num_processes=2)
    peers._write(out, "joined.1", dict(pid=peer.pid, attempt=None))
    attempt = peers.rendezvous(out, 0, 2, timeout_s=10)
    yield out, peer, attempt
    peer.kill()
    lock.release_all()


def test_the_barrier_ends_in_one_line_soon_after_the_peer_it_waits_for_is_killed(two):
    out, peer, attempt = two
    t, res = _in_thread(peers.barrier, out, "trained", 0, 2, attempt, 0.05)
    time.sleep(0.5)
    assert t.is_alive()                       # the peer is alive: it is waited for
    killed = time.monotonic()
    peer.kill()
    t.join(10)
    assert not t.is_alive(), "the barrier still waits for a dead peer"
    assert time.monotonic() - killed < 5
    msg = str(res["error"])
    assert isinstance(res["error"], peers.PeerLost) and "\n" not in msg
    assert f"process 1 (pid {peer.pid} on " in msg and "barrier 'trained'" in msg
    assert "rerun the same command on every process" in msg


def test_an_earlier_attempts_marker_does_not_count_and_this_attempts_does(two):
    out, peer, attempt = two
    peers._write(out, "trained.1", dict(pid=peer.pid, attempt="an earlier attempt"))
    t, res = _in_thread(peers.barrier, out, "trained", 0, 2, attempt, 0.05)
    time.sleep(0.5)
    assert t.is_alive(), res                  # the stale marker did not let it through
    peers._write(out, "trained.1", dict(pid=peer.pid, attempt=attempt))
    t.join(10)
    assert not t.is_alive() and res == {"result": None}


def test_a_peer_that_wrote_its_marker_and_left_counts_as_arrived(two):
    out, peer, attempt = two
    peers._write(out, "trained.1", dict(pid=peer.pid, attempt=attempt))
    peer.kill()                               # finished its share, exited, released its lock
    peers.barrier(out, "trained", 0, 2, attempt, 0.05)


def test_the_hand_over_ends_in_one_line_when_process_0_is_killed_first(tmp_path):
    out = str(tmp_path)
    first = Peer(out, 0)
    try:
        lock.acquire(out, "test", name=peers.lock_name(1), process=1, num_processes=2)
        peers._write(out, "joined.0", dict(pid=first.pid, attempt="A"))
        assert peers.rendezvous(out, 1, 2, timeout_s=10) == "A"
        peers._write(out, "batch.json", dict(attempt="earlier", value={"0": 9}))   # an earlier attempt's
        t, res = _in_thread(peers.receive, out, "batch", "A", 0.05)
        time.sleep(0.5)
        assert t.is_alive()
        first.kill()
        t.join(10)
        assert not t.is_alive() and isinstance(res.get("error"), peers.PeerLost)
        assert f"process 0 (pid {first.pid} on " in str(res["error"]) and "handing over batch" in str(res["error"])
    finally:
        first.kill()
        lock.release_all()


def test_a_process_that_never_starts_ends_the_rendezvous_after_its_timeout(tmp_path):
    out = str(tmp_path)
    lock.acquire(out, "test", name=peers.lock_name(0), process=0, num_processes=3)
    peers._write(out, "joined.2", dict(pid=12345678, attempt=None))   # an earlier attempt's, its pid dead
    try:
        t0 = time.monotonic()
        with pytest.raises(peers.PeerLost, match=r"process 0 of 3: process\(es\) 1, 2 did not start within 1 s"):
            peers.rendezvous(out, 0, 3, timeout_s=1, poll_s=0.05)
        assert 1 <= time.monotonic() - t0 < 5
    finally:
        lock.release_all()


def test_pgjax_sweep_exits_75_in_one_line_when_a_peer_is_lost(tmp_path, monkeypatch, capsys):
    def lost(*a, **k):
        raise peers.PeerLost("process 1 (pid 7 on h) stopped before barrier 'trained'; rerun the same command")
    monkeypatch.setattr(sweep_cli.peers, "rendezvous", lost)
    assert main(_sweep(tmp_path / "o", ["--num-processes", "2", "--process-id", "0"])) == peers.EXIT_PEER_LOST == 75
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["pgjax: process 1 (pid 7 on h) stopped before barrier 'trained'; rerun the same command"]
    assert not os.path.exists(os.path.join(tmp_path, "o", lock.LOCK_NAME))   # its lock released on the way out


def test_a_killed_peer_its_parent_has_not_reaped_yet_counts_as_gone(two):
    """A SIGKILLed process stays a zombie until its parent waits for it, and ``kill(pid, 0)`` still
    finds it: the lock check reads its state instead."""
    out, peer, attempt = two
    peer.p.kill()                             # no wait(): a zombie
    deadline = time.monotonic() + 5
    while not lock._zombie(peer.pid) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert lock._zombie(peer.pid)
    t, res = _in_thread(peers.barrier, out, "trained", 0, 2, attempt, 0.05)
    t.join(10)
    assert not t.is_alive() and isinstance(res.get("error"), peers.PeerLost), res
