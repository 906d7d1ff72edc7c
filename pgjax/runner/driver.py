"""The one driver of a run's chunk program: compile it once, step it chunk by chunk, hand each
chunk to recorders.

``Driver(cfg, keys, hparams, seed_batch)`` compiles the three stages of
``pgjax.agents.train.make_stages`` (init, ``eval_every`` training iterations, evaluation) for R
runs vmapped in groups of ``seed_batch`` (the last group may be smaller), each group's run axis
split over this process's devices when they divide it. ``Driver.chunks`` is the iterator: it runs
chunk after chunk and yields each as a host-side ``Chunk``, after the divergence policy has looked
at it (``stop_run``: the run stops at the first non-finite quantity; ``mask_runs``: a diverged run
of a sweep scores NaN from then on and the others go on).

``drive(driver, state, recorders, policy)`` is the loop every entry point shares (``pgjax train``
and ``--resume``, ``pgjax sweep``, ``pgjax.runner.sweep.run_sweep`` behind the locomotion benchmark
and the tuning script): it writes nothing itself; ``RunState`` holds what the chunks so far
produced and each ``Recorder`` (files, progress bar, TensorBoard, an in-memory history) reads it
after every chunk, in the spirit of Brax's ``progress_fn``.
"""
from __future__ import annotations

import time
from typing import Any, Callable, Dict, Iterator, List, NamedTuple, Optional, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from pgjax.agents.train import TrainConfig, make_stages
from pgjax.runner import programs

EXIT_FINISHED, EXIT_DIVERGED = 0, 3


class RunError(Exception):
    """A run that cannot start (bad output directory, nothing to resume, a recorder that cannot
    work here): one line, exit 2."""


# --- divergence: what is checked, and the two policies --------------------------------------------

def _nonfinite(tree) -> Optional[str]:
    """Path of the first leaf with a non-finite float, or None."""
    for path, x in jax.tree_util.tree_leaves_with_path(tree):
        x = np.asarray(x)
        if np.issubdtype(x.dtype, np.floating) and not np.all(np.isfinite(x)):
            return jax.tree_util.keystr(path)
    return None


def divergence(params, opt_state, iter_metrics: dict, first_iteration: int, ids: Sequence[int]):
    """``(one line naming the first non-finite quantity of a chunk, its iteration)``, or None when
    everything is finite.

    Checked: the loss of every iteration (an update rule that skips a non-finite update on
    purpose, reporting ``nonfinite_grad = 1``, is exempt for that iteration), then the params and
    the optimiser state at the chunk's end."""
    loss = np.asarray(iter_metrics["loss"], float)                 # [S, I]
    skipped = np.asarray(iter_metrics.get("nonfinite_grad", np.zeros_like(loss)), float) > 0
    bad = ~np.isfinite(loss) & ~skipped
    if bad.any():
        s, i = np.argwhere(bad)[np.argmin(np.argwhere(bad)[:, 1])]
        it = first_iteration + int(i)
        return f"loss is {loss[s, i]} at iteration {it} (seed {ids[s]})", it
    it = first_iteration + loss.shape[1] - 1
    for name, tree in (("params", params), ("optimiser state", opt_state)):
        where = _nonfinite(tree)
        if where:
            return f"{name} non-finite ({where}) after iteration {it}", it
    return None


def finite_runs(tree) -> np.ndarray:
    """``[R]`` bool: every floating leaf of ``tree`` is finite in run r (leaves carry the run axis
    first; scalar leaves are not per run and are skipped); ``True`` (0-d) when there are none."""
    ok = np.ones((), bool)
    for x in jax.tree.leaves(tree):
        x = np.asarray(x)
        if np.issubdtype(x.dtype, np.floating) and x.ndim:
            ok = ok & np.all(np.isfinite(x.reshape(x.shape[0], -1)), axis=1)
    return ok


def diverged_runs(params, opt_state, iter_metrics: dict) -> np.ndarray:
    """``[R]`` bool: run r's loss (at an iteration not skipped on purpose), params or optimiser
    state is non-finite in this chunk (leaves carry the run axis first)."""
    loss = np.asarray(iter_metrics["loss"], float)                 # [R, I]
    skipped = np.asarray(iter_metrics.get("nonfinite_grad", np.zeros_like(loss)), float) > 0
    return np.any(~np.isfinite(loss) & ~skipped, axis=1) | ~finite_runs((params, opt_state))


class Verdict(NamedTuple):
    """What a divergence policy makes of a chunk: the evaluations to report, the runs diverged so
    far, and a reason to stop the whole run (``(message, iteration)``) or None."""
    eval_return: np.ndarray
    diverged: np.ndarray
    stop: Optional[tuple]


