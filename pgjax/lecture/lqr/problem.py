"""The LQR problem (Eq. 11.3.1) and the argument checks every LQR function runs at its door.

Sign convention, everywhere in pgjax: **u = K x** (as in the lecture), so the optimal gain is
K = −(R + BᵀVB)⁻¹BᵀVA. Costs are undiscounted, Σ_{t<T} x_tᵀQx_t + u_tᵀRu_t (+ x_Tᵀ Q_f x_T when a
terminal cost is given), with x_{t+1} = A x_t + B u_t (+ w_t).

The checks (``pgjax.core.checks``, in Python before any jit) promote array arguments to floats
(integer arrays and nested lists are accepted), check shapes against A ``[n, n]`` and B ``[n, m]``,
and, on concrete values, that everything is finite, Q, Q_f, W and Σ0 are symmetric ⪰ 0 and R is
symmetric ≻ 0. Errors are one line, ``"{function}: {argument} must …, got …"``.
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.core import checks as ck


class LQRProblem(NamedTuple):
    """A finite-horizon LQR problem (Eq. 11.3.1); ``horizon`` is static under jit.

    ``A [n, n]``, ``B [n, m]``, ``Q [n, n]`` (⪰ 0), ``R [m, m]`` (≻ 0), ``horizon`` T (python int),
    optional terminal cost ``Qf [n, n]`` (None ≡ 0, the lecture's problem) and process-noise
    covariance ``W [n, n]`` (None ≡ noiseless).
    """
    A: jax.Array
    B: jax.Array
    Q: jax.Array
    R: jax.Array
    horizon: int
    Qf: Optional[jax.Array] = None
    W: Optional[jax.Array] = None


# horizon is aux data, not a leaf, so jit keeps it a python int (scan lengths need it static).
jax.tree_util.register_pytree_node(
    LQRProblem,
    lambda p: ((p.A, p.B, p.Q, p.R, p.Qf, p.W), p.horizon),
    lambda horizon, c: LQRProblem(c[0], c[1], c[2], c[3], horizon, c[4], c[5]))


def sym(X):
    """½ (X + Xᵀ)."""
    return 0.5 * (X + X.T)


def zeros_if_none(X, n, dtype):
    """``X``, or the ``[n, n]`` zero matrix when ``X`` is None."""
    return jnp.zeros((n, n), dtype) if X is None else X


# ----------------------------------------------------------------------------- argument checks

def array(fn: str, name: str, x):
    """A finite float array (None passes through)."""
    return None if x is None else ck.finite(fn, name, ck.floating(fn, name, x))


def system(fn: str, A, B, Q=None, R=None, prefix: str = ""):
    """``A [n, n]``, ``B [n, m]`` (n from A, so a wrong B is reported as B), ``Q [n, n]`` symmetric ⪰ 0,
    ``R [m, m]`` symmetric ≻ 0 (Q, R may be None). Returns ``(A, B, Q, R, n, m)``, promoted."""
    A, B, Q, R = (array(fn, prefix + k, x) for k, x in (("A", A), ("B", B), ("Q", Q), ("R", R)))
    for k, x in (("A", A), ("B", B), ("Q", Q), ("R", R)):
        if x is not None:
            ck.rank(fn, prefix + k, x, 2)
    n = A.shape[0]
    ck.shape(fn, prefix + "A", A, (n, n), "square [n, n]")
    ck.shape(fn, prefix + "B", B, (n, None), f"[n, m] with n = A.shape[0] = {n}")
    m = B.shape[1]
    Q = square(fn, prefix + "Q", Q, n)
    if R is not None:
        ck.shape(fn, prefix + "R", R, (m, m), f"[{m}, {m}] (m = B.shape[1])")
        ck.symmetric(fn, prefix + "R", R, "pd")
    return A, B, Q, R, n, m


def square(fn: str, name: str, X, n: int, definite: str = "psd"):
    """An ``[n, n]`` symmetric ⪰ 0 (or ≻ 0) matrix such as Q, Q_f, W or Σ0 (None passes through)."""
    if X is None:
        return None
    X = array(fn, name, X)
    ck.shape(fn, name, X, (n, n))
    return ck.symmetric(fn, name, X, definite)


def gain(fn: str, name: str, K, n: int, m: int):
    """A gain ``[m, n]`` of u = K x."""
    K = array(fn, name, K)
    ck.shape(fn, name, K, (m, n), f"[m, n] = [{m}, {n}] (u = K x)")
    return K


def problem(fn: str, p) -> tuple[LQRProblem, int, int]:
    """An ``LQRProblem`` with its arrays checked as ``system``/``square`` do; returns ``(p, n, m)``."""
    if not isinstance(p, LQRProblem):
        raise TypeError(f"{fn}: problem must be an LQRProblem, got {type(p).__name__}")
    A, B, Q, R, n, m = system(fn, p.A, p.B, p.Q, p.R, prefix="problem.")
    horizon = ck.python_int(fn, "problem.horizon", p.horizon)
    return LQRProblem(A, B, Q, R, horizon, square(fn, "problem.Qf", p.Qf, n),
                      square(fn, "problem.W", p.W, n)), n, m


def sequence(fn: str, name: str, x, length: int, width: int, what: str):
    """A float ``[T, width]`` array (``what`` names it, e.g. ``"[T, m]"``)."""
    x = array(fn, name, x)
    ck.shape(fn, name, x, (length, width), f"{what} = [{length}, {width}]")
    return x


def vector(fn: str, name: str, x, n: int):
    """A float ``[n]`` state vector."""
    x = array(fn, name, x)
    ck.shape(fn, name, x, (n,), f"[n] = [{n}]")
    return x


def spectral_radius_np(A, B, K) -> float:
    """ρ(A + BK) of concrete arrays, in numpy float64."""
    A_cl = np.asarray(A, np.float64) + np.asarray(B, np.float64) @ np.asarray(K, np.float64)
    return float(np.max(np.abs(np.linalg.eigvals(A_cl))))


def policy_args(fn: str, A, B, Q, R, K, sigma0, K_name: str = "K"):
    """The arguments of an infinite-horizon policy function: ``system``, a gain ``K [m, n]`` and
    ``sigma0 [n, n]`` ⪰ 0; a concrete K must be stabilising (C(K) is infinite otherwise)."""
    A, B, Q, R, n, m = system(fn, A, B, Q, R)
    K = gain(fn, K_name, K, n, m)
    sigma0 = square(fn, "sigma0", sigma0, n)
    if ck.is_concrete(A, B):
        ck.value(fn, K_name, K, lambda k: spectral_radius_np(A, B, k) < 1.0,
                 "be stabilising (else the infinite-horizon cost C(K) is infinite)",
                 lambda k: f"the spectral radius of A + B K is {spectral_radius_np(A, B, k):.6g} >= 1")
    return A, B, Q, R, K, sigma0


__all__ = ["LQRProblem"]
