"""Run artefacts: config.json, metrics.csv, summary.json, learning_curve.png, checkpoint.npz."""
from __future__ import annotations

import csv
import json
import os
import platform
from importlib import metadata

import numpy as np

PACKAGES = ("pgjax", "jax", "jaxlib", "brax", "mujoco", "mujoco-mjx", "optax", "chex", "numpy",
            "flax", "orbax-checkpoint", "scipy", "matplotlib")
"""The libraries whose versions a run records (``config.json``) and ``pgjax --version`` prints."""


def package_versions() -> dict:
    """``{"python": ..., name: version or None}`` for pgjax and the libraries in ``PACKAGES``."""
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def write_json(path: str, obj) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2, sort_keys=True, default=float)
    os.replace(tmp, path)  # atomic: an interrupt never leaves a half-written file


def write_metrics_csv(path: str, iter_metrics: dict, eval_returns: np.ndarray, steps_per_iter: int,
                      eval_every: int) -> list:
    """One row per iteration per seed. ``iter_metrics`` leaves are ``[S, I]``; ``eval_returns``
    ``[S, C, E]`` (C chunks of ``eval_every`` iterations); eval_return is filled at chunk ends."""
    names = sorted(iter_metrics)
    num_seeds, num_iters = np.asarray(iter_metrics[names[0]]).shape
    columns = ["seed", "iteration", "env_steps"] + names + ["eval_return"]
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for s in range(num_seeds):
            for i in range(num_iters):
                ev = ""
                if (i + 1) % eval_every == 0 and (i + 1) // eval_every - 1 < eval_returns.shape[1]:
                    ev = repr(float(np.mean(eval_returns[s, (i + 1) // eval_every - 1])))
                row = [s, i + 1, (i + 1) * steps_per_iter]
                row += [repr(float(np.asarray(iter_metrics[n])[s, i])) for n in names]
                w.writerow(row + [ev])
    os.replace(tmp, path)
    return columns


def plot_learning_curve(path: str, eval_returns: np.ndarray, steps_per_chunk: int, title: str) -> None:
    """Mean ± std over seeds of the evaluation return vs env steps (per seed)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    per_seed = eval_returns.mean(axis=-1)          # [S, C]
    mean, std = per_seed.mean(0), per_seed.std(0)
    x = steps_per_chunk * np.arange(1, per_seed.shape[1] + 1)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(x, mean, label=f"mean over {per_seed.shape[0]} seeds")
    ax.fill_between(x, mean - std, mean + std, alpha=0.3, label="± 1 std")
    ax.set_xlabel("env steps (per seed)")
    ax.set_ylabel("evaluation return (deterministic policy)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def save_checkpoint(path: str, tree) -> None:
    """Save a pytree's leaves (e.g. params of all seeds) to ``.npz``, atomically."""
    import jax
    leaves, _ = jax.tree.flatten(tree)
    tmp = path + ".tmp.npz"
    np.savez(tmp, *[np.asarray(x) for x in leaves])
    os.replace(tmp, path)


def load_checkpoint(path: str, like):
    """Restore a pytree saved by ``save_checkpoint`` into the structure of ``like``."""
    import jax
    data = np.load(path)
    _, treedef = jax.tree.flatten(like)
    return jax.tree.unflatten(treedef, [data[f"arr_{i}"] for i in range(len(data.files))])
