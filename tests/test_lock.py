"""Two writers, by fault injection: a live lock refuses the second `pgjax train` / `--resume` /
`sweep` in one line naming the holder before anything compiles; a lock left by a SIGKILLed or
forged holder does not block; every way out of a run releases it."""
import errno
import fcntl
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time

import pytest

from pgjax.cli import main
from pgjax.cli import sweep as sweep_cli
from pgjax.registry import presets
from pgjax.runner import lock, runs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HOST = socket.gethostname()


def _tab(out, iterations=4, extra=()):
    return ["train", "--env", "tabular", "--method", "ppo", "--seeds", "1", "--num-envs", "8",
            "--iterations", str(iterations), "--eval-every", "2", "--out", str(out), "--quiet", *extra]


def _sweep(out, extra=()):
    return ["sweep", "--env", "tabular", "--method", "ppo", "--grid", "lr=0.01", "--seeds", "1", "--batch", "1",
            "--num-envs", "8", "--iterations", "2", "--eval-every", "2", "--out", str(out), "--quiet",
            "--reps", "100", *extra]


class Compiled(BaseException):
    """Raised where the refused command would have built or compiled its run."""


def _never_compile(monkeypatch):
    def boom(*a, **k):
        raise Compiled
    monkeypatch.setattr(runs, "Driver", boom)
    monkeypatch.setattr(presets, "build", boom)
    monkeypatch.setattr(sweep_cli.sweep, "probe_costs_isolated", boom)


def _errors(capsys):
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return [ln for ln in err.splitlines() if ln.startswith("pgjax: error:")]


class Holder:
    """Another process that takes and releases locks when told (one line of JSON each on its stdin)."""
    PROG = ("import sys, json; from pgjax.runner import lock\n"
            "for line in sys.stdin:\n"
            "    op, d, n, x = json.loads(line)\n"
            "    lock.acquire(d, 'held', name=n, **x) if op == 'take' else lock.release(d, name=n)\n"
            "    print('done', flush=True)")

    def __init__(self):
        self.p = subprocess.Popen([sys.executable, "-c", self.PROG], cwd=ROOT, stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=ROOT))
        self.pid = self.p.pid

    def _do(self, *cmd):
        self.p.stdin.write(json.dumps([cmd[0], str(cmd[1]), *cmd[2:]]) + "\n")
        self.p.stdin.flush()
        assert self.p.stdout.readline().strip() == "done"

    def take(self, directory, name=lock.LOCK_NAME, **extra):
        self._do("take", directory, name, extra)

    def drop(self, directory, name=lock.LOCK_NAME):
        self._do("drop", directory, name, {})

    def kill(self):
        self.p.kill()
        self.p.wait()


def _forge(directory, **record):
    rec = dict(pid=os.getpid(), host=HOST, started=time.time(), command="pgjax train --out x", token="forged")
    rec.update(record)
    path = os.path.join(directory, lock.LOCK_NAME)
    with open(path, "w") as f:
        json.dump(rec, f)
    return path


def _dead_pid():
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """A run stopped after its first chunk (as if killed): config, checkpoint 1, status running."""
    out = tmp_path_factory.mktemp("interrupted") / "run"
    real = runs.run

    def crash(chunks_done):
        raise Compiled   # stands for a kill after chunk 1
    runs.run = lambda *a, **k: real(*a, **k, on_chunk=crash)
    try:
        with pytest.raises(Compiled):
            main(_tab(out, iterations=8))
    finally:
        runs.run = real
    assert not os.path.exists(out / lock.LOCK_NAME)
    return out


