"""Run artefacts: config.json, metrics.csv (streamed), summary.json, learning_curve.png, and the
whole-run checkpoints under ``checkpoints/`` (orbax-checkpoint).

Every file is written so that a process killed at any moment leaves it complete or absent: JSON
and PNG files go to a temporary name and are renamed into place; metrics.csv grows by whole
chunks of rows, each appended with one ``write`` call (and on resume it is cut back to the length
its checkpoint recorded); orbax writes a checkpoint into a temporary directory and renames it
when complete.
"""
from __future__ import annotations

import json
import math
import os
import time
from typing import Any, Dict, Mapping, Optional, Sequence

import jax
import numpy as np

from pgjax.runner.machine import PACKAGES, package_versions  # noqa: F401  (re-exported: runs record them)

CHECKPOINTS = "checkpoints"


def _finite_or_none(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite_or_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite_or_none(v) for v in x]
    return x


def write_json(path: str, obj) -> None:
    """Write ``obj`` as JSON atomically (temporary file + rename); non-finite floats become null."""
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(_finite_or_none(obj), f, indent=2, sort_keys=True, default=float, allow_nan=False)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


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
    """Append ``text`` with one ``write`` call, flushed to disk; returns the file's new size."""
    data = text.encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, data)
        os.fsync(fd)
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
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)


# --------------------------------------------------------------------------- checkpoints (orbax)

def _manager(run_dir: str, max_to_keep: int = 2):
    """An orbax manager of this process's own run directory. Under ``jax.distributed`` (a sweep
    over several processes) each process checkpoints a different directory, so orbax's
    cross-process barriers are turned off: the process is its own primary host."""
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


def save_state(run_dir: str, step: int, state: Any, meta: dict) -> None:
    """Save the run state pytree and its JSON metadata as checkpoint ``step`` (atomic; the two
    newest are kept). Zero-size leaves are not stored; ``restore_state`` recreates them."""
    import orbax.checkpoint as ocp   # deferred: see _manager
    mgr = _manager(run_dir)
    # host numpy copies: orbax refuses process-local jax.Arrays once jax.distributed is up (a sweep
    # over several processes), and a run's state is small
    mgr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(_nonempty(jax.device_get(state))),
                                           meta=ocp.args.JsonSave(_finite_or_none(meta))))
    mgr.wait_until_finished()
    mgr.close()


def latest_step(run_dir: str) -> Optional[int]:
    """The newest complete checkpoint step of ``run_dir``, or None."""
    if not os.path.isdir(os.path.join(run_dir, CHECKPOINTS)):
        return None
    mgr = _manager(run_dir)
    try:
        return mgr.latest_step()
    finally:
        mgr.close()


def restore_state(run_dir: str, like: Any, step: Optional[int] = None):
    """``(state, meta)`` of checkpoint ``step`` (default: the newest) into the structure of ``like``
    (a pytree of arrays or ``jax.ShapeDtypeStruct``, e.g. ``jax.eval_shape`` of the init); the
    leaves come back as host numpy arrays."""
    import orbax.checkpoint as ocp   # deferred: see _manager
    mgr = _manager(run_dir)
    try:
        step = mgr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {os.path.join(run_dir, CHECKPOINTS)}")
        target = {k: np.zeros(np.shape(x), x.dtype) for k, x in _nonempty(like).items()}   # restored as numpy
        out = mgr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target),
                                                        meta=ocp.args.JsonRestore()))
    finally:
        mgr.close()
    leaves, treedef = jax.tree.flatten(like)
    stored = out["state"]
    full = [np.asarray(stored[str(i)]) if str(i) in stored else np.zeros(np.shape(x), x.dtype)
            for i, x in enumerate(leaves)]
    return jax.tree.unflatten(treedef, full), out["meta"]


def file_barrier(directory: str, name: str, process: int, num_processes: int, poll_s: float = 1.0,
                 timeout_s: float = 7 * 24 * 3600.0) -> None:
    """Wait until all ``num_processes`` processes have reached barrier ``name``: each writes
    ``directory/name.<process>`` and polls for the others' files (the processes of a sweep share its
    output directory, so no collective — and no timeout shorter than the slowest share — is
    involved). ``TimeoutError`` after ``timeout_s``."""
    os.makedirs(directory, exist_ok=True)
    with open(os.path.join(directory, f"{name}.{process}"), "w") as f:
        f.write(str(os.getpid()))
    deadline = time.monotonic() + timeout_s
    while not all(os.path.exists(os.path.join(directory, f"{name}.{i}")) for i in range(num_processes)):
        if time.monotonic() > deadline:
            raise TimeoutError(f"barrier {name!r}: not all {num_processes} processes arrived in {timeout_s:.0f} s")
        time.sleep(poll_s)
