"""Argument checks at the door of pgjax's public functions: the one idiom of core/ and lecture/.

Every checker takes the calling function's name ``fn`` and the argument's ``name``, returns the
argument as the function will use it, and raises a one-line error worded ``"{fn}: {name} must …,
got …"``, in Python, before anything is traced or compiled:

* ``TypeError`` for the wrong kind of value (a string, a complex or an integer where floats are
  refused, a float action, a non-callable where a function is expected);
* ``ValueError`` for a wrong rank or shape (tested by ``chex.assert_rank`` / ``assert_shape`` /
  ``assert_equal_shape`` / ``assert_trees_all_equal_structs``, reworded by ``_chex``), or a bad
  value (γ outside [0, 1], a non-binary flag, an indefinite R, an action out of range, a NaN).

Every value check goes through ``value``: it inspects a *concrete* argument and is skipped for a
tracer (under ``jax.jit``, ``vmap`` or ``grad`` only shapes and dtypes are checked, once, at trace
time), so the checks cost nothing per call of a compiled function. Integer and boolean arrays,
Python numbers and (nested) lists are promoted to JAX's default float dtype where the argument means
a real number (``reward_to_go(jnp.arange(5), 0.9)`` is a float sequence).
"""
from __future__ import annotations

import numbers
from collections.abc import Callable
from typing import Any

import chex
import jax
import jax.numpy as jnp
import numpy as np

# ----------------------------------------------------------------------------- concreteness


def is_concrete(*xs: Any) -> bool:
    """True when no leaf of ``xs`` is a tracer (the values can be inspected)."""
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(xs))


def _value(x):
    """``x`` as a numpy array when concrete, else None (a tracer: skip the value check)."""
    if not is_concrete(x):
        return None
    v = np.asarray(x)
    return None if v.dtype == object else v


def _fmt(v) -> str:
    v = np.asarray(v)
    return repr(v.item()) if v.size == 1 else np.array2string(v.ravel(), threshold=6, precision=4)


def value(fn: str, name: str, x, ok: Callable[[np.ndarray], Any], must: str,
          got: Callable[[np.ndarray], str] | None = None):
    """The one value check: unless ``ok(v)`` holds for the concrete value ``v`` of ``x``, raise
    ``ValueError("{fn}: {name} must {must}, got {got(v)}")``; a tracer is not inspected. Returns ``x``."""
    v = _value(x)
    if v is not None and not bool(ok(v)):
        raise ValueError(f"{fn}: {name} must {must}, got {_fmt(v) if got is None else got(v)}")
    return x


def _chex(fn: str, name: str, must: str, got: str, assertion: Callable, *args, **kwargs) -> None:
    """Run a chex shape assertion; on failure raise ``ValueError("{fn}: {name} must {must}, got {got}")``."""
    try:
        assertion(*args, **kwargs)
    except AssertionError:
        raise ValueError(f"{fn}: {name} must {must}, got {got}") from None


def _dims(shape) -> str:
    return "[" + ", ".join("..." if d is Ellipsis else str(d) for d in shape) + "]"


def rank(fn: str, name: str, x, expected) -> None:
    """``x`` has rank ``expected`` (an int or a set of ints), by ``chex.assert_rank``."""
    ranks = {expected} if isinstance(expected, int) else set(expected)
    want = " or ".join(str(r) for r in sorted(ranks))
    _chex(fn, name, f"have rank {want}", f"shape {jnp.shape(x)}", chex.assert_rank, x, ranks)


def shape(fn: str, name: str, x, expected, what: str = "") -> None:
    """``x`` has shape ``expected`` (``...`` and None as in ``chex.assert_shape``); ``what``, when given,
    describes it in the message instead (e.g. ``"[m, n] = [1, 2] (u = K x)"``)."""
    _chex(fn, name, f"be {what or _dims(expected)}", f"shape {jnp.shape(x)}", chex.assert_shape, x,
          tuple(expected))


def same_shape(fn: str, **arrays) -> None:
    """The named arrays share one shape (``chex.assert_equal_shape``); the message names the second
    one that differs from the first."""
    (first, ref), *rest = arrays.items()
    for name, x in rest:
        _chex(fn, name, f"have the shape of {first} {jnp.shape(ref)}", f"shape {jnp.shape(x)}",
              chex.assert_equal_shape, [ref, x])


