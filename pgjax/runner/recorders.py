"""What a run writes and shows, as recorders of ``pgjax.runner.driver.drive``: the chunk loop
writes nothing itself.

A run directory (``pgjax train``, each program directory of ``pgjax sweep``) gets
``run_dir_recorders``: ``metrics.csv`` rows (appended whole chunks at a time), whole-run
checkpoints (orbax), ``summary.json``, the progress bar (tqdm), TensorBoard events (optional),
the learning curve and the closing one-line notices. ``History`` keeps everything in memory
instead (``pgjax.runner.sweep.run_sweep``). The order in the list is the order of the hooks:
a chunk's rows are appended before its checkpoint records the file's length.
"""
from __future__ import annotations

import os
from typing import Callable, List, Optional

import numpy as np
from tqdm import tqdm

from pgjax.runner import io
from pgjax.runner.driver import Recorder, RunError, RunState


class MetricsCSV(Recorder):
    """``metrics.csv``: a header, then one row per run per iteration, a chunk per ``write``. On resume
    the file is cut back to the length the checkpoint recorded; a run killed before its first
    checkpoint starts the file again."""

    def __init__(self, path: str):
        self.path, self.columns = path, None

    def begin(self, state):
        if state.resumed:
            io.truncate(self.path, state.csv_bytes)
        elif os.path.exists(self.path):
            os.remove(self.path)

    def chunk(self, state):
        ch = state.chunk
        if self.columns is None:
            self.columns = list(state.labels) + ["iteration", "env_steps"] + sorted(ch.iter) + ["eval_return"]
            if state.start == 0:
                state.csv_bytes = io.append_text(self.path, ",".join(self.columns) + "\n")
        state.csv_bytes = io.append_text(self.path, io.metrics_rows(
            ch.iter, ch.eval_return, state.labels, ch.first_iteration, state.steps_per_iter, self.columns))


class Checkpoints(Recorder):
    """The whole run state and ``state.meta()`` as a checkpoint every ``every`` chunks and after the
    last one (0: the last only); never after the chunk that stopped the run, so the newest
    checkpoint is always finite."""

    def __init__(self, out: str, every: int):
        self.out, self.every = out, every

    def chunk(self, state):
        c = state.chunks_done
        if state.stopped or not (c == state.num_chunks or (self.every and c % self.every == 0)):
            return
        io.save_state(self.out, c, {"groups": state.chunk.groups}, state.meta())


def resume(out: str, driver, state: RunState, say: Callable[[str], None]) -> bool:
    """Restore the newest checkpoint of ``out`` that restores into ``driver`` and ``state``; a newer
    damaged one is named and set aside (``io.set_aside_after``). False, said in one line, when there
    is none (the run starts again); ``RunError`` when none restores: never a silent restart."""
    if io.latest_step(out) is None:
        say(f"pgjax: {out} has no checkpoint yet: training starts again from the beginning")
        return False
    try:
        restored, meta = io.restore_state(out, {"groups": driver.like()}, say=say)
    except io.DamagedCheckpoint as e:
        raise RunError(f"--resume {out}: {e}; nothing was changed") from None
    io.set_aside_after(out, int(meta["chunks_done"]))
    driver.restore(restored["groups"])
    state.restore(meta)
    say(f"resuming {out} after chunk {state.start} of {state.num_chunks}")
    return True


class Summary(Recorder):
    """``summary.json``: rewritten after every chunk (``"status": "running"``) and at the end."""

    def __init__(self, path: str):
        self.path = path

    def chunk(self, state):
        if not state.stopped:
            io.write_json(self.path, state.summary())

    def end(self, state):
        io.write_json(self.path, state.summary())


class Progress(Recorder):
    """A tqdm bar of env steps over all runs, with the newest mean evaluation and steps/s."""

    def __init__(self, desc: str, disable: bool = False):
        self.desc, self.disable, self.bar = desc, disable, None

    def start(self, state):
        n = len(state.ids) * state.steps_per_chunk
        self.bar = tqdm(total=state.num_chunks * n, initial=state.start * n, unit="step", unit_scale=True,
                        disable=self.disable, dynamic_ncols=True, desc=self.desc)

    def chunk(self, state):
        if state.stopped:
            return
        n = len(state.ids) * state.steps_per_chunk
        self.bar.update(n)
        self.bar.set_postfix(eval=f"{float(np.mean(state.chunk.eval_return)):.1f}",
                             sps=f"{(state.chunks_done - state.start) * n / max(state.elapsed_s(), 1e-9):,.0f}")

    def close(self, state):
        if self.bar is not None:
            self.bar.close()


class TensorBoard(Recorder):
    """Per-chunk scalars (each training metric at the chunk's last iteration, mean over runs; the
    mean evaluation) as TensorBoard events under ``directory``."""

    def __init__(self, directory: str):
        try:
            from tensorboardX import SummaryWriter   # optional: only runs that ask for events need it
        except ImportError:
            raise RunError("--tensorboard needs tensorboardX: pip install 'pgjax[tensorboard]'") from None
        self.directory, self.make, self.writer = directory, SummaryWriter, None

    def start(self, state):
        self.writer = self.make(self.directory)

    def chunk(self, state):
        step = state.chunks_done * state.steps_per_chunk
        for name, v in state.chunk.iter.items():
            self.writer.add_scalar(f"train/{name}", float(np.mean(np.asarray(v)[:, -1])), step)
        self.writer.add_scalar("eval/return", float(np.mean(state.chunk.eval_return)), step)
        self.writer.flush()

    def close(self, state):
        if self.writer is not None:
            self.writer.close()