Policy = Callable[..., Verdict]
"""``policy(params, opt_state, iter_metrics, eval_return, first_iteration, diverged, ids) -> Verdict``."""


def stop_run(params, opt_state, iter_metrics, eval_return, first_iteration, diverged, ids) -> Verdict:
    """A run's policy: stop at the first non-finite loss, params or optimiser state (the chunk's
    rows are still recorded; its checkpoint is not written)."""
    return Verdict(eval_return, diverged, divergence(params, opt_state, iter_metrics, first_iteration, ids))


def mask_runs(params, opt_state, iter_metrics, eval_return, first_iteration, diverged, ids) -> Verdict:
    """A sweep's policy: a diverged run scores NaN from this chunk on, never a number; the others go on."""
    diverged = diverged | diverged_runs(params, opt_state, iter_metrics)
    return Verdict(np.where(diverged[:, None], np.nan, eval_return), diverged, None)


# --- the compiled program and the chunk iterator ------------------------------------------------

def local_sharding(num_runs: int):
    """A ``NamedSharding`` splitting a leading run axis over this process's devices, or None
    (one device, or ``num_runs`` not divisible by their number)."""
    devices = jax.local_devices()
    if len(devices) < 2 or num_runs % len(devices):
        return None
    return NamedSharding(Mesh(np.asarray(devices), ("runs",)), PartitionSpec("runs"))


def spans_of(num_runs: int, batch: Optional[int]) -> List[tuple]:
    """``[(first, end), ...]``: the runs cut into groups of ``batch`` (None: one group), the last
    possibly smaller — the layout of a run's state in memory and in its checkpoints."""
    k = batch or num_runs
    return [(a, min(a + k, num_runs)) for a in range(0, num_runs, k)]


def _place(tree, sharding):
    return jax.device_put(tree, sharding)   # sharding None: the default device


def _cat(trees):
    """Host copies of per-group trees (leading axis: the group's runs), concatenated over the groups."""
    return jax.tree.map(lambda *xs: np.concatenate(xs), *jax.device_get(list(trees)))


class Chunk(NamedTuple):
    """One chunk, on the host: ``index`` = chunks done after it; ``first_iteration`` (1-based) of its
    ``eval_every`` iterations; ``iter`` per-iteration metrics ``[R, I]``; ``eval_return [R, E]`` as
    the policy reports it; ``diverged [R]`` the runs masked so far; ``stop`` the policy's reason to
    stop, else None; ``groups`` the run state after it (device arrays, per group); seconds of
    training (``train_s``) and of evaluation and transfer (``eval_s``)."""
    index: int
    first_iteration: int
    iter: Dict[str, np.ndarray]
    eval_return: np.ndarray
    diverged: np.ndarray
    stop: Optional[tuple]
    groups: List[Any]
    train_s: float
    eval_s: float


