"""A full disk, by fault injection (issue 27): ENOSPC while writing metrics.csv, a checkpoint,
summary.json or config.json stops the run in one line naming the file, exit status 74
(``io.EXIT_WRITE_FAILED``), every file left complete and the previous checkpoint restoring; once
there is space, ``--resume`` finishes with the uninterrupted run's bytes. The same on a real
tmpfs that fills up (root only)."""
import errno
import json
import os
import shutil
import subprocess
import sys

import pytest

from pgjax.cli import main
from pgjax.runner import io

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TIMINGS = ("wall_s", "compile_s", "run_s", "initial_eval_s", "env_steps_per_s")
ENOSPC = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def _tab(out, iterations=8, extra=()):
    return ["train", "--env", "tabular", "--method", "ppo", "--seeds", "2", "--seed", "1",
            "--num-envs", "8", "--iterations", str(iterations), "--eval-every", "2", "--out", str(out),
            "--quiet", *extra]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "run"
    assert main(_tab(out)) == 0
    return out


def _summary(out):
    s = json.loads((out / "summary.json").read_text())
    return {k: v for k, v in s.items() if k not in TIMINGS}


def _fd_path(fd):
    return os.readlink(f"/proc/self/fd/{fd}")


def _assert_complete(out):
    """Every file left is whole: JSON parses, metrics.csv ends in a full row, no temporary file or
    orbax temporary directory remains, the newest checkpoint restores."""
    for name in ("config.json", "summary.json"):
        if (out / name).exists():
            json.loads((out / name).read_text())
    text = (out / "metrics.csv").read_text() if (out / "metrics.csv").exists() else ""
    assert not text or text.endswith("\n")
    rows = [r.split(",") for r in text.splitlines()]
    assert all(len(r) == len(rows[0]) for r in rows)
    left = [p for p in out.rglob("*") if ".tmp" in p.name or "orbax-checkpoint-tmp" in p.name]
    assert not left, left
    from pgjax.runner import runs
    if io.latest_step(str(out)) is not None:
        runs.load_run(str(out))