def title(state: RunState) -> str:
    """The learning curve's title: env · method · seeds, and the main settings."""
    r, n = state.cfg.recipe or {}, len(state.ids)
    s = r.get("settings", {})
    keys = [k for k in ("lr", "gamma", "lam", "clip_eps", "max_kl", "num_envs", "num_steps") if k in s]
    hp = ", ".join(f"{k}={s[k]:g}" if isinstance(s[k], float) else f"{k}={s[k]}" for k in keys)
    return f"{r.get('env', '?')} · {r.get('method', '?')} · {n} seed{'s' * (n > 1)}\n{hp}"


class LearningCurve(Recorder):
    """``learning_curve.png`` at the end (evaluation return vs env steps, the step-0 point, where the
    run diverged)."""

    def __init__(self, path: str):
        self.path = path

    def end(self, state):
        if state.evals:
            io.plot_learning_curve(self.path, np.stack(state.evals, 1), state.steps_per_chunk, title(state),
                                   initial=state.initial,
                                   diverged_at=len(state.evals) - 1 if state.stopped else None)


class Notices(Recorder):
    """One line at the end of a diverged or interrupted run: what was kept and how to continue."""

    def __init__(self, out: str, say: Callable[[str], None]):
        self.out, self.say = out, say

    def end(self, state):
        if state.status == "diverged":
            kept = io.latest_step(self.out)
            self.say(f"pgjax: {state.message}; " + (
                f"the last finite checkpoint (chunk {kept}) is kept in {self.out}/{io.CHECKPOINTS}"
                if kept else "no finite checkpoint was written before it"))
        elif state.status == "interrupted":
            self.say(f"pgjax: {state.message}; continue with: pgjax train --resume {self.out}")


class OnChunk(Recorder):
    """``fn(chunks_done)`` after each chunk's artefacts are written (not after a chunk that stopped
    the run): progress hooks and the fault-injection tests."""

    def __init__(self, fn: Callable[[int], None]):
        self.fn = fn

    def chunk(self, state):
        if not state.stopped:
            self.fn(state.chunks_done)


class History(Recorder):
    """Everything in memory, nothing on disk: per chunk the mean evaluation ``[R]`` (NaN for a
    diverged run), the timings and the per-iteration metrics; ``progress(c, row)`` after each
    chunk with ``row = {"eval_return": [R], "env_steps": per run}``. ``result(state)`` is
    ``pgjax.runner.sweep.run_sweep``'s return value."""

    def __init__(self, progress: Optional[Callable[[int, dict], None]] = None):
        self.progress, self.evals, self.iters, self.train_s, self.eval_s = progress, [], [], [], []

    def chunk(self, state):
        ch = state.chunk
        self.evals.append(np.mean(ch.eval_return, -1))   # in the evaluation's own dtype (float32)
        self.iters.append(ch.iter)
        self.train_s.append(ch.train_s)
        self.eval_s.append(ch.eval_s)
        if self.progress is not None:
            self.progress(ch.index, {"eval_return": self.evals[-1],
                                     "env_steps": ch.index * state.steps_per_chunk})

    def result(self, state) -> dict:
        evals = [state.initial] + self.evals
        wall = np.cumsum([state.compile_s] + [a + b for a, b in zip(self.train_s, self.eval_s)])
        it = {k: np.concatenate([np.swapaxes(m[k], 0, 1) for m in self.iters]) for k in self.iters[0]} \
            if self.iters else {}
        return {"eval_return": np.stack(evals), "env_steps": np.arange(len(evals)) * state.steps_per_chunk,
                "wall_s": wall, "train_s": np.asarray(self.train_s), "eval_s": np.asarray(self.eval_s),
                "finite": ~state.diverged, "iter": it, "compile_s": state.compile_s,
                "run_s": float(wall[-1] - state.compile_s), "runs": len(state.ids)}


def run_dir_recorders(out: str, checkpoint_every: int, say: Callable[[str], None], desc: str,
                      quiet: bool = False, tensorboard: bool = False) -> List[Recorder]:
    """The recorders of a run directory, in hook order (raises ``RunError`` before anything runs)."""
    tb = [TensorBoard(os.path.join(out, "tensorboard"))] if tensorboard else []
    # the learning curve before the summary's end: a run whose figure could not be written is not
    # recorded as finished, so --resume can draw it again
    return [MetricsCSV(os.path.join(out, "metrics.csv")), *tb, Checkpoints(out, checkpoint_every),
            LearningCurve(os.path.join(out, "learning_curve.png")), Summary(os.path.join(out, "summary.json")),
            Progress(desc, disable=quiet), Notices(out, say)]


__all__ = ["Recorder", "MetricsCSV", "Checkpoints", "Summary", "Progress", "TensorBoard",
           "LearningCurve", "Notices", "OnChunk", "History", "resume", "run_dir_recorders", "title"]