class Driver:
    """A run's compiled chunk program over R runs: ``keys [R]``; ``hparams`` with leaves ``[R]`` (a
    sweep) or None (every run at ``cfg.hparams``); ``seed_batch`` runs vmapped per group.

    Each program is compiled once per group size through ``pgjax.runner.programs.compile_cached``
    (its traced form kept beside XLA's persistent cache when that is on). The chunk and the
    evaluation are compiled before a checkpoint is restored: after orbax's restore, XLA's
    persistent cache missed both on a first resume (measured)."""

    def __init__(self, cfg: TrainConfig, keys, hparams=None, seed_batch: Optional[int] = None):
        self.cfg, self.num_runs = cfg, int(keys.shape[0])
        self.spans = spans_of(self.num_runs, seed_batch)
        self.shardings = [local_sharding(b - a) for a, b in self.spans]
        batched = hparams is not None
        self.hps = [_place(jax.tree.map(lambda x: x[a:b], hparams), sh) if batched else cfg.hparams
                    for (a, b), sh in zip(self.spans, self.shardings)]
        init, train_chunk, evaluate_runner = make_stages(cfg)
        where = programs.directory_for(jax.config.jax_compilation_cache_dir)
        aot = lambda fn, args, label, donate=(): programs.compile_cached(
            fn, args, label=label, recipe=cfg.recipe, directory=where, donate_argnums=donate)
        hp_axis = 0 if batched else None
        v_init = jax.vmap(init, in_axes=(0, hp_axis))
        inits = {}
        for (a, b), sh, h in self._groups():
            if b - a not in inits:
                inits[b - a] = aot(v_init, (_place(keys[a:b], sh), h), "init")
        self.groups = [_place(inits[b - a](_place(keys[a:b], sh), h), sh) for (a, b), sh, h in self._groups()]
        self.compiled = {}   # group size -> (chunk, eval) executables
        for g, ((a, b), _, h) in zip(self.groups, self._groups()):
            if b - a not in self.compiled:
                self.compiled[b - a] = (aot(jax.vmap(train_chunk, in_axes=(0, hp_axis)), (g, h), "train_chunk",
                                            donate=(0,)),
                                        aot(jax.vmap(evaluate_runner), (g,), "evaluate"))
        jax.block_until_ready(self.groups)

    def _groups(self):
        return zip(self.spans, self.shardings, self.hps)

    def like(self):
        """The shapes of the run state (per group), to restore a checkpoint into."""
        return jax.eval_shape(lambda: self.groups)

    def restore(self, groups) -> None:
        """Continue from ``groups`` (host arrays of a checkpoint, laid out as ``like()``)."""
        self.groups = [_place(g, sh) for g, sh in zip(groups, self.shardings)]
        jax.block_until_ready(self.groups)

    def evaluate(self) -> np.ndarray:
        """``[R, eval_envs]`` returns of the current state's deterministic policies."""
        return np.concatenate([np.asarray(self.compiled[b - a][1](g)) for g, (a, b) in zip(self.groups, self.spans)])

    def params(self):
        """The current params of every run, on the host (leading axis: R)."""
        return _cat(g.params for g in self.groups)

    def chunks(self, start: int, policy: Policy, diverged: np.ndarray, ids: Sequence[int]) -> Iterator[Chunk]:
        """Chunks ``start + 1 … num_chunks``, each run on every group, evaluated, judged by ``policy``."""
        cfg = self.cfg
        for c in range(start, cfg.num_iterations // cfg.eval_every):
            t0 = time.perf_counter()
            outs = [self.compiled[b - a][0](g, h) for g, ((a, b), _, h) in zip(self.groups, self._groups())]
            self.groups = [_place(o[0], sh) for o, sh in zip(outs, self.shardings)]   # keep every leaf split
            jax.block_until_ready(self.groups)
            t1 = time.perf_counter()
            evals = [self.compiled[b - a][1](g) for g, (a, b) in zip(self.groups, self.spans)]
            m = _cat({"iter": it, "eval_return": ev} for (_, it), ev in zip(outs, evals))
            params, opt_state = _cat((g.params, g.opt_state) for g in self.groups)
            first = c * cfg.eval_every + 1
            v = policy(params, opt_state, m["iter"], m["eval_return"], first, diverged, ids)
            diverged = v.diverged
            yield Chunk(c + 1, first, m["iter"], v.eval_return, v.diverged, v.stop, self.groups,
                        t1 - t0, time.perf_counter() - t1)


# --- what the chunks so far produced, and the loop ---------------------------------------------

class RunState:
    """What a run has produced so far, read by every recorder: the runs (``ids``, ``labels`` — the
    leading ``metrics.csv`` columns), the per-chunk evaluations ``evals`` (``[R, E]`` each), the
    step-0 evaluation ``initial [R]``, the runs ``diverged``, the status, the timings, and the
    newest ``chunk``. ``meta()`` is what a checkpoint stores of it; ``restore(meta)`` takes it back."""

    def __init__(self, cfg: TrainConfig, ids: Sequence[int], labels: Dict[str, list], masked: bool = False):
        self.cfg, self.ids, self.labels, self.masked = cfg, list(ids), labels, masked
        self.num_chunks = cfg.num_iterations // cfg.eval_every
        self.steps_per_iter = cfg.num_envs * cfg.num_steps
        self.steps_per_chunk = self.steps_per_iter * cfg.eval_every
        self.start, self.resumed, self.evals, self.initial = 0, False, [], None
        self.diverged = np.zeros(len(self.ids), bool)
        self.status, self.message, self.code, self.diverged_at = "running", None, EXIT_FINISHED, None
        self.csv_bytes, self.compile_s, self.initial_eval_s = 0, 0.0, 0.0
        self._compile_before, self._run_before, self._t_run, self._t_end = 0.0, 0.0, None, None
        self.chunk: Optional[Chunk] = None

    @property
    def chunks_done(self) -> int:
        return len(self.evals)

    @property
    def stopped(self) -> bool:
        """The newest chunk made the divergence policy stop the run."""
        return self.status == "diverged"

    def run_s(self) -> float:
        if self._t_run is None:
            return self._run_before
        return self._run_before + (self._t_end or time.perf_counter()) - self._t_run

    def elapsed_s(self) -> float:
        """Seconds of training in this process (a resumed run's earlier part not included)."""
        return time.perf_counter() - self._t_run

    def restore(self, meta: dict) -> None:
        self.resumed, self.start = True, int(meta["chunks_done"])
        self.evals = [np.asarray(e, float) for e in meta["evals"]]
        self.diverged = np.asarray(meta.get("diverged", self.diverged), bool)
        self.initial, self.csv_bytes = np.asarray(meta["initial"], float), int(meta["csv_bytes"])
        self._run_before, self._compile_before = float(meta["run_s"]), float(meta["compile_s"])

    def meta(self) -> dict:
        return {"chunks_done": self.chunks_done, "csv_bytes": self.csv_bytes, "seed_ids": self.ids,
                "diverged": self.diverged.tolist(), "evals": [e.tolist() for e in self.evals],
                "initial": self.initial.tolist(), "run_s": self.run_s(), "compile_s": self.compile_s}

    def compiled(self, t0: float, t_initial: float) -> None:
        """Compilation (and the step-0 evaluation) ran from ``t0``; the evaluation from ``t_initial``."""
        now = time.perf_counter()
        self.initial_eval_s, self.compile_s = now - t_initial, now - t0 + self._compile_before

    def add(self, chunk: Chunk) -> None:
        self.chunk, self.diverged = chunk, chunk.diverged
        self.evals.append(np.asarray(chunk.eval_return, float))
        if chunk.stop:
            self.status, self.code = "diverged", EXIT_DIVERGED
            self.message, self.diverged_at = f"diverged: {chunk.stop[0]}", chunk.stop[1]

    def summary(self) -> dict:
        """What ``summary.json`` holds."""
        run_s, n = self.run_s(), len(self.ids)
        per_seed = np.stack(self.evals, 1).mean(-1) if self.evals else np.zeros((n, 0))   # [S, C]
        done = per_seed.shape[1]
        final = per_seed[:, -1] if done else np.full(n, np.nan)
        curve = per_seed.mean(0) if done else np.array([np.nan])
        finite_curve = curve[np.isfinite(curve)]
        return {"status": self.status, "message": self.message, "seeds": self.ids, "chunks_done": done,
                "num_chunks": self.num_chunks, "eval_return_per_seed": final.tolist(),
                "eval_return_mean": float(final.mean()), "eval_return_std": float(final.std()),
                "best_eval_return_mean": float(finite_curve.max()) if finite_curve.size else None,
                "initial_eval_return_mean": float(np.mean(self.initial)),
                "wall_s": self.compile_s + run_s, "compile_s": self.compile_s, "run_s": run_s,
                "initial_eval_s": self.initial_eval_s,   # the step-0 evaluation, a part of compile_s
                "env_steps": int(done * self.steps_per_chunk),
                "env_steps_all_seeds": int(done * self.steps_per_chunk * n),
                "env_steps_per_s": done * self.steps_per_chunk * n / max(run_s, 1e-9),
                "diverged_at_iteration": self.diverged_at, "interrupted": self.status == "interrupted",
                **({"diverged_runs": np.flatnonzero(self.diverged).tolist()} if self.masked else {})}


class Recorder:
    """Reads a ``RunState``; every hook is optional. ``begin``: the state is built or restored (before
    the step-0 evaluation); ``start``: training starts; ``chunk``: after each chunk (also the one
    that made the run stop: ``state.stopped``); ``close``: the loop ended, however (an exception
    too); ``end``: the run ended with a status (finished, diverged or interrupted)."""

    def begin(self, state: RunState) -> None: ...
    def start(self, state: RunState) -> None: ...
    def chunk(self, state: RunState) -> None: ...
    def close(self, state: RunState) -> None: ...
    def end(self, state: RunState) -> None: ...


def drive(driver: Driver, state: RunState, recorders: Sequence[Recorder], policy: Policy,
          between: Callable[[], None] = lambda: None) -> None:
    """Train from ``state.start`` to the end (or until ``policy`` stops the run), calling every
    recorder's ``chunk`` after each chunk, then ``between()`` (a pending signal raises there).
    Sets ``state.status`` to ``finished`` when every chunk ran; exceptions propagate after each
    recorder's ``close``."""
    for r in recorders:
        r.start(state)
    state._t_run = time.perf_counter()
    try:
        for chunk in driver.chunks(state.start, policy, state.diverged, state.ids):
            state.add(chunk)
            for r in recorders:
                r.chunk(state)
            if state.stopped:
                break
            between()
        else:
            state.status = "finished"
    finally:
        state._t_end = time.perf_counter()
        for r in recorders:
            r.close(state)


__all__ = ["RunError", "Driver", "Chunk", "RunState", "Recorder", "Verdict", "drive", "stop_run", "mask_runs",
           "divergence", "diverged_runs", "finite_runs", "local_sharding", "spans_of",
           "EXIT_FINISHED", "EXIT_DIVERGED"]