def same_structure(fn: str, name: str, tree, ref, ref_name: str = "params") -> None:
    """``tree`` is laid out exactly like ``ref``: the same pytree structure
    (``chex.assert_trees_all_equal_structs``) and the same leaf shapes."""
    _chex(fn, name, f"have the same pytree structure as {ref_name}",
          f"{jax.tree.structure(tree)} but {ref_name}: {jax.tree.structure(ref)}",
          chex.assert_trees_all_equal_structs, tree, ref)
    tshapes = [jnp.shape(x) for x in jax.tree.leaves(tree)]
    rshapes = [jnp.shape(x) for x in jax.tree.leaves(ref)]
    if tshapes != rshapes:
        raise ValueError(f"{fn}: {name} leaves must have the shapes of {ref_name}'s leaves, "
                         f"got {tshapes} but {ref_name}: {rshapes}")


def min_size(fn: str, name: str, x, axis: int, minimum: int, what: str) -> None:
    """``x.shape[axis] >= minimum`` (``chex.assert_axis_dimension_gteq``); ``what`` describes the
    requirement in the message (e.g. ``"hold at least 2 sequences [N >= 2, T]"``)."""
    _chex(fn, name, what, f"shape {jnp.shape(x)}", chex.assert_axis_dimension_gteq, x, axis, minimum)


def layout(fn: str, name: str, x, keys, what: str, exact: bool = False) -> dict:
    """``x`` is a dict holding ``keys`` (at least, or with ``exact`` only those): a params layout such
    as ``{'K': [m, n], 'log_std': [m]}``, described by ``what``. Returns ``x``."""
    if not isinstance(x, dict) or any(k not in x for k in keys) or (exact and len(x) != len(keys)):
        raise ValueError(f"{fn}: {name} must be {what}, got {type(x).__name__}"
                         + (f" with keys {sorted(x)}" if isinstance(x, dict) else ""))
    return x


def batch_size(fn: str, **batched) -> int:
    """The common leading (batch) dimension N ≥ 1 of every leaf of the named pytrees."""
    sizes = {}
    for name, tree in batched.items():
        leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
        if not leaves:
            raise ValueError(f"{fn}: {name} must carry a leading batch axis [N, ...], got an empty pytree")
        for path, x in leaves:
            where = name + jax.tree_util.keystr(path)
            if jnp.ndim(x) < 1:
                raise ValueError(f"{fn}: {where} must carry a leading batch axis [N, ...], "
                                 f"got shape {jnp.shape(x)}")
            sizes[where] = jnp.shape(x)[0]
    if len(set(sizes.values())) != 1:
        raise ValueError(f"{fn}: {', '.join(batched)} must share the leading batch size N, got {sizes}")
    n = next(iter(sizes.values()))
    if n == 0:
        raise ValueError(f"{fn}: {', '.join(batched)} must hold at least one sample, got N = 0")
    return n


def function(fn: str, name: str, f, signature: str = "") -> Callable:
    """``f`` is callable (TypeError otherwise); ``signature`` describes the expected one."""
    if not callable(f):
        raise TypeError(f"{fn}: {name} must be a function{' ' + signature if signature else ''}, "
                        f"got {type(f).__name__}")
    return f


def one_of(fn: str, name: str, x, options) -> Any:
    """``x`` is one of ``options`` (a static choice such as a convention name)."""
    if x not in tuple(options):
        raise ValueError(f"{fn}: {name} must be one of {', '.join(repr(o) for o in options)}, got {x!r}")
    return x


# ----------------------------------------------------------------------------- arrays: kind and rank


def _asarray(fn, name, x):
    if isinstance(x, jax.Array):  # incl. tracers: already an array (jnp.asarray would cost ~40 µs)
        return x
    if isinstance(x, (str, bytes)) or x is None:
        raise TypeError(f"{fn}: {name} must be an array or number, got {type(x).__name__}")
    try:
        return jnp.asarray(x)
    except (TypeError, ValueError) as e:
        raise TypeError(f"{fn}: {name} must be an array or number, got {type(x).__name__} "
                        f"({str(e).splitlines()[0]})") from None


def _check_rank(fn, name, x, expected_rank, expected_shape):
    if expected_rank is not None:
        rank(fn, name, x, expected_rank)
    if expected_shape is not None:
        shape(fn, name, x, expected_shape)


def floating(fn: str, name: str, x, rank=None, shape=None) -> jax.Array:
    """``x`` as a floating-point array; integer/bool inputs and lists are promoted, complex refused."""
    x = _asarray(fn, name, x)
    dt = x.dtype
    if jnp.issubdtype(dt, jnp.complexfloating) or not (
            jnp.issubdtype(dt, jnp.floating) or jnp.issubdtype(dt, jnp.integer) or dt == jnp.bool_):
        raise TypeError(f"{fn}: {name} must hold real numbers, got dtype {dt}")
    if not jnp.issubdtype(dt, jnp.floating):
        x = x.astype(jax.dtypes.canonicalize_dtype(jnp.float64))
    _check_rank(fn, name, x, rank, shape)
    return x


