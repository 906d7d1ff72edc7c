"""Exact evaluation of a linear policy u = K x on infinite-horizon LQR, and its exact gradient.

C(K) = E_{x0~N(0,Σ0)} Σ_t x_tᵀ(Q + KᵀRK)x_t (Fazel, Ge, Kakade and Mesbahi, "Global Convergence of
Policy Gradient Methods for the Linear Quadratic Regulator", ICML 2018; written for u = −Kx there,
translated here). C(K) is finite only when ρ(A + BK) < 1: with concrete arrays and an unstable K
the public functions raise ``ValueError`` naming the spectral radius; traced (under ``jax.jit``,
``grad`` or ``vmap``) they cannot raise and return ``+inf`` instead (a scalar cost of inf, arrays
filled with inf), never NaN. ``is_stabilising`` is the jit-safe test they use.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from pgjax.core import checks as ck
from pgjax.lecture.lqr import problem as pb
from pgjax.lecture.lqr.problem import sym as _sym


@jax.jit
def _lyapunov(A, S):
    n = A.shape[0]
    # Row-major vec: vec(A X Aᵀ) = (A ⊗ A) vec(X).
    x = jnp.linalg.solve(jnp.eye(n * n, dtype=A.dtype) - jnp.kron(A, A), S.reshape(-1))
    return x.reshape(n, n)


def solve_discrete_lyapunov(A: jax.Array, S: jax.Array) -> jax.Array:
    """X solving X = S + A X Aᵀ exactly, by a Kronecker linear solve (n² × n²; for small n).

    Same convention as ``scipy.linalg.solve_discrete_lyapunov(A, S)``. ``A, S [n, n]``.
    """
    fn = "solve_discrete_lyapunov"
    A, S = pb.array(fn, "A", A), pb.array(fn, "S", S)
    ck.rank(fn, "A", A, 2)
    ck.shape(fn, "A", A, (A.shape[0],) * 2, "square [n, n]")
    ck.same_shape(fn, A=A, S=S)
    return _lyapunov(A, S)


def _stable_certificate(Y):
    ok = jnp.all(jnp.isfinite(Y))
    Y = jnp.where(ok, _sym(Y), -jnp.eye(Y.shape[0], dtype=Y.dtype))
    return ok & (jnp.linalg.eigvalsh(Y)[0] >= 0.5)


@jax.jit
def _is_stabilising(A, B, K):
    A_cl = A + B @ K
    return _stable_certificate(_lyapunov(A_cl, jnp.eye(A.shape[0], dtype=A.dtype)))


def _system_and_gain(fn, A, B, K):
    A, B, _, _, n, m = pb.system(fn, A, B)
    return A, B, pb.gain(fn, "K", K, n, m)


def is_stabilising(A, B, K) -> jax.Array:
    """Whether ρ(A + BK) < 1 (u = K x), as a jit-safe boolean scalar.

    Lyapunov test: Y = I + A_K Y A_Kᵀ has a solution Y ⪰ I iff A_K is stable; for an unstable
    A_K the solution is indefinite (or the solve is singular), so min eig(Y) ≥ ½ separates the two
    with a wide margin. ``A [n, n]``, ``B [n, m]``, ``K [m, n]``.
    """
    return _is_stabilising(*_system_and_gain("is_stabilising", A, B, K))


def spectral_radius(A, B, K) -> float:
    """ρ(A + BK) for concrete arrays (numpy; not traceable). Convention u = K x."""
    return pb.spectral_radius_np(*_system_and_gain("spectral_radius", A, B, K))


class PolicyEvaluation(NamedTuple):
    """Exact evaluation of u = K x: P_K, Σ_K, E_K, C(K) and whether K is stabilising."""
    P: jax.Array        # [n, n], P = Q + KᵀRK + (A+BK)ᵀP(A+BK)
    Sigma: jax.Array    # [n, n], Σ_K = Σ_t E[x_t x_tᵀ] = Σ0 + (A+BK)Σ_K(A+BK)ᵀ
    E: jax.Array        # [m, n], E_K = (R + BᵀP_K B)K + BᵀP_K A
    cost: jax.Array     # scalar, C(K) = tr(P_K Σ0)
    stable: jax.Array   # bool scalar


@jax.jit
def evaluate(A, B, Q, R, K, sigma0) -> PolicyEvaluation:
    """``evaluate_policy`` without the argument checks (for callers that ran them)."""
    n = A.shape[0]
    stable = _is_stabilising(A, B, jax.lax.stop_gradient(K))
    # On an unstable K, solve with a harmless stand-in (A = 0, K = 0) so that no NaN or inf
    # reaches any value or gradient path; the outputs are then masked to +inf.
    A_safe, K_safe = jnp.where(stable, A, 0.0), jnp.where(stable, K, 0.0)
    A_cl = A_safe + B @ K_safe
    # One LU of I − A_K ⊗ A_K serves both Lyapunov equations: Σ_K with it, P_K with its
    # transpose I − A_Kᵀ ⊗ A_Kᵀ.
    lu = jax.scipy.linalg.lu_factor(jnp.eye(n * n, dtype=A.dtype) - jnp.kron(A_cl, A_cl))
    Sigma = _sym(jax.scipy.linalg.lu_solve(lu, sigma0.reshape(-1)).reshape(n, n))
    S = Q + K_safe.T @ R @ K_safe
    P = _sym(jax.scipy.linalg.lu_solve(lu, S.reshape(-1), trans=1).reshape(n, n))
    E = (R + B.T @ P @ B) @ K_safe + B.T @ P @ A_safe
    masked = lambda x: jnp.where(stable, x, jnp.inf)
    return PolicyEvaluation(masked(P), masked(Sigma), masked(E), masked(jnp.trace(P @ sigma0)),
                            stable)


def evaluate_policy(A, B, Q, R, K, sigma0) -> PolicyEvaluation:
    """Exact policy evaluation of u = K x for x0 ~ (0, Σ0) (Fazel et al. 2018, §2).

    Convention u = K x. ``A [n, n]``, ``B [n, m]``, ``Q [n, n]``, ``R [m, m]``, ``K [m, n]``,
    ``sigma0 [n, n]`` = E[x0 x0ᵀ] ≻ 0. Unstable K: ValueError (concrete inputs) or every field +inf
    and ``stable = False`` (traced inputs).
    """
    return evaluate(*pb.policy_args("evaluate_policy", A, B, Q, R, K, sigma0))


def policy_cost(A, B, Q, R, K, sigma0) -> jax.Array:
    """C(K) = E_{x0} Σ_{t≥0} x_tᵀ(Q + KᵀRK)x_t = tr(P_K Σ0) (Fazel et al. 2018, §2).

    Convention u = K x; x_{t+1} = (A + BK)x_t. P_K from an exact discrete-Lyapunov solve.
    Shapes as in ``evaluate_policy``; returns a scalar. Differentiable (``jax.grad`` equals
    ``policy_gradient``). Unstable K: ValueError (concrete) or +inf (traced).
    """
    return evaluate(*pb.policy_args("policy_cost", A, B, Q, R, K, sigma0)).cost


def policy_gradient_from(ev: PolicyEvaluation, B, R, K):
    """∇C(K) = 2 E_K Σ_K from an evaluation."""
    return 2.0 * ev.E @ ev.Sigma


def policy_gradient(A, B, Q, R, K, sigma0) -> jax.Array:
    """Exact ∇C(K) = 2 E_K Σ_K (Fazel et al. 2018, Lemma 1, for u = K x).

    Convention u = K x. Fazel et al. use u = −Kx, giving 2[(R + BᵀPB)K − BᵀPA]Σ_K; substituting
    K → −K (C(K) = C_F(−K), so ∇C(K) = −∇C_F(−K)) gives E_K = (R + BᵀP_K B)K + BᵀP_K A.
    Returns ``[m, n]``; unstable K: ValueError (concrete) or +inf (traced).
    """
    A, B, Q, R, K, sigma0 = pb.policy_args("policy_gradient", A, B, Q, R, K, sigma0)
    return policy_gradient_from(evaluate(A, B, Q, R, K, sigma0), B, R, K)


# The (ev, B, R, K) rule of a direction, read by ``optimise_policy`` to reuse one evaluation.
policy_gradient.from_evaluation = policy_gradient_from
