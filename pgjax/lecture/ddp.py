"""iLQR and DDP: trajectory optimisation as second-order back-propagation through a chain of modules (§11.3).

A horizon-T chain x_{t+1} = f(x_t, u_t) with cost Σ_t ℓ(x_t, u_t) + ℓ_f(x_T). First-order
back-propagation (``adjoint_gradient``) carries the adjoint λ_t = ∇_{x_t}J backwards, λ_t = ℓ_x +
f_xᵀλ_{t+1}, and gives ∇_{u_t}J = ℓ_u + f_uᵀλ_{t+1} (Eqs. 11.3.3–11.3.6 for any modules). DDP
(Jacobson & Mayne 1970) carries a second-order model of the value function instead, (V_x, V_xx),
through the same chain: at each module the local Q-function

    Q_x = ℓ_x + f_xᵀV_x',  Q_u = ℓ_u + f_uᵀV_x',
    Q_xx = ℓ_xx + f_xᵀV_xx'f_x + V_x'·f_xx,  Q_uu = ℓ_uu + f_uᵀV_xx'f_u + V_x'·f_uu,
    Q_ux = ℓ_ux + f_uᵀV_xx'f_x + V_x'·f_ux,

is minimised over δu = k + Kδx (k = −Q_uu⁻¹Q_u, K = −Q_uu⁻¹Q_ux), and V_x, V_xx at the module's
input follow. iLQR (Li & Todorov 2004) drops the dynamics' second derivatives (the V_x'·f_··
terms, a Gauss–Newton model). On a linear system with quadratic cost both are exact: one
iteration is the Riccati solution (Eq. 11.3.12). Derivatives come from ``jax.jacfwd`` and
``jax.hessian`` of the modules; the forward pass tries a set of step sizes α at once (vmapped) and
keeps the largest that lowers the cost (Tassa, Erez & Todorov 2012, with a Levenberg–Marquardt
μ on Q_uu). Shapes: ``x0 [n]``, ``u [T, m]``, states ``[T+1, n]``.
"""
from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.core import checks as ck

Dynamics = Callable[[jax.Array, jax.Array], jax.Array]      # (x [n], u [m]) -> x' [n]
StageCost = Callable[[jax.Array, jax.Array], jax.Array]     # (x, u) -> scalar
FinalCost = Callable[[jax.Array], jax.Array]                # x_T -> scalar

ALPHAS = tuple(0.5 ** i for i in range(10))


class Solution(NamedTuple):
    """``u [T, m]``, ``x [T+1, n]`` (the final trajectory), the last backward pass's ``k [T, m]`` and
    ``K [T, m, n]`` (the local feedback policy u = u_t + K_t(x − x_t)), ``cost [I+1]`` (before each
    iteration and after the last), ``alpha [I]`` (the accepted step, 0 where none was) and ``mu [I]``."""
    u: jax.Array
    x: jax.Array
    k: jax.Array
    K: jax.Array
    cost: jax.Array
    alpha: jax.Array
    mu: jax.Array


def _check(x0, u, fn):
    """``x0 [n]`` and ``u [T, m]``, floating point (an integer array is refused, not promoted: the
    solver's dtype follows them)."""
    for name, x, rank in (("x0", x0, 1), ("u", u, 2)):
        ck.rank(fn, name, x, rank)
        if not jnp.issubdtype(x.dtype, jnp.floating):
            raise TypeError(f"{fn}: {name} must be floating point, got dtype {x.dtype}")


def rollout(dynamics: Dynamics, x0: jax.Array, u: jax.Array) -> jax.Array:
    """States ``[T+1, n]`` of x_{t+1} = f(x_t, u_t) from ``x0 [n]`` under controls ``u [T, m]``."""
    def step(x, u_t):
        nx = dynamics(x, u_t)
        return nx, nx
    _, xs = jax.lax.scan(step, x0, u)
    return jnp.concatenate([x0[None], xs])


def trajectory_cost(stage_cost: StageCost, final_cost: FinalCost, x: jax.Array, u: jax.Array) -> jax.Array:
    """Σ_{t<T} ℓ(x_t, u_t) + ℓ_f(x_T) of states ``x [T+1, n]`` and controls ``u [T, m]``."""
    return jnp.sum(jax.vmap(stage_cost)(x[:-1], u)) + final_cost(x[-1])


def total_cost(dynamics: Dynamics, stage_cost: StageCost, final_cost: FinalCost, x0: jax.Array,
               u: jax.Array) -> jax.Array:
    """J(u): the cost of the rollout of ``u [T, m]`` from ``x0 [n]``."""
    return trajectory_cost(stage_cost, final_cost, rollout(dynamics, x0, u), u)