def _inject_metrics(monkeypatch, nth):
    """The ``nth`` append to metrics.csv (1 = the header) writes half its bytes, then ENOSPC."""
    real, calls = os.write, []

    def write(fd, data):
        if _fd_path(fd).endswith("metrics.csv"):
            calls.append(1)
            if len(calls) == nth:
                return real(fd, data[:len(data) // 2])
            if len(calls) > nth:
                raise ENOSPC
        return real(fd, data)
    monkeypatch.setattr(os, "write", write)


def _inject_fsync(monkeypatch, name, nth):
    """The ``nth`` fsync of ``name``'s temporary file fails with ENOSPC."""
    real, calls = os.fsync, []

    def fsync(fd):
        if _fd_path(fd).endswith(name + ".tmp"):
            calls.append(1)
            if len(calls) == nth:
                raise ENOSPC
        return real(fd)
    monkeypatch.setattr(os, "fsync", fsync)


def _inject_checkpoint(monkeypatch, step):
    """Saving checkpoint ``step`` fails as tensorstore reports a full disk, after orbax made its
    temporary directory."""
    import orbax.checkpoint as ocp
    real = ocp.CheckpointManager.save

    def save(self, s, *args, **kw):
        if s == step:
            tmp = os.path.join(str(self.directory), f"{s}.orbax-checkpoint-tmp")
            os.makedirs(os.path.join(tmp, "state"), exist_ok=True)
            open(os.path.join(tmp, "state", "part"), "wb").write(b"x" * 100)
            raise ValueError(f'RESOURCE_EXHAUSTED: Error writing "0/0" in OCDBT database at local file "{tmp}": '
                             "No space left on device [os_error_code='28']")
        return real(self, s, *args, **kw)
    monkeypatch.setattr(ocp.CheckpointManager, "save", save)


def _inject_figure(monkeypatch):
    """The learning curve's PNG fails half written."""
    from matplotlib.figure import Figure

    def savefig(self, path, **kw):
        open(path, "wb").write(b"\x89PNG")
        raise ENOSPC
    monkeypatch.setattr(Figure, "savefig", savefig)


@pytest.mark.parametrize("what, inject, name, kept", [
    ("metrics", lambda m: _inject_metrics(m, 2), "metrics.csv", None),           # chunk 1's rows, half written
    ("metrics", lambda m: _inject_metrics(m, 4), "metrics.csv", 2),              # chunk 3's rows
    ("checkpoint", lambda m: _inject_checkpoint(m, 3), os.path.join("checkpoints", "3"), 2),
    ("summary", lambda m: _inject_fsync(m, "summary.json", 2), "summary.json", 2),
    ("figure", _inject_figure, "learning_curve.png", 4),   # drawn before the summary says finished
])
def test_a_full_disk_stops_in_one_line_and_resume_is_identical(reference, tmp_path, monkeypatch, capsys, what,
                                                               inject, name, kept):
    out = tmp_path / "run"
    capsys.readouterr()
    with monkeypatch.context() as m:
        inject(m)
        assert main(_tab(out)) == io.EXIT_WRITE_FAILED
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    line = err[0]
    assert f"could not write {out / name}: No space left on device" in line, line
    assert f"pgjax train --resume {out}" in line and (f"checkpoint is chunk {kept}" if kept else "none") in line
    _assert_complete(out)
    assert io.latest_step(str(out)) == kept
    assert main(["train", "--resume", str(out), "--quiet"]) == 0
    assert (out / "metrics.csv").read_bytes() == (reference / "metrics.csv").read_bytes()
    assert _summary(out) == _summary(reference)


def test_a_full_disk_at_config_json_is_one_line(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    capsys.readouterr()
    _inject_fsync(monkeypatch, "config.json", 1)
    assert main(_tab(out)) == io.EXIT_WRITE_FAILED
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"could not write {out / 'config.json'}" in err[0], err
    assert "rerun the same command" in err[0]
    assert os.listdir(out) == []   # no config.json, no config.json.tmp


def test_append_text_cuts_a_short_write_back():
    """A short ``os.write`` followed by ENOSPC leaves the file as it was, not ending in half a row."""
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "m.csv")
        assert io.append_text(p, "a,b\n") == 4
        real = os.write
        state = {"n": 0}

        def write(fd, data):
            state["n"] += 1
            if state["n"] == 1:
                return real(fd, data[:3])
            raise ENOSPC
        os.write = write
        try:
            with pytest.raises(io.WriteFailed, match="No space left on device"):
                io.append_text(p, "1,2\n3,4\n")
        finally:
            os.write = real
        assert open(p).read() == "a,b\n"


def test_tensorstore_errors_logged_after_the_one_line_are_dropped_and_others_kept(caplog):
    """orbax's worker threads and asyncio may log a failed write's tensorstore error after the save
    has raised (seen on a real full tmpfs, one run in five): those records are dropped, any other
    error still shows."""
    import logging
    io._drop_leftover_async_errors()
    spec = "RESOURCE_EXHAUSTED: Failed to write: No space left on device [tensorstore_spec='{}']"
    with caplog.at_level(logging.ERROR):
        logging.getLogger("absl").error("_SignalingThread.run() raised an exception: %s", spec)
        try:
            raise ValueError(spec)
        except ValueError:
            logging.getLogger("asyncio").error("Task exception was never retrieved", exc_info=True)
        logging.getLogger("absl").error("something else went wrong")
    assert [r.getMessage() for r in caplog.records] == ["something else went wrong"]


def _tmpfs(path, size):
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    return r.returncode == 0


@pytest.mark.long   # two CLI processes on a 1 MB tmpfs: about 10 s with a warm cache, 2 min cold
@pytest.mark.skipif(os.name != "posix" or os.geteuid() != 0, reason="mounting a tmpfs needs root")
def test_a_real_full_tmpfs_then_resume(reference, tmp_path):
    mnt = tmp_path / "mnt"
    if not _tmpfs(mnt, "1m"):
        pytest.skip("mount -t tmpfs is not permitted here")
    try:
        filler = mnt / "filler"
        fd = os.open(filler, os.O_WRONLY | os.O_CREAT)
        try:
            while True:
                os.write(fd, b"\0" * 4096)
        except OSError:
            pass
        os.close(fd)
        os.truncate(filler, os.path.getsize(filler) - 100 * 1024)   # about two checkpoints' room
        out = mnt / "run"
        env = dict(os.environ, PYTHONPATH=ROOT)
        r = subprocess.run([sys.executable, "-m", "pgjax", *_tab(out)], capture_output=True, text=True, env=env)
        err = [line for line in r.stderr.strip().splitlines() if not line.startswith(("W0", "I0"))]
        assert r.returncode == io.EXIT_WRITE_FAILED, r.stderr[-3000:]
        assert len(err) == 1 and "No space left on device" in err[0] and str(out) in err[0], r.stderr[-3000:]
        _assert_complete(out)
        filler.unlink()
        r = subprocess.run([sys.executable, "-m", "pgjax", "train", "--resume", str(out), "--quiet"],
                           capture_output=True, text=True, env=env)
        assert r.returncode == 0, r.stderr[-3000:]
        assert (out / "metrics.csv").read_bytes() == (reference / "metrics.csv").read_bytes()
        assert _summary(out) == _summary(reference)
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)
        shutil.rmtree(mnt, ignore_errors=True)
