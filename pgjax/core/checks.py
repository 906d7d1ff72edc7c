"""Argument checks at the door of pgjax's public functions (pure maths: estimators, policies, natural, lqr).

Every checker takes the calling function's name ``fn`` and the argument's ``name``, returns the
argument as the function will use it, and raises a one-line error naming both:

* ``TypeError`` for the wrong kind of value (a string, a complex or an integer where floats are
  refused, a float action);
* ``ValueError`` for a wrong rank or shape, or a bad value (γ outside [0, 1], a non-binary flag,
  an indefinite R, an action out of range, a NaN gradient).

Integer and boolean arrays, Python numbers and (nested) lists are promoted to JAX's default float
dtype where the argument means a real number (``reward_to_go(jnp.arange(5), 0.9)`` is a float
sequence). Value checks run only on *concrete* values: under ``jax.jit``, ``vmap`` or ``grad`` an
argument is a tracer and only its shape and dtype are checked, once, at trace time; so the checks
cost nothing per call of a compiled function.
"""
from __future__ import annotations

import numbers
from typing import Any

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


def _check_rank(fn, name, x, rank, shape):
    if rank is not None:
        ranks = (rank,) if isinstance(rank, int) else tuple(rank)
        if jnp.ndim(x) not in ranks:
            want = " or ".join(str(r) for r in ranks)
            raise ValueError(f"{fn}: {name} must have rank {want}, got shape {jnp.shape(x)}")
    if shape is not None and tuple(jnp.shape(x)) != tuple(shape):
        raise ValueError(f"{fn}: {name} must have shape {tuple(shape)}, got {jnp.shape(x)}")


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
            v = _value(x)
            if v is not None and not np.all(np.isfinite(v)):
                raise ValueError(f"{fn}: {where} must be finite, got {int(np.sum(~np.isfinite(v)))} "
                                 "NaN/inf entries")
    return tree


# ----------------------------------------------------------------------------- values


def unit_interval(fn: str, name: str, x, rank=0):
    """A discount-like value γ or λ: rank ``rank`` (0, or (0, 1) for a per-step array), in [0, 1],
    not NaN (checked when concrete). Returns ``x`` (Python numbers stay Python numbers)."""
    if isinstance(x, bool):
        raise TypeError(f"{fn}: {name} must be a number in [0, 1], got a bool")
    if not isinstance(x, numbers.Real):
        x = floating(fn, name, x, rank=rank)
    v = _value(x)
    if v is not None and not (np.all(v >= 0.0) and np.all(v <= 1.0)):  # False on NaN
        raise ValueError(f"{fn}: {name} must be in [0, 1], got {_fmt(v)}")
    return x


def positive(fn: str, name: str, x, strict: bool = True, rank=0):
    """A finite value > 0 (``strict``) or ≥ 0, checked when concrete; returns ``x``."""
    if isinstance(x, bool):
        raise TypeError(f"{fn}: {name} must be a number, got a bool")
    if not isinstance(x, numbers.Real):
        x = floating(fn, name, x, rank=rank)
    v = _value(x)
    if v is not None:
        ok = (v > 0) if strict else (v >= 0)
        if not (np.all(ok) and np.all(np.isfinite(v))):
            raise ValueError(f"{fn}: {name} must be finite and {'>' if strict else '>='} 0, got {_fmt(v)}")
    return x


def finite(fn: str, name: str, x):
    """No NaN or ±inf in a concrete ``x``; returns ``x``."""
    v = _value(x)
    if v is not None and not np.all(np.isfinite(v)):
        raise ValueError(f"{fn}: {name} must be finite, got {_fmt(v)}")
    return x


def flags(fn: str, name: str, x, rank=1) -> jax.Array:
    """A 0/1 flag array (done, terminated, truncated) as floats; other values refused when concrete."""
    x = floating(fn, name, x, rank=rank)
    v = _value(x)
    if v is not None and not np.all((v == 0) | (v == 1)):
        bad = v[(v != 0) & (v != 1)]
        raise ValueError(f"{fn}: {name} must hold only 0 and 1 (episode-end flags), got {_fmt(bad)}")
    return x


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
    _check_rank(fn, name, x, 1, None)
    if x.shape[0] != size:
        raise ValueError(f"{fn}: {name} has {x.shape[0]} entries but there are {size} actions")
    v = _value(x)
    if v is not None and not v.any():
        raise ValueError(f"{fn}: {name} allows no action (all False)")
    return x


def index(fn: str, name: str, x, size: int, rank=0) -> jax.Array:
    """An integer index in [0, size) (an action), checked when concrete. A Python int comes back as
    itself (a static index is cheaper to apply than an array)."""
    arr = integer(fn, name, x, rank=rank)
    v = _value(arr)
    if v is not None and not np.all((v >= 0) & (v < size)):
        raise ValueError(f"{fn}: {name} must be in [0, {size}), got {_fmt(v)}")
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
        if obs.shape[0] != n_in:
            raise ValueError(f"{fn}: obs has {obs.shape[0]} entries but the network takes {n_in} inputs")
    return obs


# ----------------------------------------------------------------------------- matrices


def _sym_tol(v) -> float:
    eps = np.finfo(v.dtype).eps if np.issubdtype(v.dtype, np.floating) else np.finfo(np.float64).eps
    return 100.0 * eps * max(1.0, float(np.max(np.abs(v))) if v.size else 1.0)


def symmetric(fn: str, name: str, x, definite: str = "psd"):
    """A concrete square matrix must be symmetric and positive semidefinite (``definite="psd"``) or
    definite (``"pd"``); skipped for tracers. Returns ``x``."""
    v = _value(x)
    if v is None:
        return x
    tol = _sym_tol(v)
    v = v.astype(np.float64)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{fn}: {name} must be finite")
    if np.max(np.abs(v - v.T), initial=0.0) > tol:
        raise ValueError(f"{fn}: {name} must be symmetric, max |{name} - {name}ᵀ| = "
                         f"{np.max(np.abs(v - v.T)):.3g}")
    lam_min = float(np.linalg.eigvalsh(0.5 * (v + v.T))[0]) if v.size else 0.0
    if definite == "pd" and not lam_min > 0.0:
        raise ValueError(f"{fn}: {name} must be positive definite ({name} ≻ 0), "
                         f"its smallest eigenvalue is {lam_min:.6g}")
    if definite == "psd" and lam_min < -tol:
        raise ValueError(f"{fn}: {name} must be positive semidefinite ({name} ⪰ 0), "
                         f"its smallest eigenvalue is {lam_min:.6g}")
    return x
