"""Hyperparameter × seed sweeps as one vmapped program: grids of ``HParams`` leaves on a run axis.

A sweep point is a dict of ``HParams`` field -> number. ``grid`` expands axes to points,
``run_axis`` flattens points × seeds into one run axis (point-major: run r is point r // S,
seed r % S, with seed s's key ``seed_keys(seed, S)[s]`` — the key ``pgjax train --seeds S``
gives seed s), and ``run_sweep`` trains every run of the axis in one jitted, vmapped program,
chunk by chunk, evaluating after each chunk. Settings that change shapes (network sizes, batch
sizes) are not ``HParams`` leaves: they need separate ``TrainConfig``s, i.e. separate programs.
"""
from __future__ import annotations

import itertools
import time
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.train import HParams, TrainConfig, make_stages, seed_keys


def grid(**axes: Sequence[float]) -> List[Dict[str, float]]:
    """The cartesian product of ``axes`` (``HParams`` field -> values), last axis fastest."""
    unknown = sorted(set(axes) - set(HParams._fields))
    if unknown:
        raise ValueError(f"{unknown[0]!r} is not an HParams field; sweepable: {', '.join(HParams._fields)}")
    for k, vs in axes.items():
        if len(vs) == 0:
            raise ValueError(f"sweep axis {k!r} has no values")
    names = list(axes)
    return [dict(zip(names, vals)) for vals in itertools.product(*(axes[k] for k in names))]


def run_axis(base: HParams, points: Sequence[Mapping[str, float]], num_seeds: int,
             seed: int = 0) -> Tuple[jax.Array, HParams]:
    """``(keys [P·S, 2], hparams with leaves [P·S])`` for ``points`` × ``num_seeds`` seeds."""
    if not points:
        raise ValueError("a sweep needs at least one point")
    keys = jnp.tile(seed_keys(seed, num_seeds), (len(points), 1))
    cols = {f: np.repeat(np.asarray([p.get(f, getattr(base, f)) for p in points], np.float32), num_seeds)
            for f in HParams._fields}
    return keys, HParams(**{f: jnp.asarray(v) for f, v in cols.items()})


def run_sweep(config: TrainConfig, keys: jax.Array, hparams: HParams,
              on_chunk: Optional[Callable[[int, dict], None]] = None) -> dict:
    """Train every run of the axis (``keys [R]``, ``hparams`` leaves ``[R]``) vmapped, chunk by chunk.

    Returns numpy arrays: ``eval_return [C+1, R]`` (mean over eval envs, chunk 0 = before
    training; NaN where the run's params or loss are non-finite — a diverged run scores NaN,
    never a number), ``env_steps [C+1]`` (per run), ``finite [R]`` (params and every metric
    finite throughout), ``iter`` (per-iteration metrics ``[num_iterations, R]``), and
    ``compile_s``/``run_s``. ``on_chunk(c, row)`` is called after each chunk with the chunk's
    ``eval_return [R]`` and ``env_steps``.
    """
    init, train_chunk, evaluate_runner = make_stages(config)
    r = keys.shape[0]
    t0 = time.perf_counter()
    init_v = jax.jit(jax.vmap(init))
    chunk_v = jax.jit(jax.vmap(train_chunk)).lower(jax.eval_shape(init_v, keys, hparams), hparams).compile()
    eval_v = jax.jit(jax.vmap(lambda run: jnp.mean(evaluate_runner(run))))
    runner = jax.block_until_ready(init_v(keys, hparams))
    finite = _finite(runner.params)
    evals = [np.where(finite, np.asarray(eval_v(runner)), np.nan)]
    compile_s = time.perf_counter() - t0      # init + chunk compile + first eval (its compile too)
    wall, train_s, eval_s = [compile_s], [], []
    steps_per_chunk = config.num_envs * config.num_steps * config.eval_every
    iters = []
    for c in range(config.num_iterations // config.eval_every):
        t1 = time.perf_counter()
        runner, m = jax.block_until_ready(chunk_v(runner, hparams))
        t2 = time.perf_counter()
        finite &= _finite(runner.params) & _finite(m)
        evals.append(np.where(finite, np.asarray(eval_v(runner)), np.nan))
        t3 = time.perf_counter()
        train_s.append(t2 - t1)
        eval_s.append(t3 - t2)
        wall.append(wall[-1] + t3 - t1)
        iters.append(jax.tree.map(np.asarray, m))
        if on_chunk is not None:
            on_chunk(c + 1, {"eval_return": evals[-1], "env_steps": (c + 1) * steps_per_chunk})
    it = jax.tree.map(lambda *xs: np.concatenate([np.swapaxes(x, 0, 1) for x in xs]), *iters) if iters else {}
    return {"eval_return": np.stack(evals), "env_steps": np.arange(len(evals)) * steps_per_chunk,
            "wall_s": np.asarray(wall), "train_s": np.asarray(train_s), "eval_s": np.asarray(eval_s),
            "finite": finite, "iter": it, "compile_s": compile_s, "run_s": wall[-1] - compile_s, "runs": r}


def _finite(tree) -> np.ndarray:
    """``[R]`` bool: every leaf of run r is finite (leaves carry the run axis first)."""
    leaves = [x for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    ok = [np.asarray(jnp.all(jnp.isfinite(x.reshape(x.shape[0], -1)), axis=1)) for x in leaves]
    return np.logical_and.reduce(ok) if ok else np.ones((), bool)


__all__ = ["grid", "run_axis", "run_sweep"]
