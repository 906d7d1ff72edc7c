"""Run artefacts: config.json, metrics.csv (streamed), summary.json, learning_curve.png, and the
whole-run checkpoints under ``checkpoints/`` (orbax-checkpoint).

Every file is written so that a process killed at any moment leaves it complete or absent: JSON
and PNG files go to a temporary name and are renamed into place; metrics.csv grows by whole
chunks of rows, each appended with one ``write`` call (and on resume it is cut back to the length
its checkpoint recorded); orbax writes a checkpoint into a temporary directory and renames it
when complete.

A write that fails (a full disk, a quota) raises ``WriteFailed`` naming the file and the reason,
after removing what it had begun (a temporary file, the partial rows, orbax's temporary
checkpoint directory), so every file left is still complete. A checkpoint that does not restore
(truncated, garbled: orbax's JSON and tensorstore's checksums refuse it) is reported and the
previous one restored; ``DamagedCheckpoint`` when none restores.
"""
from __future__ import annotations

import contextlib
import errno
import glob
import json
import logging
import math
import os
import re
import shutil
import sys
import time
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence

import jax
import numpy as np

from pgjax.runner.machine import PACKAGES, package_versions  # noqa: F401  (re-exported: runs record them)

CHECKPOINTS = "checkpoints"
EXIT_WRITE_FAILED = 74   # sysexits.h's EX_IOERR: not 2, the input was fine


class WriteFailed(Exception):
    """An artefact could not be written (``path``, the system's ``reason``); what was there before
    is left complete. ``hint``: how to continue once there is space (set by the command)."""

    def __init__(self, path: str, reason: str):
        super().__init__(f"could not write {path}: {reason}")
        self.path, self.reason, self.context, self.hint = path, reason, None, None

    def line(self) -> str:
        """The one line a command prints."""
        return (f"pgjax: {self}" + (f" ({self.context})" if self.context else "")
                + f"; every file kept is complete; once there is space, {self.hint or 'rerun the same command'}")


class DamagedCheckpoint(Exception):
    """No checkpoint of a run directory restores (each one named, with the reason)."""


def _reason(e: BaseException) -> str:
    """A short reason for a failed read or write: the OS's words where tensorstore gives an errno,
    else the message without tensorstore's spec, the last 200 characters."""
    text = str(e.strerror if isinstance(e, OSError) and e.strerror else e)
    code = re.search(r"os_error_code='(\d+)'", text)
    if code:
        return os.strerror(int(code.group(1)))
    text = " ".join(text.split(" [tensorstore_spec")[0].split())
    text = f"{type(e).__name__}: {text}" if not isinstance(e, (OSError, ValueError)) else text
    return text if len(text) <= 200 else "…" + text[-200:]


def _remove(path: str) -> None:
    with contextlib.suppress(OSError):
        os.remove(path)


def _finite_or_none(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite_or_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite_or_none(v) for v in x]
    return x


def write_json(path: str, obj) -> None:
    """Write ``obj`` as JSON atomically (temporary file + rename); non-finite floats become null.
    ``WriteFailed`` when it cannot be written: the temporary file is removed, ``path`` is as before."""
    text = json.dumps(_finite_or_none(obj), indent=2, sort_keys=True, default=float, allow_nan=False)
    tmp = path + ".tmp"
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        _remove(tmp)
        raise WriteFailed(path, _reason(e)) from None


def make_writable_dir(path: str) -> None:
    """Create ``path`` and probe a write into it; raises ``OSError`` when either fails."""
    os.makedirs(path, exist_ok=True)
    probe = os.path.join(path, f".pgjax-write-test-{os.getpid()}")
    with open(probe, "w") as f:
        f.write("ok")
    os.remove(probe)


def read_json(path: str):
    with open(path) as f:
        return json.load(f)