def adjoint_gradient(dynamics: Dynamics, stage_cost: StageCost, final_cost: FinalCost, x0: jax.Array,
                     u: jax.Array) -> jax.Array:
    """∇_u J ``[T, m]`` by first-order back-propagation: λ_T = ∇ℓ_f(x_T), λ_t = ℓ_x + f_xᵀλ_{t+1},
    ∇_{u_t}J = ℓ_u + f_uᵀλ_{t+1} (Eqs. 11.3.3–11.3.6 with general modules; module Jacobians by
    ``jax.jacfwd``)."""
    _check(x0, u, "adjoint_gradient")
    x = rollout(dynamics, x0, u)
    fx, fu = jax.vmap(jax.jacfwd(dynamics, argnums=(0, 1)))(x[:-1], u)
    lx, lu = jax.vmap(jax.grad(stage_cost, argnums=(0, 1)))(x[:-1], u)

    def step(lam, d):
        fx_t, fu_t, lx_t, lu_t = d
        return lx_t + fx_t.T @ lam, lu_t + fu_t.T @ lam
    _, g = jax.lax.scan(step, jax.grad(final_cost)(x[-1]), (fx, fu, lx, lu), reverse=True)
    return g


def backward_pass(dynamics: Dynamics, stage_cost: StageCost, final_cost: FinalCost, x: jax.Array,
                  u: jax.Array, mu: float = 0.0, second_order: bool = False):
    """One DDP (``second_order``) or iLQR backward pass around ``(x [T+1, n], u [T, m])``.

    Returns ``(k [T, m], K [T, m, n], dV [2], ok)``: the open-loop and feedback terms, the
    expected change of the cost for a step α, ΔJ(α) = α·dV[0] + α²·dV[1], and whether every
    regularised Q_uu + μI was positive definite (where not, k and K are NaN)."""
    xt, xT = x[:-1], x[-1]
    fx, fu = jax.vmap(jax.jacfwd(dynamics, argnums=(0, 1)))(xt, u)
    lx, lu = jax.vmap(jax.grad(stage_cost, argnums=(0, 1)))(xt, u)
    (lxx, lxu), (lux, luu) = jax.vmap(jax.hessian(stage_cost, argnums=(0, 1)))(xt, u)
    if second_order:
        (fxx, fxu), (fux, fuu) = jax.vmap(jax.hessian(dynamics, argnums=(0, 1)))(xt, u)
    else:
        n, m = xt.shape[1], u.shape[1]
        fxx = jnp.zeros((u.shape[0], n, n, n), x.dtype)
        fux = jnp.zeros((u.shape[0], n, m, n), x.dtype)
        fuu = jnp.zeros((u.shape[0], n, m, m), x.dtype)
    m = u.shape[1]

    def step(carry, d):
        Vx, Vxx = carry
        fx_t, fu_t, lx_t, lu_t, lxx_t, lux_t, luu_t, fxx_t, fux_t, fuu_t = d
        Qx = lx_t + fx_t.T @ Vx
        Qu = lu_t + fu_t.T @ Vx
        Qxx = lxx_t + fx_t.T @ Vxx @ fx_t + jnp.einsum("i,ijk->jk", Vx, fxx_t)
        Quu = luu_t + fu_t.T @ Vxx @ fu_t + jnp.einsum("i,ijk->jk", Vx, fuu_t)
        Qux = lux_t + fu_t.T @ Vxx @ fx_t + jnp.einsum("i,ijk->jk", Vx, fux_t)
        Quu = 0.5 * (Quu + Quu.T) + mu * jnp.eye(m, dtype=Quu.dtype)
        L = jnp.linalg.cholesky(Quu)                   # NaN where Q_uu + μI is not positive definite
        solve = lambda b: jax.scipy.linalg.cho_solve((L, True), b)
        k = -solve(Qu)
        K = -solve(Qux)
        Vx_new = Qx + K.T @ Quu @ k + K.T @ Qu + Qux.T @ k
        Vxx_new = Qxx + K.T @ Quu @ K + K.T @ Qux + Qux.T @ K
        dv = jnp.stack([k @ Qu, 0.5 * k @ Quu @ k])
        return (Vx_new, 0.5 * (Vxx_new + Vxx_new.T)), (k, K, dv)

    init = (jax.grad(final_cost)(xT), jax.hessian(final_cost)(xT))
    _, (k, K, dv) = jax.lax.scan(step, init, (fx, fu, lx, lu, lxx, lux, luu, fxx, fux, fuu), reverse=True)
    ok = jnp.all(jnp.isfinite(k)) & jnp.all(jnp.isfinite(K))
    return k, K, jnp.sum(dv, 0), ok


