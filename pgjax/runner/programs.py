"""A run's traced programs kept on disk, so that a warm start skips tracing as well as compiling.

``compile_cached(fn, args, ...)`` is ``jax.jit(fn).lower(*args).compile()`` where the lowered program
is taken from, or written to, ``directory`` as a ``jax.export`` artefact (StableHLO plus the
output tree). On a hit nothing of ``fn`` is traced: the artefact is deserialised and compiled, and
XLA's persistent compilation cache then finds the compiled executable too. Tracing the MJX
step dominates a warm start otherwise (``benchmarks/compile_time.py`` measures it).

An artefact is found only under the same key: the program's label and ``recipe`` (the run's
resolved settings), the input tree and avals, the versions of jax, jaxlib, brax, mujoco,
mujoco-mjx, optax, chex, flax and playground (a DM Control row runs its code), and a digest of every
pgjax source file; an env registered from outside pgjax adds the digest of the file defining it (the
recipe's ``env_code``), and an env object's programs are not kept. Other code outside those — a
monkeypatch, a custom policy, a module the env's file imports — is not in the key; the CLI turns the cache on (its
``--cache`` directory), library callers pass ``directory`` themselves. One default device only:
with several devices, or on any error, it is plain ``jax.jit`` (a warning says why).
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
import pickle
import re
import warnings
from importlib import metadata
from typing import Any, Callable, Optional, Sequence

import jax
import jax.numpy as jnp
from jax import export as jax_export

SUFFIX = ".pgx"
_PACKAGES = ("jax", "jaxlib", "brax", "mujoco", "mujoco-mjx", "optax", "chex", "flax", "playground")


def default_cache_dir() -> str:
    """The persistent XLA compilation cache: $PGJAX_CACHE_DIR, else $XDG_CACHE_HOME/pgjax/xla, else
    ~/.cache/pgjax/xla (never the directory a command runs from)."""
    if os.environ.get("PGJAX_CACHE_DIR"):
        return os.environ["PGJAX_CACHE_DIR"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "pgjax", "xla")


def use_compilation_cache(path: Optional[str]) -> str:
    """Point JAX's persistent compilation cache at ``path`` (None: ``default_cache_dir()``; '': off),
    keeping programs that took ≥ 1 s to compile; returns the directory ('' when off). Every pgjax
    command and child process sets the cache through this one function."""
    path = default_cache_dir() if path is None else path
    if path:
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return path


def directory_for(compilation_cache: Optional[str]) -> Optional[str]:
    """Where the programs of a compilation cache directory live (``<it>/programs``); None: off (no
    compilation cache, or the environment variable ``PGJAX_PROGRAM_CACHE=0``)."""
    if not compilation_cache or os.environ.get("PGJAX_PROGRAM_CACHE", "1") == "0":
        return None
    return os.path.join(compilation_cache, "programs")


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """sha256 over the pgjax package's ``.py`` files (paths and contents), computed once per process."""
    root = os.path.dirname(os.path.abspath(__file__))
    h = hashlib.sha256()
    for dirpath, dirnames, files in os.walk(root):
        dirnames.sort()
        for name in sorted(f for f in files if f.endswith(".py")):
            path = os.path.join(dirpath, name)
            h.update(os.path.relpath(path, root).encode())
            with open(path, "rb") as f:
                h.update(hashlib.sha256(f.read()).digest())
    return h.hexdigest()


@functools.lru_cache(maxsize=1)
def _versions() -> tuple:
    def v(name):
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return None
    return tuple((p, v(p)) for p in _PACKAGES)


def _as_arrays(leaves):
    return [x if isinstance(x, jax.Array) else jnp.asarray(x) for x in leaves]


def program_key(label: str, recipe: Any, leaves: Sequence[jax.Array], in_tree) -> str:
    """The artefact's name: sha256 of everything the traced program depends on (module docstring)."""
    avals = [(tuple(x.shape), str(x.dtype)) for x in leaves]
    material = json.dumps({"label": label, "recipe": recipe, "avals": avals, "versions": _versions(),
                           "source": source_digest(), "backend": jax.default_backend()},
                          sort_keys=True, default=str)
    # The tree's text, not its pickle (a treedef read back from a pickle pickles to other bytes),
    # without object addresses: MJX keeps its model's static arrays in the tree as hash wrappers,
    # which the recipe and the versions determine.
    tree = re.sub(r" at 0x[0-9a-fA-F]+", "", str(in_tree))
    return hashlib.sha256((material + tree).encode()).hexdigest()


def _single_device(leaves) -> bool:
    if jax.device_count() != 1:
        return False
    return all(len(x.sharding.device_set) == 1 for x in leaves)


def compile_cached(fn: Callable, args: tuple, *, label: str, recipe: Any, directory: Optional[str],
                   donate_argnums: Sequence[int] = ()) -> Callable:
    """``jax.jit(fn, donate_argnums).lower(*args).compile()``, its lowered program read from or
    written to ``directory`` (None, no ``recipe``, a recipe whose ``env_code`` is None — an env object,
    which no key can hold — or several devices: not kept). Returns a callable of arguments shaped
    like ``args``; outputs as ``fn``'s."""
    def plain():
        return jax.jit(fn, donate_argnums=tuple(donate_argnums)).lower(*args).compile()
    if directory is None or recipe is None or (isinstance(recipe, dict) and "env_code" in recipe
                                                and recipe["env_code"] is None):
        return plain()
    leaves, in_tree = jax.tree.flatten(args)
    leaves = _as_arrays(leaves)
    if not _single_device(leaves):
        return plain()
    sizes = [len(jax.tree.leaves(a)) for a in args]
    starts = [sum(sizes[:i]) for i in range(len(sizes))]
    donate = tuple(j for i in donate_argnums for j in range(starts[i], starts[i] + sizes[i]))
    path = os.path.join(directory, program_key(label, recipe, leaves, in_tree) + SUFFIX)
    try:
        exported, out_tree = _load(path) if os.path.exists(path) else (None, None)
    except Exception as e:   # a truncated or foreign file: traced again and rewritten
        warnings.warn(f"pgjax: program cache entry {path} unreadable ({type(e).__name__}: {e}); tracing again")
        exported = None
    try:
        if exported is None:
            exported, out_tree = _export(fn, in_tree, leaves)
            _save(path, exported, out_tree)
        compiled = jax.jit(exported.call, donate_argnums=donate).lower(*leaves).compile()
    except Exception as e:
        warnings.warn(f"pgjax: program cache not used for {label} ({type(e).__name__}: {e})")
        return plain()

    def call(*a):
        return jax.tree.unflatten(out_tree, compiled(*_as_arrays(jax.tree.leaves(a))))
    return call


def _export(fn, in_tree, leaves):
    holder = {}

    def flat(*xs):
        out = fn(*jax.tree.unflatten(in_tree, xs))
        flat_out, holder["tree"] = jax.tree.flatten(out)
        return flat_out
    avals = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves]
    exported = jax_export.export(jax.jit(flat))(*avals)
    return exported, holder["tree"]


def _save(path, exported, out_tree):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = f"{path}.{os.getpid()}.tmp"
    with open(tmp, "wb") as f:
        pickle.dump({"exported": bytes(exported.serialize()), "out_tree": out_tree}, f)
    os.replace(tmp, path)


def _load(path):
    with open(path, "rb") as f:
        data = pickle.load(f)
    return jax_export.deserialize(bytearray(data["exported"])), data["out_tree"]


__all__ = ["compile_cached", "directory_for", "program_key", "source_digest", "SUFFIX"]
