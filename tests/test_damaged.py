"""Damaged files, by fault injection (issue 27): a truncated, garbled or emptied newest checkpoint
is named by ``pgjax eval`` and ``--resume``, which go on from the one before it (two are kept);
when none restores, one line and exit 2, nothing changed, never a restart from scratch. A
``config.json`` edited into invalid JSON, or naming a setting this pgjax lacks (another version
wrote it), or holding a bad value: one line naming the file and the setting, exit 2."""
import functools
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from pgjax.cli import main
from run_helpers import crash_run_after, tabular_argv
from pgjax.runner import io, runs

TIMINGS = ("wall_s", "compile_s", "run_s", "initial_eval_s", "env_steps_per_s")





@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "run"
    assert main(tabular_argv(out)) == 0
    assert io.all_steps(str(out)) == [3, 4]
    return out


def _files(d):
    return sorted(p for p in d.rglob("*") if p.is_file())


def truncate(d):
    for p in _files(d):
        with open(p, "r+b") as f:
            f.truncate(p.stat().st_size // 2)


def garble(d, only=None):
    rng = np.random.default_rng(0)
    for p in _files(d):
        if only and only not in str(p.relative_to(d)):
            continue
        b = bytearray(p.read_bytes())
        if b:
            i = len(b) // 2
            b[i:i + 8] = rng.integers(0, 256, 8, dtype=np.uint8).tobytes()
            p.write_bytes(bytes(b))


def empty(d):
    shutil.rmtree(d)
    d.mkdir()


DAMAGE = {"truncated": truncate, "garbled": garble, "garbled data": functools.partial(garble, only="/d/"),
          "garbled meta": functools.partial(garble, only="meta"), "emptied": empty}


def _copy(reference, tmp_path):
    d = tmp_path / "run"
    shutil.copytree(reference, d)
    return d


def _one_line(capsys, caplog=None):
    """stderr's lines, with no traceback (and no orbax error logged, which a command prints)."""
    err = capsys.readouterr().err.strip().splitlines()
    assert "Traceback" not in "\n".join(err), err
    if caplog is not None:
        logged = [r.getMessage()[:200] for r in caplog.records if r.levelname in ("ERROR", "CRITICAL")]
        assert not logged, logged
        caplog.clear()
    return err


@pytest.mark.parametrize("kind", list(DAMAGE))
def test_eval_uses_the_checkpoint_before_a_damaged_one(reference, tmp_path, capsys, caplog, kind):
    d = _copy(reference, tmp_path)
    DAMAGE[kind](d / "checkpoints" / "4")
    capsys.readouterr()
    assert main(["eval", str(d), "--episodes", "2"]) == 0
    err = _one_line(capsys, caplog)
    assert len(err) == 1 and f"checkpoint {d / 'checkpoints' / '4'} (" in err[0] and "is damaged" in err[0], err
    assert "using checkpoint 3" in err[0]
    assert json.loads((d / "eval.json").read_text())["checkpoint_chunk"] == 3
    assert (d / "checkpoints" / "4").is_dir()   # eval reads only: nothing is moved


def test_no_checkpoint_restores_is_one_line(reference, tmp_path, capsys, caplog):
    d = _copy(reference, tmp_path)
    garble(d / "checkpoints" / "4")
    truncate(d / "checkpoints" / "3")
    capsys.readouterr()
    assert main(["eval", str(d), "--episodes", "2"]) == 2
    err = _one_line(capsys, caplog)
    assert len(err) == 1 and "no checkpoint restores" in err[0], err
    assert str(d / "checkpoints" / "4") in err[0] and str(d / "checkpoints" / "3") in err[0]
    summary = json.loads((d / "summary.json").read_text())
    (d / "summary.json").write_text(json.dumps(dict(summary, status="interrupted")))
    before = (d / "metrics.csv").read_bytes()
    assert main(["train", "--resume", str(d), "--quiet"]) == 2
    err = _one_line(capsys, caplog)
    assert len(err) == 1 and "no checkpoint restores" in err[0] and "nothing was changed" in err[0], err
    assert (d / "metrics.csv").read_bytes() == before   # not started again from scratch
    assert io.all_steps(str(d)) == [3, 4]


def test_resume_sets_a_damaged_checkpoint_aside(reference, tmp_path, monkeypatch, capsys, caplog):
    out = tmp_path / "run"
    crash_run_after(monkeypatch, 3, tabular_argv(out))
    assert io.all_steps(str(out)) == [2, 3]
    garble(out / "checkpoints" / "3")
    capsys.readouterr()
    assert main(["train", "--resume", str(out), "--quiet"]) == 0
    err = _one_line(capsys, caplog)
    assert any(f"checkpoint {out / 'checkpoints' / '3'} (" in e and "using checkpoint 2" in e
               for e in err), err
    assert (out / "metrics.csv").read_bytes() == (reference / "metrics.csv").read_bytes()
    s, r = (json.loads((p / "summary.json").read_text()) for p in (out, reference))
    assert {k: v for k, v in s.items() if k not in TIMINGS} == {k: v for k, v in r.items() if k not in TIMINGS}
    assert (out / "checkpoints" / "3.damaged").is_dir() and io.all_steps(str(out)) == [3, 4]


def test_resume_without_a_checkpoint_says_so(reference, tmp_path, monkeypatch, capsys):
    """Killed before its first checkpoint (``--checkpoint-every 0``): the resume starts from the
    beginning and says so (a silent restart looked like a resume)."""
    out = tmp_path / "run"
    crash_run_after(monkeypatch, 1, tabular_argv(out, extra=["--checkpoint-every", "0"]))
    capsys.readouterr()
    assert main(["train", "--resume", str(out), "--quiet"]) == 0
    assert any("no checkpoint yet: training starts again from the beginning" in e for e in _one_line(capsys))
    assert (out / "metrics.csv").read_bytes() == (reference / "metrics.csv").read_bytes()


def _edit_record(d, edit):
    p = d / "config.json"
    rec = json.loads(p.read_text())
    out = edit(rec)
    p.write_text(out if isinstance(out, str) else json.dumps(rec))


@pytest.mark.parametrize("edit, expect", [
    (lambda r: json.dumps(r)[:-40], "not valid JSON"),
    (lambda r: "\ufeff{" + "\x00" * 8, "not valid JSON"),
    (lambda r: r["settings"].update(lr_warmup=3), "setting 'lr_warmup' does not exist in this pgjax"),
    (lambda r: r["settings"].update(lr="fast"), "lr must be a number"),
    (lambda r: r.pop("settings"), "not a pgjax config.json (no 'settings')"),
    (lambda r: r.update(settings=[1, 2]), "'settings' must be an object"),
])
def test_a_bad_config_json_is_one_line(reference, tmp_path, capsys, edit, expect):
    d = _copy(reference, tmp_path)
    _edit_record(d, edit)
    summary = json.loads((d / "summary.json").read_text())
    (d / "summary.json").write_text(json.dumps(dict(summary, status="interrupted")))
    capsys.readouterr()
    for argv in (["train", "--resume", str(d), "--quiet"], ["eval", str(d), "--episodes", "2"],
                 ["train", "--config", str(d), "--out", str(tmp_path / "again"), "--quiet"]):
        assert main(argv) == 2, argv
        err = _one_line(capsys)
        assert len(err) == 1 and expect in err[0] and str(d / "config.json") in err[0], (argv, err)
    assert not (tmp_path / "again").exists() and json.loads((d / "summary.json").read_text())["chunks_done"] == 4


def test_a_garbled_summary_does_not_block_a_resume(tmp_path):
    """summary.json only says whether the run is over; unreadable, the checkpoint decides."""
    (tmp_path / "config.json").write_text("{}")
    (tmp_path / "summary.json").write_bytes(b"\x89{\"status\": \"runn")
    runs.prepare_out_dir(runs.RunOptions(out=str(tmp_path), resume=True))


def test_the_command_prints_only_its_line(reference, tmp_path):
    """As a user runs it: orbax's logged errors and the 'Event loop is closed' tracebacks that reads
    left in flight by a failed restore printed after the line (seen) do not reach stderr."""
    d = _copy(reference, tmp_path)
    garble(d / "checkpoints" / "4")
    truncate(d / "checkpoints" / "3")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    r = subprocess.run([sys.executable, "-m", "pgjax", "eval", str(d), "--episodes", "2"], capture_output=True,
                       text=True, env=dict(os.environ, PYTHONPATH=root), timeout=300)
    err = [line for line in r.stderr.splitlines() if not line.startswith(("W0", "I0"))]
    assert r.returncode == 2 and len(err) == 1 and "no checkpoint restores" in err[0], r.stderr[-3000:]


def test_only_the_leftover_async_errors_are_dropped(tmp_path, caplog):
    """test_the_command_prints_only_its_line sees those errors only under some timings (they
    printed on a loaded machine, and were logged in a test run); the filters themselves,
    deterministically: once orbax restores, 'Event loop is closed' and asyncio's unretrieved
    tensorstore errors are dropped, and every other error still reaches the hook or the log."""
    import logging
    io.save_state(str(tmp_path), 1, {"x": np.arange(3.0)}, {"chunks_done": 1})
    garble(tmp_path / "checkpoints" / "1")
    seen, before = [], sys.unraisablehook
    sys.unraisablehook = seen.append
    try:
        with pytest.raises(io.DamagedCheckpoint, match="no checkpoint restores"):
            io.restore_state(str(tmp_path), {"x": np.zeros(3)})
        hook = sys.unraisablehook

        class Unraisable:
            exc_type, exc_traceback, err_msg, object = RuntimeError, None, None, None

            def __init__(self, e):
                self.exc_value = e
        hook(Unraisable(RuntimeError("Event loop is closed")))
        other = Unraisable(RuntimeError("something else"))
        hook(other)
    finally:
        sys.unraisablehook = before
    assert seen == [other]
    caplog.clear()
    log = logging.getLogger("asyncio")
    for e in (ValueError("DATA_LOSS: checksum [tensorstore_spec='{}']"), ValueError("another")):
        try:
            raise e
        except ValueError:
            log.error("Future exception was never retrieved\nfuture: <Future>", exc_info=True)
    assert [str(r.exc_info[1]) for r in caplog.records] == ["another"]