def integer(fn: str, name: str, x, rank=None, shape=None) -> jax.Array:
    """``x`` as an integer array (actions, indices); floats and bools are refused (TypeError)."""
    if isinstance(x, bool):
        raise TypeError(f"{fn}: {name} must be an integer, got a bool")
    x = _asarray(fn, name, x)
    if not jnp.issubdtype(x.dtype, jnp.integer):
        raise TypeError(f"{fn}: {name} must be an integer array, got dtype {x.dtype}")
    _check_rank(fn, name, x, rank, shape)
    return x


def float_tree(fn: str, name: str, tree, finite: bool = False):
    """Every leaf of the pytree ``tree`` is a floating-point array (TypeError naming the leaf);
    with ``finite``, concrete leaves must hold no NaN or ±inf (ValueError)."""
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    if not leaves:
        raise ValueError(f"{fn}: {name} is an empty pytree")
    for path, x in leaves:
        where = name + jax.tree_util.keystr(path)
        dt = jnp.result_type(x)
        if not jnp.issubdtype(dt, jnp.floating):
            raise TypeError(f"{fn}: {where} must be a floating-point array, got dtype {dt}"
                            + (" (cast it, e.g. with .astype(jnp.float32))"
                               if jnp.issubdtype(dt, jnp.integer) else ""))
        if finite:
            value(fn, where, x, lambda v: np.all(np.isfinite(v)), "be finite",
                  lambda v: f"{int(np.sum(~np.isfinite(v)))} NaN/inf entries")
    return tree


# ----------------------------------------------------------------------------- values


def unit_interval(fn: str, name: str, x, rank=0):
    """A discount-like value γ or λ: rank ``rank`` (0, or (0, 1) for a per-step array), in [0, 1],
    not NaN (checked when concrete). Returns ``x`` (Python numbers stay Python numbers)."""
    if isinstance(x, bool):
        raise TypeError(f"{fn}: {name} must be a number in [0, 1], got a bool")
    if not isinstance(x, numbers.Real):
        x = floating(fn, name, x, rank=rank)
    return value(fn, name, x, lambda v: np.all(v >= 0.0) & np.all(v <= 1.0), "be in [0, 1]")  # NaN fails


def positive(fn: str, name: str, x, strict: bool = True, rank=0):
    """A finite value > 0 (``strict``) or ≥ 0, checked when concrete; returns ``x``."""
    if isinstance(x, bool):
        raise TypeError(f"{fn}: {name} must be a number, got a bool")
    if not isinstance(x, numbers.Real):
        x = floating(fn, name, x, rank=rank)
    return value(fn, name, x, lambda v: np.all(np.isfinite(v)) & np.all((v > 0) if strict else (v >= 0)),
                 f"be finite and {'>' if strict else '>='} 0")


def finite(fn: str, name: str, x):
    """No NaN or ±inf in a concrete ``x``; returns ``x``."""
    return value(fn, name, x, lambda v: np.all(np.isfinite(v)), "be finite")


def flags(fn: str, name: str, x, rank=1) -> jax.Array:
    """A 0/1 flag array (done, terminated, truncated) as floats; other values refused when concrete."""
    x = floating(fn, name, x, rank=rank)
    return value(fn, name, x, lambda v: np.all((v == 0) | (v == 1)), "hold only 0 and 1 (episode-end flags)",
                 lambda v: _fmt(v[(v != 0) & (v != 1)]))


def mask(fn: str, name: str, x, size: int) -> jax.Array:
    """A boolean ``[size]`` mask (True = allowed); 0/1 numbers are accepted; an all-False concrete
    mask is refused (no action would be allowed)."""
    x = _asarray(fn, name, x)
    if x.dtype != jnp.bool_:
        if not (jnp.issubdtype(x.dtype, jnp.integer) or jnp.issubdtype(x.dtype, jnp.floating)):
            raise TypeError(f"{fn}: {name} must be a boolean array, got dtype {x.dtype}")
        v = _value(x)
        if v is not None and not np.all((v == 0) | (v == 1)):
            raise TypeError(f"{fn}: {name} must be a boolean array (or 0/1), got values {_fmt(v)}")
        x = x != 0
    rank(fn, name, x, 1)
    if x.shape[0] != size:
        raise ValueError(f"{fn}: {name} must have one entry per action ({size}), got {x.shape[0]}")
    return value(fn, name, x, np.any, "allow some action", lambda v: "all False")