def forward_pass(dynamics: Dynamics, x: jax.Array, u: jax.Array, k: jax.Array, K: jax.Array, alpha):
    """``(x_new, u_new)`` of the policy u = u_t + αk_t + K_t(x̂_t − x_t) from ``x[0]``."""
    def step(xh, d):
        x_t, u_t, k_t, K_t = d
        un = u_t + alpha * k_t + K_t @ (xh - x_t)
        return dynamics(xh, un), (xh, un)
    xT, (xs, us) = jax.lax.scan(step, x[0], (x[:-1], u, k, K))
    return jnp.concatenate([xs, xT[None]]), us


@functools.partial(jax.jit, static_argnames=("dynamics", "stage_cost", "final_cost", "num_iterations",
                                             "second_order", "alphas"))
def _solve(dynamics, stage_cost, final_cost, x0, u, num_iterations, second_order, mu0, alphas):
    cost_of = lambda xx, uu: trajectory_cost(stage_cost, final_cost, xx, uu)
    a = jnp.asarray(alphas, x0.dtype)

    def iteration(carry, _):
        x, u, J, mu, k_last, K_last = carry
        k, K, dv, ok = backward_pass(dynamics, stage_cost, final_cost, x, u, mu, second_order)
        xs, us = jax.vmap(lambda al: forward_pass(dynamics, x, u, k, K, al))(a)
        Js = jax.vmap(cost_of)(xs, us)
        expected = a * dv[0] + a ** 2 * dv[1]               # < 0 for a descent step
        good = ok & jnp.isfinite(Js) & (Js < J) & ((J - Js) >= 1e-4 * -expected)
        i = jnp.argmax(good)                                # the largest accepted α (alphas fall)
        accept = good[i]
        x_n = jnp.where(accept, xs[i], x)
        u_n = jnp.where(accept, us[i], u)
        J_n = jnp.where(accept, Js[i], J)
        mu_n = jnp.where(accept, mu / 10.0, jnp.where(mu > 0, mu * 10.0, 1e-6))
        k_n = jnp.where(ok, k, k_last)
        K_n = jnp.where(ok, K, K_last)
        return (x_n, u_n, J_n, mu_n, k_n, K_n), (J_n, jnp.where(accept, a[i], 0.0), mu)

    x = rollout(dynamics, x0, u)
    J0 = cost_of(x, u)
    n, m, T = x0.shape[0], u.shape[1], u.shape[0]
    carry = (x, u, J0, jnp.asarray(mu0, x0.dtype), jnp.zeros((T, m), x0.dtype), jnp.zeros((T, m, n), x0.dtype))
    (x, u, _, _, k, K), (costs, alpha, mus) = jax.lax.scan(iteration, carry, None, length=num_iterations)
    return Solution(u, x, k, K, jnp.concatenate([J0[None], costs]), alpha, mus)


def solve(dynamics: Dynamics, stage_cost: StageCost, final_cost: FinalCost, x0: jax.Array, u: jax.Array,
          num_iterations: int = 50, second_order: bool = False, mu0: float = 0.0,
          alphas=ALPHAS) -> Solution:
    """iLQR (``second_order=False``) or DDP from controls ``u [T, m]`` and state ``x0 [n]``.

    Each iteration: a backward pass (``backward_pass``, Q_uu regularised by μ), forward passes at
    every α of ``alphas`` at once, and the largest α whose cost falls by at least 10⁻⁴ of the
    predicted decrease is kept (μ ÷ 10); if none, the iterate stays and μ × 10 (from 10⁻⁶ when
    μ = 0). ``dynamics``, ``stage_cost`` and ``final_cost`` must be hashable (module-level
    functions or ``functools.partial``): they are static arguments of the compiled solver."""
    _check(x0, u, "solve")
    ck.python_int("solve", "num_iterations", num_iterations)
    ck.positive("solve", "mu0", mu0, strict=False)
    alphas = tuple(float(v) for v in alphas)
    ck.value("solve", "alphas", alphas,
             lambda v: v.size > 0 and np.all((v > 0) & (v <= 1)) and np.all(np.diff(v) <= 0),
             "be non-increasing values in (0, 1]")
    return _solve(dynamics, stage_cost, final_cost, x0, u, num_iterations, bool(second_order),
                  float(mu0), alphas)


__all__ = ["rollout", "trajectory_cost", "total_cost", "adjoint_gradient", "backward_pass", "forward_pass",
           "solve", "Solution", "ALPHAS"]