def _copy(run, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(run, dst)
    return dst


@pytest.mark.long   # about 16 s on two busy cores: a real `pgjax train` in a subprocess holds the lock
def test_a_second_writer_is_refused_naming_the_first_before_compiling(tmp_path, monkeypatch, capsys):
    """A real `pgjax train` holds --out: a second train (plain, --overwrite, --resume) and a sweep
    into the same directory each exit 2 in one line naming its pid and host, within seconds and
    without building anything; the first run goes on untouched; SIGTERM ends it with 143 and its
    lock gone."""
    out = tmp_path / "run"
    first = subprocess.Popen([sys.executable, "-m", "pgjax"] + _tab(out, iterations=100000), cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while not (out / "summary.json").exists() and time.time() < deadline and first.poll() is None:
        time.sleep(0.1)
    assert first.poll() is None
    config = (out / "config.json").read_bytes()
    _never_compile(monkeypatch)
    for argv in (_tab(out), _tab(out, extra=["--overwrite"]), ["train", "--resume", str(out), "--quiet"],
                 _sweep(out)):
        t = time.perf_counter()
        assert main(argv) == 2, argv
        assert time.perf_counter() - t < 5, argv
        (err,) = _errors(capsys)
        assert f"pid {first.pid} on host {HOST}" in err and str(out) in err, err
    assert (out / "config.json").read_bytes() == config and first.poll() is None
    held = json.loads((out / lock.LOCK_NAME).read_text())
    assert held["pid"] == first.pid and "train" in held["command"]
    first.send_signal(signal.SIGTERM)
    _, err = first.communicate(timeout=300)
    assert first.returncode == 143, err
    assert not (out / lock.LOCK_NAME).exists()


def test_a_sigkilled_holder_does_not_block_resume(interrupted, tmp_path, monkeypatch, capsys):
    """While a live process holds the run's lock, `--resume` is refused naming it; after that process
    is SIGKILLed (its lock file stays, naming a dead pid) the same `--resume` finishes."""
    out = _copy(interrupted, tmp_path)
    holder = Holder()
    try:
        holder.take(out)
        assert main(["train", "--resume", str(out), "--quiet"]) == 2
        (err,) = _errors(capsys)
        assert f"pid {holder.pid} on host {HOST}" in err
    finally:
        holder.kill()            # SIGKILL
    assert json.loads((out / lock.LOCK_NAME).read_text())["pid"] == holder.pid   # left behind
    assert main(["train", "--resume", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert f"taking over the lock left by pid {holder.pid}" in err
    assert json.loads((out / "summary.json").read_text())["status"] == "finished"
    assert not (out / lock.LOCK_NAME).exists()


@pytest.mark.parametrize("case", ["dead pid", "reused pid", "other host, no heartbeat", "no record"])
def test_a_forged_stale_lock_does_not_block_resume(interrupted, tmp_path, capsys, case):
    out = _copy(interrupted, tmp_path)
    if case == "dead pid":
        _forge(out, pid=_dead_pid())
    elif case == "reused pid":   # the pid runs, but it is another process than the one that locked
        _forge(out, pid=os.getppid(), proc_start="1")
    elif case == "other host, no heartbeat":
        path = _forge(out, host="elsewhere", pid=1)
        old = time.time() - lock.STALE_AFTER_S - 60
        os.utime(path, (old, old))
    else:
        path = out / lock.LOCK_NAME
        path.write_text('{"pid": 12')   # cut short while being written
        os.utime(path, (time.time() - 60, time.time() - 60))
    assert main(["train", "--resume", str(out), "--quiet"]) == 0
    assert "taking over" in capsys.readouterr().err
    assert not (out / lock.LOCK_NAME).exists()


@pytest.mark.parametrize("case", ["live pid on this host", "other host with a heartbeat"])
def test_a_forged_live_lock_refuses_resume(interrupted, tmp_path, monkeypatch, capsys, case):
    """A record whose holder may still run refuses even where no flock is held (another host's
    process, or a holder on a filesystem without flock)."""
    out = _copy(interrupted, tmp_path)
    if case == "live pid on this host":
        _forge(out, pid=os.getppid(), proc_start=lock._start_time(os.getppid()))
        who = f"pid {os.getppid()} on host {HOST}"
    else:
        _forge(out, host="elsewhere", pid=4242)
        who = "pid 4242 on host elsewhere"
    _never_compile(monkeypatch)
    assert main(["train", "--resume", str(out), "--quiet"]) == 2
    (err,) = _errors(capsys)
    assert who in err and "pgjax train --out x" in err
    assert (out / lock.LOCK_NAME).exists()   # not ours to remove


def _signal_at_chunk(signum):
    def hook(chunks_done):
        os.kill(os.getpid(), signum)
    return hook


def _raise_at_chunk(chunks_done):
    raise RuntimeError("a bug after chunk 1")


def _term_before_training(*a, **k):
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(5)


@pytest.mark.parametrize("case, code", [("finished", 0), ("error", None), ("SIGINT", 130), ("SIGTERM", 143),
                                        ("SIGTERM before training", 143), ("refused after the lock", 2)])
def test_the_lock_is_released_however_the_run_ends(tmp_path, monkeypatch, capsys, case, code):
    out = tmp_path / "run"
    real = runs.run
    hooks = {"error": _raise_at_chunk, "SIGINT": _signal_at_chunk(signal.SIGINT),
             "SIGTERM": _signal_at_chunk(signal.SIGTERM)}
    if case in hooks:
        monkeypatch.setattr(runs, "run", lambda *a, **k: real(*a, **k, on_chunk=hooks[case]))
    elif case == "SIGTERM before training":
        monkeypatch.setattr(runs, "run", _term_before_training)
    elif case == "refused after the lock":   # a finished run: --resume is refused once it holds the lock
        assert main(_tab(out)) == 0
    argv = ["train", "--resume", str(out), "--quiet"] if case == "refused after the lock" else _tab(out, 8)
    if code is None:
        with pytest.raises(RuntimeError):
            main(argv)
    else:
        assert main(argv) == code
    assert "Traceback" not in capsys.readouterr().err
    assert not (out / lock.LOCK_NAME).exists()
    assert lock._held == {}


def test_runs_run_releases_its_directory_without_the_command(tmp_path):
    """From Python (and for each program of a sweep): ``prepare_out_dir`` takes the lock, ``run``
    releases it, and so does a refusal of ``prepare_out_dir`` after it took it."""
    opts = runs.RunOptions(out=str(tmp_path / "run"), quiet=True)
    runs.prepare_out_dir(opts)
    assert (tmp_path / "run" / lock.LOCK_NAME).exists()
    cfg = presets.make_config("tabular", "ppo", num_envs=8, num_iterations=2, eval_every=2)
    assert runs.run(cfg, opts, say=lambda m: None)[1] == 0
    assert not (tmp_path / "run" / lock.LOCK_NAME).exists() and lock._held == {}
    with pytest.raises(runs.RunError, match="already holds a run"):   # refused once it held the lock
        runs.prepare_out_dir(opts)
    assert not (tmp_path / "run" / lock.LOCK_NAME).exists() and lock._held == {}


def test_the_heartbeat_keeps_a_lock_fresh_and_a_missed_one_makes_it_stale(tmp_path, monkeypatch):
    monkeypatch.setattr(lock, "HEARTBEAT_S", 0.05)
    held = lock.acquire(str(tmp_path), "--out x")
    try:
        path = tmp_path / lock.LOCK_NAME
        old = time.time() - 1000
        os.utime(path, (old, old))
        time.sleep(0.5)
        assert path.stat().st_mtime > old + 900
        rec = dict(held.record, host="elsewhere")
        assert lock.alive(rec, str(tmp_path), path.stat().st_mtime)
        assert not lock.alive(rec, str(tmp_path), path.stat().st_mtime - lock.STALE_AFTER_S - 1)
    finally:
        lock.release(str(tmp_path))
    assert not path.exists()


def test_without_flock_the_record_alone_decides(tmp_path, monkeypatch):
    """A filesystem with no flock (NFS `nolock`): a live holder's record refuses, a dead one's is taken over."""
    def no_flock(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")
    monkeypatch.setattr(lock.fcntl, "flock", no_flock)
    _forge(tmp_path, pid=os.getppid(), proc_start=lock._start_time(os.getppid()))
    with pytest.raises(lock.LockHeld, match=f"pid {os.getppid()}"):
        lock.acquire(str(tmp_path), "--out x")
    _forge(tmp_path, pid=_dead_pid())
    lock.acquire(str(tmp_path), "--out x", say=lambda m: None)
    lock.release(str(tmp_path))
    assert not (tmp_path / lock.LOCK_NAME).exists()
    path = _forge(tmp_path, pid=_dead_pid())
    real_fsync = os.fsync

    def rival_writes(fd):        # another command takes over the same dead lock at the same instant
        real_fsync(fd)
        with open(path, "w") as f:
            json.dump(dict(pid=os.getppid(), host=HOST, token="rival"), f)
    monkeypatch.setattr(lock.os, "fsync", rival_writes)
    with pytest.raises(lock.LockHeld, match=f"pid {os.getppid()}"):
        lock.acquire(str(tmp_path), "--out x", say=lambda m: None)
    assert lock._held == {}


def test_a_dead_hosts_lock_still_flocked_by_the_server_is_replaced_once_stale(tmp_path):
    """NFS keeps a dead client's flock; its record, without a heartbeat for STALE_AFTER_S, is then moved
    aside and a new lock created; with a recent heartbeat it refuses."""
    path = _forge(tmp_path, host="elsewhere", pid=4242)
    fd = os.open(path, os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)          # another open file: stands for the dead client's lock
    try:
        with pytest.raises(lock.LockHeld, match="pid 4242 on host elsewhere"):
            lock.acquire(str(tmp_path), "--out x")
        old = time.time() - lock.STALE_AFTER_S - 60
        os.utime(path, (old, old))
        said = []
        held = lock.acquire(str(tmp_path), "--out x", say=said.append)
        assert held.record["pid"] == os.getpid() and "pid 4242 on host elsewhere" in said[0]
        assert json.loads(open(path).read())["pid"] == os.getpid()
    finally:
        os.close(fd)
        lock.release(str(tmp_path))
    assert os.listdir(tmp_path) == []


def test_a_sweep_out_and_its_run_directories_are_locked_per_process(tmp_path, monkeypatch, capsys):
    """A sweep's OUT: refused while a train or another sweep holds it; process 1 of 2 is refused
    while OUT's own lock is held by anything but process 0 of two processes, and goes on (to
    the rendezvous) beside that process 0; a second process 1 is refused; a run directory of
    the sweep that another process holds is refused before its program is built."""
    out = tmp_path / "sweep"
    out.mkdir()
    proc1 = ["--num-processes", "2", "--process-id", "1"]

    class Joined(BaseException):
        pass

    def join(*a, **k):
        raise Joined
    monkeypatch.setattr(sweep_cli.peers, "rendezvous", join)
    _never_compile(monkeypatch)
    other = Holder()
    try:
        other.take(out, process=0, num_processes=1)     # a single-process sweep
        for argv in (_sweep(out), _sweep(out, proc1), _tab(out, extra=["--overwrite"])):
            assert main(argv) == 2, argv
            (err,) = _errors(capsys)
            assert f"pid {other.pid} on host {HOST}" in err, err
        other.drop(out)
        other.take(out, process=0, num_processes=2)     # process 0 of this two-process sweep
        with pytest.raises(Joined):                      # past the locks, on to the rendezvous
            main(_sweep(out, proc1))
        assert lock._held == {}
        other.take(out, f"{lock.LOCK_NAME}-process1", process=1, num_processes=2)   # a process 1 already runs
        assert main(_sweep(out, proc1)) == 2
        (err,) = _errors(capsys)
        assert f"pid {other.pid}" in err and "process 1 of 2" in err
        other.drop(out)
        other.drop(out, f"{lock.LOCK_NAME}-process1")
        monkeypatch.undo()      # the run directory: a real single-process sweep up to its first program
        run_dir = out / "runs" / "ppo-p0"
        run_dir.mkdir(parents=True)
        other.take(run_dir)
        monkeypatch.setattr(runs, "Driver", lambda *a, **k: (_ for _ in ()).throw(Compiled()))
        assert main(_sweep(out)) == 2
        (err,) = _errors(capsys)
        assert f"pid {other.pid}" in err and str(run_dir) in err
    finally:
        other.kill()
    assert not (out / lock.LOCK_NAME).exists() and lock._held == {}