def metrics_rows(iter_metrics: Dict[str, np.ndarray], eval_returns: np.ndarray,
                 labels: Mapping[str, Sequence], first_iteration: int, steps_per_iter: int,
                 columns: Sequence[str]) -> str:
    """CSV text of one chunk: a row per run per iteration, run-major within the chunk.

    ``iter_metrics`` leaves are ``[R, I]`` (I iterations of the chunk), ``eval_returns`` ``[R, E]``
    (the chunk's evaluation, reported on its last iteration). ``labels``: the leading columns, each
    a list of R values (``{"seed": ids}`` for a run, ``{"config": …, "seed": …}`` for a sweep).
    ``columns`` = the label names, iteration, env_steps, the metric names, eval_return. Floats are
    written with ``repr`` (exact)."""
    names = list(columns[len(labels) + 2:-1])
    num_seeds, num_iters = np.asarray(iter_metrics[names[0]]).shape
    lines = []
    for s in range(num_seeds):
        for i in range(num_iters):
            it = first_iteration + i
            row = [str(v[s]) for v in labels.values()] + [str(it), str(it * steps_per_iter)]
            row += [repr(float(iter_metrics[n][s, i])) for n in names]
            row.append(repr(float(np.mean(eval_returns[s]))) if i == num_iters - 1 else "")
            lines.append(",".join(row))
    return "\n".join(lines) + "\n"


def append_text(path: str, text: str) -> int:
    """Append ``text`` with one ``write`` call (another only after a short one), flushed to disk;
    returns the file's new size. When the write fails or stays short (a full disk) the file is cut
    back to its size before and ``WriteFailed`` raised: it never ends in a partial row."""
    data = text.encode()
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    except OSError as e:
        raise WriteFailed(path, _reason(e)) from None
    try:
        before = os.fstat(fd).st_size
        try:
            done = 0
            while done < len(data):
                n = os.write(fd, data[done:])
                if n <= 0:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                done += n
            os.fsync(fd)
        except OSError as e:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, before)
            raise WriteFailed(path, _reason(e)) from None
        return os.fstat(fd).st_size
    finally:
        os.close(fd)


def truncate(path: str, size: int) -> None:
    """Cut ``path`` back to ``size`` bytes (resume: drop rows written after the checkpoint)."""
    with open(path, "r+b") as f:
        f.truncate(size)


