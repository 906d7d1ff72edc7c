"""Open-loop LQR (Eqs. 11.3.1–11.3.6): the cost of a control sequence, its gradient by the adjoint
recursion and by autodiff, and gradient descent on the controls (policy search on LQR).

``x0 [n]``, controls ``u [T, m]``; the problem's arrays are checked as in ``problem.problem``.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import optax

from pgjax.core import checks as ck
from pgjax.lecture.lqr import problem as pb
from pgjax.lecture.lqr.problem import LQRProblem


def _args(fn, problem, x0, u):
    problem, n, m = pb.problem(fn, problem)
    return problem, pb.vector(fn, "x0", x0, n), pb.sequence(fn, "u", u, problem.horizon, m, "[T, m]")


@jax.jit
def _rollout(problem: LQRProblem, x0, u):
    def step(x, u_t):
        x_next = problem.A @ x + problem.B @ u_t
        return x_next, x_next

    _, xs = jax.lax.scan(step, x0, u)
    return jnp.concatenate([x0[None], xs])


@jax.jit
def _cost(problem: LQRProblem, x0, u):
    xs = _rollout(problem, x0, u)
    stage = jnp.einsum("ti,ij,tj->", xs[:-1], problem.Q, xs[:-1]) + jnp.einsum(
        "ti,ij,tj->", u, problem.R, u)
    terminal = 0.0 if problem.Qf is None else xs[-1] @ problem.Qf @ xs[-1]
    return stage + terminal


_grad = jax.jit(jax.grad(_cost, argnums=2))


@jax.jit
def _adjoint_grad(problem: LQRProblem, x0, u):
    xs = _rollout(problem, x0, u)
    lam_T = (jnp.zeros_like(x0) if problem.Qf is None else 2.0 * problem.Qf @ xs[-1])

    def step(lam_next, xu):
        x_t, u_t = xu
        g_u = 2.0 * problem.R @ u_t + problem.B.T @ lam_next
        lam = 2.0 * problem.Q @ x_t + problem.A.T @ lam_next
        return lam, g_u

    _, grads = jax.lax.scan(step, lam_T, (xs[:-1], u), reverse=True)
    return grads


@jax.jit
def _hessian(problem: LQRProblem):
    n, m = problem.B.shape
    T, dtype = problem.horizon, problem.A.dtype
    flat = lambda v: _cost(problem, jnp.zeros(n, dtype), v.reshape(T, m))
    return jax.hessian(flat)(jnp.zeros(T * m, dtype))


def rollout_open_loop(problem: LQRProblem, x0: jax.Array, u: jax.Array) -> jax.Array:
    """States x_0..x_T of x_{t+1} = A x_t + B u_t (Eq. 11.3.1); ``x0 [n]``, ``u [T, m]`` → ``[T+1, n]``."""
    return _rollout(*_args("rollout_open_loop", problem, x0, u))


def open_loop_cost(problem: LQRProblem, x0: jax.Array, u: jax.Array) -> jax.Array:
    """J(u) = Σ_{t<T} x_tᵀQx_t + u_tᵀRu_t (+ x_Tᵀ Q_f x_T) of controls ``u [T, m]`` from ``x0 [n]`` (Eq. 11.3.1)."""
    return _cost(*_args("open_loop_cost", problem, x0, u))


def open_loop_grad(problem: LQRProblem, x0: jax.Array, u: jax.Array) -> jax.Array:
    """∇_u J by ``jax.grad`` of ``open_loop_cost`` (reverse-mode autodiff); ``u [T, m]`` → ``[T, m]``."""
    return _grad(*_args("open_loop_grad", problem, x0, u))


def open_loop_adjoint_grad(problem: LQRProblem, x0: jax.Array, u: jax.Array) -> jax.Array:
    """∇_u J by back-propagation through the block diagram of Fig. 11.3.1 (Eqs. 11.3.3–11.3.6).

    A forward pass stores x_t; a reverse ``lax.scan`` carries the adjoint λ_{t+1} = ∇_{x_{t+1}} J:
    λ_T = 2 Q_f x_T (0 without terminal cost), λ_t = 2Qx_t + Aᵀλ_{t+1} (Eq. 11.3.5) and
    ∇_{u_t} J = 2Ru_t + Bᵀλ_{t+1} (Eq. 11.3.6); at t = T−1 these are Eqs. 11.3.3–11.3.4.
    ``x0 [n]``, ``u [T, m]`` → ``[T, m]``.
    """
    return _adjoint_grad(*_args("open_loop_adjoint_grad", problem, x0, u))


def open_loop_hessian(problem: LQRProblem) -> jax.Array:
    """∇²_u J as a ``[T·m, T·m]`` matrix (J is quadratic in u, so it does not depend on u or x0).

    Its largest eigenvalue L gives the gradient-descent step 1/L used by ``optimise_open_loop``.
    """
    return _hessian(pb.problem("open_loop_hessian", problem)[0])


def optimise_open_loop(problem: LQRProblem, x0: jax.Array, num_steps: int,
                       optimiser: optax.GradientTransformation | None = None,
                       u0: jax.Array | None = None):
    """Policy search on LQR (§11.3): descend J(u) with the adjoint gradients of Eqs. 11.3.3–11.3.6.

    ``optimiser`` defaults to ``optax.sgd(1 / L)``, L = λ_max(∇²_u J), i.e. plain gradient descent
    (Eq. 11.1.17) with a step that guarantees a decrease. ``u0 [T, m]`` defaults to zeros.
    Returns ``(u [T, m], costs [num_steps + 1])`` (the cost before each step, and after the last).
    """
    fn = "optimise_open_loop"
    problem, n, m = pb.problem(fn, problem)
    x0 = pb.vector(fn, "x0", x0, n)
    num_steps = ck.python_int(fn, "num_steps", num_steps)
    if u0 is not None:
        u0 = pb.sequence(fn, "u0", u0, problem.horizon, m, "[T, m]")
    return _optimise(problem, x0, num_steps, optimiser, u0)


@functools.partial(jax.jit, static_argnames=("num_steps", "optimiser"))
def _optimise(problem, x0, num_steps, optimiser, u0):
    m = problem.B.shape[1]
    if optimiser is None:
        optimiser = optax.sgd(1.0 / jnp.linalg.eigvalsh(_hessian(problem))[-1])
    u0 = jnp.zeros((problem.horizon, m), x0.dtype) if u0 is None else u0

    def step(carry, _):
        u, opt_state = carry
        cost = _cost(problem, x0, u)
        updates, opt_state = optimiser.update(_adjoint_grad(problem, x0, u), opt_state, u)
        return (optax.apply_updates(u, updates), opt_state), cost

    (u, _), costs = jax.lax.scan(step, (u0, optimiser.init(u0)), None, length=num_steps)
    return u, jnp.append(costs, _cost(problem, x0, u))