def index(fn: str, name: str, x, size: int, rank=0) -> jax.Array:
    """An integer index in [0, size) (an action), checked when concrete. A Python int comes back as
    itself (a static index is cheaper to apply than an array)."""
    arr = integer(fn, name, x, rank=rank)
    value(fn, name, arr, lambda v: np.all((v >= 0) & (v < size)), f"be in [0, {size})")
    return x if isinstance(x, (int, np.integer)) else arr


def python_int(fn: str, name: str, x, minimum: int = 1) -> int:
    """A Python (or numpy) int ≥ ``minimum`` (a static size: horizons, iteration counts)."""
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or x < minimum:
        raise ValueError(f"{fn}: {name} must be a Python int >= {minimum}, got {x!r}")
    return int(x)


def prng_key(fn: str, name: str, key) -> jax.Array:
    """A JAX PRNG key: a typed key array (``jax.random.key``) or a raw uint32 ``[2]`` (``PRNGKey``)."""
    dt = getattr(key, "dtype", None)
    if dt is not None and jax.dtypes.issubdtype(dt, jax.dtypes.prng_key):
        if jnp.ndim(key) != 0:
            raise ValueError(f"{fn}: {name} must be a single PRNG key, got a key array of shape {key.shape}")
        return key
    if dt != jnp.uint32 or jnp.shape(key) != (2,):
        raise TypeError(f"{fn}: {name} must be a PRNG key (jax.random.key or PRNGKey), got "
                        f"{type(key).__name__} of shape {jnp.shape(key)} and dtype {dt}")
    return key


def same_length(fn: str, **seqs) -> int:
    """Rank-1 arrays (None skipped) of one common length T; returns T."""
    shapes = {k: jnp.shape(v) for k, v in seqs.items() if v is not None}
    for k, s in shapes.items():
        if len(s) != 1:
            raise ValueError(f"{fn}: {k} must be a [T] sequence (rank 1), got shape {s}; batch with jax.vmap")
    if len(set(shapes.values())) > 1:
        raise ValueError(f"{fn}: sequence arguments must share one length [T], got "
                         + ", ".join(f"{k} {s}" for k, s in shapes.items()))
    return next(iter(shapes.values()))[0] if shapes else 0


def mlp_input(fn: str, params, obs, params_name: str = "params") -> jax.Array:
    """A flat float observation ``[obs_size]`` for an MLP ``[{"w": [n_in, n_out], "b": ...}, ...]``
    (``pgjax.core.networks``) whose leaves must be floats; the width is compared with n_in when
    ``params`` has that layout."""
    obs = floating(fn, "obs", obs, rank=1)
    float_tree(fn, params_name, params)
    if isinstance(params, (list, tuple)) and params and all(
            isinstance(layer, dict) and jnp.ndim(layer.get("w")) == 2 for layer in params):
        n_in = jnp.shape(params[0]["w"])[0]
        shape(fn, "obs", obs, (n_in,), f"[{n_in}] (the network's inputs)")
    return obs


# ----------------------------------------------------------------------------- matrices


def _sym_tol(v) -> float:
    eps = np.finfo(v.dtype).eps if np.issubdtype(v.dtype, np.floating) else np.finfo(np.float64).eps
    return 100.0 * eps * max(1.0, float(np.max(np.abs(v))) if v.size else 1.0)


def symmetric(fn: str, name: str, x, definite: str = "psd"):
    """A concrete square matrix must be finite, symmetric and positive semidefinite
    (``definite="psd"``) or definite (``"pd"``); skipped for tracers. Returns ``x``."""
    value(fn, name, x, lambda v: np.all(np.isfinite(v)), "be finite")
    asym = lambda v: np.max(np.abs(v - v.T), initial=0.0)
    value(fn, name, x, lambda v: asym(v) <= _sym_tol(v), "be symmetric",
          lambda v: f"max |{name} - {name}ᵀ| = {asym(v):.3g}")
    lam_min = lambda v: float(np.linalg.eigvalsh(0.5 * (v + v.T).astype(np.float64))[0]) if v.size else 0.0
    if definite == "pd":
        return value(fn, name, x, lambda v: lam_min(v) > 0.0, f"be positive definite ({name} ≻ 0)",
                     lambda v: f"smallest eigenvalue {lam_min(v):.6g}")
    return value(fn, name, x, lambda v: lam_min(v) >= -_sym_tol(v), f"be positive semidefinite ({name} ⪰ 0)",
                 lambda v: f"smallest eigenvalue {lam_min(v):.6g}")