def plot_learning_curve(path: str, eval_returns: np.ndarray, steps_per_chunk: int, title: str,
                        initial: Optional[np.ndarray] = None, diverged_at: Optional[int] = None) -> None:
    """Evaluation return vs env steps (per seed): mean over seeds, ± 1 std band when there are
    several seeds, markers when there are few points; ``initial [S]`` adds the point at step 0;
    ``diverged_at`` (a chunk index) marks where the run became non-finite."""
    import matplotlib   # deferred: slow to import, and only the end of a run draws
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt   # after the backend is chosen

    per_seed = np.asarray(eval_returns, float).mean(axis=-1)          # [S, C]
    x = steps_per_chunk * np.arange(1, per_seed.shape[1] + 1)
    if initial is not None:
        per_seed = np.concatenate([np.asarray(initial, float)[:, None], per_seed], axis=1)
        x = np.concatenate([[0], x])
    mean, std = per_seed.mean(0), per_seed.std(0)   # a diverged seed makes the mean NaN: shown as a gap
    num_seeds = per_seed.shape[0]
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    marker = "o" if len(x) <= 30 else None
    ax.plot(x, mean, marker=marker, label=f"mean over {num_seeds} seeds" if num_seeds > 1 else "1 seed")
    if num_seeds > 1:
        ax.fill_between(x, mean - std, mean + std, alpha=0.3, label="± 1 std over seeds")
    if diverged_at is not None:
        xd = steps_per_chunk * (diverged_at + 1)
        ax.axvline(xd, color="red", linestyle="--", label="diverged (non-finite)")
    ax.set_xlabel("env steps (per seed)")
    ax.set_ylabel("evaluation return (deterministic policy)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path + ".tmp.png"
    try:
        fig.savefig(tmp, dpi=100)
        os.replace(tmp, path)
    except OSError as e:
        _remove(tmp)
        raise WriteFailed(path, _reason(e)) from None
    finally:
        plt.close(fig)


# --------------------------------------------------------------------------- checkpoints (orbax)

def _manager(run_dir: str, max_to_keep: int = 2):
    """An orbax manager of this process's own run directory. Each process checkpoints its own
    directories, so orbax's cross-process barriers are off (the process is its own primary host)
    even when library code calls this under ``jax.distributed``; ``pgjax sweep`` does not use it."""
    import orbax.checkpoint as ocp   # deferred: slow to import; commands that never checkpoint skip it
    me = jax.process_index()
    return ocp.CheckpointManager(
        os.path.abspath(os.path.join(run_dir, CHECKPOINTS)),
        options=ocp.CheckpointManagerOptions(
            max_to_keep=max_to_keep, enable_async_checkpointing=False,
            multiprocessing_options=ocp.options.MultiprocessingOptions(primary_host=me, active_processes={me})))


def _nonempty(tree) -> dict:
    """The leaves of ``tree`` that hold data, keyed by their flat index (orbax cannot store
    zero-size arrays, e.g. MJX's ``act`` of a model without activations)."""
    return {str(i): x for i, x in enumerate(jax.tree.leaves(tree)) if int(np.prod(np.shape(x))) > 0}


@contextlib.contextmanager
def _orbax_errors_unlogged():
    """orbax logs a failed write's traceback from its worker threads (absl, level ERROR) before
    raising it here; the caller reports it in one line instead."""
    log = logging.getLogger("absl")
    was = log.disabled
    log.disabled = True
    try:
        yield
    finally:
        log.disabled = was


class _LeftoverTensorstoreErrors(logging.Filter):
    """A tensorstore error logged at ERROR after the failed save or restore has raised (so after
    ``_orbax_errors_unlogged`` ended): asyncio's 'Task/Future exception was never retrieved' for
    the other reads or writes in flight, or one of orbax's worker threads (e.g.
    ``write_metadata_after_commits``) logging through absl. The command's one line reports it."""

    def filter(self, record: logging.LogRecord) -> bool:
        e = record.exc_info[1] if record.exc_info else None
        return not (record.levelno >= logging.ERROR
                    and ("tensorstore_spec" in record.getMessage() or "tensorstore_spec" in str(e)))


def _drop_leftover_async_errors() -> None:
    """Reads or writes a failed restore or save left in flight complete after orbax closed its event
    loop: each completion's ``call_soon_threadsafe`` raises 'Event loop is closed' (printed as a
    traceback), each unretrieved error is logged by asyncio, and a worker thread may log the failure
    through absl, around the command's one line (they can arrive before the failure does, so this
    is installed before any save or restore). Those, and only those, are dropped."""
    for name in ("asyncio", "absl"):
        log = logging.getLogger(name)
        if not any(isinstance(f, _LeftoverTensorstoreErrors) for f in log.filters):
            log.addFilter(_LeftoverTensorstoreErrors())
    previous = sys.unraisablehook
    if getattr(previous, "pgjax_drops_closed_loop", False):
        return

    def hook(unraisable):
        e = unraisable.exc_value
        if not (isinstance(e, RuntimeError) and str(e) == "Event loop is closed"):
            previous(unraisable)
    hook.pgjax_drops_closed_loop = True
    sys.unraisablehook = hook


def step_dir(run_dir: str, step: int) -> str:
    """Where checkpoint ``step`` of ``run_dir`` lives once complete."""
    return os.path.join(run_dir, CHECKPOINTS, str(step))


def save_state(run_dir: str, step: int, state: Any, meta: dict) -> None:
    """Save the run state pytree and its JSON metadata as checkpoint ``step`` (atomic; the two
    newest are kept). Zero-size leaves are not stored; ``restore_state`` recreates them.
    ``WriteFailed`` when it cannot be written (tensorstore reports a full disk as a ``ValueError``):
    orbax's temporary directory is removed and the checkpoints before it are untouched."""
    import orbax.checkpoint as ocp   # deferred: see _manager
    _drop_leftover_async_errors()
    mgr, failed = _manager(run_dir), None
    try:
        with _orbax_errors_unlogged():
            # host numpy copies: orbax refuses process-local jax.Arrays once jax.distributed is up
            # (library code may run one), and a run's state is small
            mgr.save(step, args=ocp.args.Composite(
                state=ocp.args.StandardSave(_nonempty(jax.device_get(state))),
                meta=ocp.args.JsonSave(_finite_or_none(meta))))
            mgr.wait_until_finished()
    except (OSError, ValueError) as e:
        failed = e
    finally:
        with _orbax_errors_unlogged(), contextlib.suppress(OSError, ValueError):
            mgr.close()
    if failed is not None:
        _remove_tmp_checkpoint(step_dir(run_dir, step))
        raise WriteFailed(step_dir(run_dir, step), _reason(failed))


def _remove_tmp_checkpoint(final: str, tries: int = 50) -> None:
    """Remove orbax's temporary directories of checkpoint ``final``. orbax's other writers (the item
    beside the failed one, the metadata) can still create files in it after the failure reached
    here, which left it behind on a real full tmpfs (seen): removed until it stays gone."""
    for _ in range(tries):
        left = glob.glob(glob.escape(final) + ".orbax-checkpoint-tmp*")
        for tmp in left:
            shutil.rmtree(tmp, ignore_errors=True)
        if not left:
            return
        time.sleep(0.05)


def latest_step(run_dir: str) -> Optional[int]:
    """The newest complete checkpoint step of ``run_dir``, or None."""
    steps = all_steps(run_dir)
    return steps[-1] if steps else None


def all_steps(run_dir: str) -> List[int]:
    """The complete checkpoint steps of ``run_dir``, oldest first."""
    if not os.path.isdir(os.path.join(run_dir, CHECKPOINTS)):
        return []
    with _orbax_errors_unlogged():   # a damaged step's metadata is logged; restore_state names it
        mgr = _manager(run_dir)
        try:
            return sorted(mgr.all_steps())
        finally:
            mgr.close()


def restore_state(run_dir: str, like: Any, step: Optional[int] = None,
                  say: Callable[[str], None] = lambda m: None):
    """``(state, meta)`` of checkpoint ``step`` (default: the newest that restores) into the structure
    of ``like`` (a pytree of arrays or ``jax.ShapeDtypeStruct``, e.g. ``jax.eval_shape`` of the
    init); the leaves come back as host numpy arrays.

    With ``step`` None a newer checkpoint that does not restore (truncated, garbled, emptied) is
    skipped for the one before it, and once one restores ``say`` gets one line naming those skipped
    and why; ``DamagedCheckpoint`` naming each when none restores (``FileNotFoundError`` when there
    is none)."""
    import orbax.checkpoint as ocp   # deferred: see _manager
    steps = [step] if step is not None else all_steps(run_dir)[::-1]
    if not steps:
        raise FileNotFoundError(f"no checkpoint in {os.path.join(run_dir, CHECKPOINTS)}")
    target = {k: np.zeros(np.shape(x), x.dtype) for k, x in _nonempty(like).items()}   # restored as numpy
    damaged = []
    _drop_leftover_async_errors()
    with _orbax_errors_unlogged():
        mgr = _manager(run_dir)
        try:
            for s in steps:
                try:
                    out = mgr.restore(s, args=ocp.args.Composite(state=ocp.args.StandardRestore(target),
                                                                 meta=ocp.args.JsonRestore()))
                    break
                # whatever reading a damaged checkpoint raises: orbax's JSON (JSONDecodeError,
                # UnicodeDecodeError), tensorstore's checksums and sizes (ValueError), a missing item
                # (KeyError)
                except Exception as e:   # noqa: BLE001
                    damaged.append(f"{step_dir(run_dir, s)} ({_reason(e)})")
            else:
                raise DamagedCheckpoint("no checkpoint restores: " + "; ".join(damaged))
        finally:
            mgr.close()
    if damaged:
        one = len(damaged) == 1
        say(f"pgjax: checkpoint{'' if one else 's'} {'; '.join(damaged)} {'is' if one else 'are'} damaged; "
            f"using checkpoint {s} before {'it' if one else 'them'}")
    leaves, treedef = jax.tree.flatten(like)
    stored = out["state"]
    full = [np.asarray(stored[str(i)]) if str(i) in stored else np.zeros(np.shape(x), x.dtype)
            for i, x in enumerate(leaves)]
    return jax.tree.unflatten(treedef, full), out["meta"]


def set_aside_after(run_dir: str, step: int) -> List[str]:
    """Rename every checkpoint newer than ``step`` (the ones that did not restore) to
    ``<step>.damaged``, out of orbax's sight, so a resumed run can save those steps again; returns
    the new paths. Kept rather than removed: they are evidence, and small."""
    moved = []
    for s in all_steps(run_dir):
        if s > step:
            dst = step_dir(run_dir, s) + ".damaged"
            shutil.rmtree(dst, ignore_errors=True)
            os.replace(step_dir(run_dir, s), dst)
            moved.append(dst)
    return moved
