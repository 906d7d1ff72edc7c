"""Riccati (Eqs. 11.3.7–11.3.12): the finite-horizon gains by setting autodiff gradients to zero, the
closed-form recursion they must reproduce, and its infinite-horizon fixed point.

Convention u = K x. Without a terminal cost (Q_f = 0, the lecture's problem) V_{T−1} = Q and
K_{T−1} = 0. Float64 inputs give the documented accuracies (call inside ``jax.enable_x64(True)``).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from pgjax.core import checks as ck
from pgjax.lecture.lqr import problem as pb
from pgjax.lecture.lqr.problem import sym as _sym
from pgjax.lecture.lqr.problem import zeros_if_none as _zeros_if_none


def _args(fn, A, B, Q, R, horizon, Qf):
    A, B, Q, R, n, _ = pb.system(fn, A, B, Q, R)
    return A, B, Q, R, ck.python_int(fn, "horizon", horizon), pb.square(fn, "Qf", Qf, n)


def riccati_via_grad(A, B, Q, R, horizon: int, Qf=None):
    """Finite-horizon LQR gains by zeroing autodiff gradients of the one-step cost-to-go (Eqs. 11.3.7–11.3.12).

    Convention u = K x. Backwards from V_T = Q_f (0 by default, the lecture's problem), each step
    takes c(x, u) = xᵀQx + uᵀRu + (Ax + Bu)ᵀV_{t+1}(Ax + Bu). Its u-gradient is affine,
    ∇_u c = H_uu u + H_ux x, with H_uu = ∂(∇_u c)/∂u and H_ux = ∂(∇_u c)/∂x obtained by
    ``jax.jacfwd`` of ``jax.grad``; setting it to zero gives K_t = −H_uu⁻¹H_ux, and
    V_t = ½ ∇²_x c(x, K_t x) by ``jax.hessian``. No Riccati formula is written here; ``riccati``
    is the closed form it must reproduce. A reverse ``lax.scan``.

    ``A [n, n]``, ``B [n, m]``, ``Q [n, n]``, ``R [m, m]``, optional ``Qf [n, n]``; returns
    ``K [T, m, n]`` and ``V [T, n, n]`` with x_tᵀV_t x_t the optimal cost-to-go from time t
    (lecture indexing: V_{T−1} = Q and K_{T−1} = 0 without terminal cost). Needs float64 for 1e-10.
    """
    return _riccati_via_grad(*_args("riccati_via_grad", A, B, Q, R, horizon, Qf))


@functools.partial(jax.jit, static_argnames=("horizon",))
def _riccati_via_grad(A, B, Q, R, horizon, Qf):
    n, m = B.shape
    x0, u0 = jnp.zeros(n, A.dtype), jnp.zeros(m, A.dtype)

    def step(V_next, _):
        def cost_to_go(x, u):
            x_next = A @ x + B @ u
            return x @ Q @ x + u @ R @ u + x_next @ V_next @ x_next

        grad_u = jax.grad(cost_to_go, argnums=1)
        # c is quadratic, so these derivatives are constant; evaluating at 0 is exact.
        H_uu = jax.jacfwd(grad_u, argnums=1)(x0, u0)
        H_ux = jax.jacfwd(grad_u, argnums=0)(x0, u0)
        K = -jnp.linalg.solve(H_uu, H_ux)
        V = 0.5 * jax.hessian(lambda x: cost_to_go(x, K @ x))(x0)
        V = _sym(V)
        return V, (K, V)

    _, (K, V) = jax.lax.scan(step, _zeros_if_none(Qf, n, A.dtype), None, length=horizon,
                             reverse=True)
    return K, V


def riccati_step(A, B, Q, R, V_next):
    """One backward Riccati step (Eq. 11.3.12): ``(K_t, V_t)`` from V_{t+1} (u = K x)."""
    K = -jnp.linalg.solve(R + B.T @ V_next @ B, B.T @ V_next @ A)
    A_cl = A + B @ K
    return K, _sym(Q + K.T @ R @ K + A_cl.T @ V_next @ A_cl)


def riccati(A, B, Q, R, horizon: int, Qf=None):
    """Finite-horizon LQR gains from the closed-form Riccati recursion (Eq. 11.3.12).

    Convention u = K x: K_t = −(R + BᵀV_{t+1}B)⁻¹BᵀV_{t+1}A and
    V_t = Q + K_tᵀRK_t + (A + BK_t)ᵀV_{t+1}(A + BK_t), from V_T = Q_f (0 by default).
    Same arguments and outputs as ``riccati_via_grad``: ``K [T, m, n]``, ``V [T, n, n]``.
    """
    return _riccati(*_args("riccati", A, B, Q, R, horizon, Qf))


@functools.partial(jax.jit, static_argnames=("horizon",))
def _riccati(A, B, Q, R, horizon, Qf):
    n = A.shape[0]

    def step(V_next, _):
        K, V = riccati_step(A, B, Q, R, V_next)
        return V, (K, V)

    _, (K, V) = jax.lax.scan(step, _zeros_if_none(Qf, n, A.dtype), None, length=horizon,
                             reverse=True)
    return K, V


@jax.jit
def _riccati_fixed_point(A, B, Q, R, tol, max_iter):
    def body(state):
        P, _, i = state
        _, P_new = riccati_step(A, B, Q, R, P)
        return P_new, jnp.max(jnp.abs(P_new - P)) / jnp.maximum(1.0, jnp.max(jnp.abs(P_new))), i + 1

    def cond(state):
        _, delta, i = state
        return (delta > tol) & (i < max_iter)  # a NaN delta stops the loop too (not converged)

    P, delta, iters = jax.lax.while_loop(cond, body, (Q, jnp.asarray(jnp.inf, A.dtype), 0))
    K, _ = riccati_step(A, B, Q, R, P)
    return K, P, delta, iters


def infinite_horizon(A, B, Q, R, tol: float = 1e-12, max_iter: int = 10000):
    """Infinite-horizon LQR: the Riccati recursion (Eq. 11.3.12) iterated to its fixed point.

    Convention u = K x: returns ``(K [m, n], P [n, n])`` with P = Q + KᵀRK + (A+BK)ᵀP(A+BK),
    K = −(R + BᵀPB)⁻¹BᵀPA (the discrete algebraic Riccati equation). A ``lax.while_loop`` from
    P = Q stops when max|ΔP| ≤ tol·max(1, max|P|). If it has not converged after ``max_iter``
    iterations (e.g. (A, B) not stabilisable): with concrete inputs it raises ValueError; traced
    (under jit) it returns K and P filled with +inf. Requires float64 for the default ``tol``.
    """
    fn = "infinite_horizon"
    A, B, Q, R, _, _ = pb.system(fn, A, B, Q, R)
    ck.positive(fn, "tol", tol, strict=False)
    max_iter = ck.python_int(fn, "max_iter", max_iter)
    if jnp.finfo(A.dtype).eps > 1e-10 and tol < 1e-6:
        raise ValueError(f"{fn}: A, B, Q and R must be float64 for tol={tol}, got {A.dtype}; "
                         "call it inside `with jax.enable_x64(True):`")

    K, P, delta, iters = _riccati_fixed_point(A, B, Q, R, tol, max_iter)
    converged = delta <= tol
    if ck.is_concrete(converged):
        if not bool(converged):
            raise ValueError(f"{fn}: (A, B) must be stabilisable, got a Riccati iteration that did not "
                             f"converge in {int(iters)} iterations (last relative change "
                             f"{float(delta):.3g} > tol={tol})")
        return K, P
    return (jnp.where(converged, K, jnp.inf), jnp.where(converged, P, jnp.inf))
