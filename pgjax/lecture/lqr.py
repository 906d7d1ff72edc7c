"""LQR through back-propagation: adjoints, Riccati by autodiff, and exact policy gradients (§11.3).

Sign convention, everywhere in pgjax: **u = K x** (as in the lecture), so the optimal gain is
K = −(R + BᵀVB)⁻¹BᵀVA. Every function that takes a gain says so again.

Costs are undiscounted, Σ_{t<T} x_tᵀQx_t + u_tᵀRu_t (+ x_Tᵀ Q_f x_T when a terminal cost is given),
with x_{t+1} = A x_t + B u_t (+ w_t). The lecture's problem (Eq. 11.3.1) has no terminal cost, which
is Q_f = 0: then V_{T−1} = Q and K_{T−1} = 0.

The module reads like the section:
  1. open-loop cost, its gradient by the adjoint recursion (Eqs. 11.3.3–11.3.6), gradient descent
     on the controls (policy search on LQR);
  2. the Riccati recursion derived by setting autodiff gradients to zero (Eqs. 11.3.7–11.3.12),
     the closed-form recursion, and its infinite-horizon fixed point;
  3. exact policy gradients of C(K) = E_{x0~N(0,Σ0)} Σ_t x_tᵀ(Q + KᵀRK)x_t (Fazel, Ge, Kakade and
     Mesbahi, "Global Convergence of Policy Gradient Methods for the Linear Quadratic Regulator",
     ICML 2018; written for u = −Kx there, translated here),
     natural gradient and Gauss–Newton steps and the iterations that use them;
  4. the "model-based" gradient: jax.grad through a simulated rollout (§11.3, DDP paragraph).

Numerics: the functions need **float64** inputs for the documented accuracies (call them inside
``with jax.enable_x64(True):`` and create the arrays there); they run in float32 with float32
accuracy, except ``infinite_horizon`` whose default tolerance requires float64.

Stability (Fazel et al.'s C(K) is finite only when ρ(A + BK) < 1): the public infinite-horizon
functions raise ``ValueError`` naming the spectral radius when called with concrete arrays and an
unstable K. Under ``jax.jit``/``grad``/``vmap`` (traced inputs) they cannot raise; they return
``+inf`` instead (a scalar cost of inf, and arrays filled with inf), never NaN.
``is_stabilising`` is the jit-safe test they use.

Arguments are checked at the door of every public function (``_door``, in Python before any jit):
array arguments are promoted to floats (integer arrays and nested lists are accepted), shapes are
checked by argument name against A ``[n, n]`` and B ``[n, m]``, and concrete values too: Q, Q_f, W
and Σ0 symmetric ⪰ 0, R symmetric ≻ 0, everything finite. Errors are one line naming the function
and the argument.

Documented test systems (``double_integrator``, ``random_stable_system``) are at the end.
"""
from __future__ import annotations

import functools
import inspect
import threading
from typing import Callable, NamedTuple, Optional

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax

from pgjax.core import checks as ck

# ---------------------------------------------------------------------------------------------
# The problem and argument checks
# ---------------------------------------------------------------------------------------------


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


def _check_system(A, B, Q=None, R=None, fn: str = "", prefix: str = ""):
    """Shapes A [n, n], B [n, m] (n from A, so a wrong B is reported as B), Q [n, n], R [m, m]."""
    pre = f"{fn}: {prefix}" if fn else prefix
    for name, x in (("A", A), ("B", B), ("Q", Q), ("R", R)):
        if x is not None and jnp.ndim(x) != 2:
            raise ValueError(f"{pre}{name} must be a matrix, got shape {jnp.shape(x)}")
    n = jnp.shape(A)[0]
    if jnp.shape(A) != (n, n):
        raise ValueError(f"{pre}A must be square [n, n], got {jnp.shape(A)}")
    if jnp.shape(B)[0] != n:
        raise ValueError(f"{pre}B must be [n, m] with n = A.shape[0] = {n}, got {jnp.shape(B)}")
    m = jnp.shape(B)[1]
    if Q is not None and jnp.shape(Q) != (n, n):
        raise ValueError(f"{pre}Q must be [{n}, {n}], got {jnp.shape(Q)}")
    if R is not None and jnp.shape(R) != (m, m):
        raise ValueError(f"{pre}R must be [{m}, {m}] (m = B.shape[1]), got {jnp.shape(R)}")
    return n, m


def _check_square(name, X, n, fn: str = ""):
    if X is not None and jnp.shape(X) != (n, n):
        raise ValueError(f"{fn + ': ' if fn else ''}{name} must be [{n}, {n}], got {jnp.shape(X)}")


def _check_gain(K, n, m, name: str = "K", fn: str = ""):
    if jnp.shape(K) != (m, n):
        raise ValueError(f"{fn + ': ' if fn else ''}{name} must be [m, n] = [{m}, {n}] (u = K x), "
                         f"got {jnp.shape(K)}")


def _check_horizon(horizon):
    if not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ValueError(f"horizon must be a python int >= 1, got {horizon!r}")


def _check_problem(problem: LQRProblem):
    n, m = _check_system(problem.A, problem.B, problem.Q, problem.R)
    _check_horizon(problem.horizon)
    _check_square("Qf", problem.Qf, n)
    _check_square("W", problem.W, n)
    return n, m


_ARRAYS = ("A", "B", "Q", "R", "Qf", "W", "K", "K0", "K_star", "sigma0", "x0", "u", "u0", "noise", "S")
_PSD = ("Q", "Qf", "W", "sigma0")   # symmetric ⪰ 0 ([n, n]); R is symmetric ≻ 0 ([m, m])
_GAINS = ("K", "K0", "K_star")      # [m, n], u = K x
_COUNTS = ("num_steps", "num_iters", "num_samples", "max_iter")


def _promote(fn: str, args: dict, prefix: str = "") -> None:
    """Array arguments (by name) as floats, in place; concrete ones must be finite."""
    for k in _ARRAYS:
        if args.get(k) is not None:
            args[k] = ck.finite(fn, prefix + k, ck.floating(fn, prefix + k, args[k]))


def _check_arguments(fn: str, a: dict) -> None:
    """Promote, shape-check and value-check the bound arguments ``a`` of public function ``fn``."""
    system, prefix = a, ""
    if "problem" in a:
        p = a["problem"]
        if not isinstance(p, LQRProblem):
            raise TypeError(f"{fn}: problem must be an LQRProblem, got {type(p).__name__}")
        system, prefix = {k: getattr(p, k) for k in ("A", "B", "Q", "R", "Qf", "W")}, "problem."
        _promote(fn, system, prefix)
        horizon = ck.python_int(fn, "problem.horizon", p.horizon)
        a["problem"] = LQRProblem(system["A"], system["B"], system["Q"], system["R"], horizon,
                                  system["Qf"], system["W"])
    _promote(fn, a)
    for k in ("horizon", *_COUNTS):
        if k in a:
            ck.python_int(fn, k, a[k])
    if "tol" in a:
        ck.positive(fn, "tol", a["tol"], strict=False)
    if a.get("key") is not None:
        ck.prng_key(fn, "key", a["key"])
    for k in ("direction", "step_size"):
        if k in a and not callable(a[k]):
            if k == "direction":
                raise TypeError(f"{fn}: direction must be a function (A, B, Q, R, K, sigma0) -> [m, n]")
            ck.positive(fn, k, a[k])
    if "A" not in system:                       # psd_sqrt(S)
        S = a["S"]
        if jnp.ndim(S) != 2 or S.shape[0] != S.shape[1]:
            raise ValueError(f"{fn}: S must be a square matrix, got shape {jnp.shape(S)}")
        ck.symmetric(fn, "S", S, "psd")
        return
    A = system["A"]
    if "B" not in system:                       # solve_discrete_lyapunov(A, S)
        _check_system(A, jnp.zeros((jnp.shape(A)[0] if jnp.ndim(A) else 0, 0)), fn=fn)
        _check_square("S", a["S"], A.shape[0], fn)
        return
    n, m = _check_system(A, system["B"], system.get("Q"), system.get("R"), fn, prefix)
    for k in _PSD:
        X = system.get(k, a.get(k))
        if X is not None:
            _check_square(prefix + k if k in system else k, X, n, fn)
            ck.symmetric(fn, prefix + k if k in system else k, X, "psd")
    if system.get("R") is not None:
        ck.symmetric(fn, prefix + "R", system["R"], "pd")
    for k in _GAINS:
        if a.get(k) is not None:
            _check_gain(a[k], n, m, k, fn)
    if a.get("x0") is not None and jnp.shape(a["x0"]) != (n,):
        raise ValueError(f"{fn}: x0 must be [n] = [{n}], got {jnp.shape(a['x0'])}")
    T = a["problem"].horizon if "problem" in a else None
    for k, width in (("u", m), ("u0", m), ("noise", n)):
        if a.get(k) is not None and jnp.shape(a[k]) != (T, width):
            raise ValueError(f"{fn}: {k} must be [T, {'m' if width == m and k != 'noise' else 'n'}] = "
                             f"[{T}, {width}], got {jnp.shape(a[k])}")


_inside_door = threading.local()


def _door(fn):
    """Run ``_check_arguments`` on the call's arguments (by name, in Python, before any jit), then ``fn``.

    Public functions called by a public function (``policy_cost`` → ``evaluate_policy``) skip the
    door: their arguments were checked by the outer call.
    """
    sig = inspect.signature(fn)
    name = fn.__name__

    @functools.wraps(fn)
    def public(*args, **kwargs):
        if getattr(_inside_door, "active", False):
            return fn(*args, **kwargs)
        bound = sig.bind(*args, **kwargs)
        _check_arguments(name, bound.arguments)
        _inside_door.active = True
        try:
            return fn(*bound.args, **bound.kwargs)
        finally:
            _inside_door.active = False
    return public


def _sym(X):
    return 0.5 * (X + X.T)


def _zeros_if_none(X, n, dtype):
    return jnp.zeros((n, n), dtype) if X is None else X


@_door
@jax.jit
def psd_sqrt(S: jax.Array) -> jax.Array:
    """Symmetric square root L of a PSD matrix (L Lᵀ = S), via eigh; tolerates singular S."""
    chex.assert_rank(S, 2)
    lam, U = jnp.linalg.eigh(_sym(S))
    return (U * jnp.sqrt(jnp.maximum(lam, 0.0))) @ U.T


# ---------------------------------------------------------------------------------------------
# 1. Open-loop cost and the adjoint recursion (Eqs. 11.3.1–11.3.6)
# ---------------------------------------------------------------------------------------------


@_door
@jax.jit
def rollout_open_loop(problem: LQRProblem, x0: jax.Array, u: jax.Array) -> jax.Array:
    """States x_0..x_T of x_{t+1} = A x_t + B u_t (Eq. 11.3.1); ``x0 [n]``, ``u [T, m]`` → ``[T+1, n]``."""
    n, m = _check_problem(problem)
    chex.assert_shape(x0, (n,))
    chex.assert_shape(u, (problem.horizon, m))

    def step(x, u_t):
        x_next = problem.A @ x + problem.B @ u_t
        return x_next, x_next

    _, xs = jax.lax.scan(step, x0, u)
    return jnp.concatenate([x0[None], xs])


@_door
@jax.jit
def open_loop_cost(problem: LQRProblem, x0: jax.Array, u: jax.Array) -> jax.Array:
    """J(u) = Σ_{t<T} x_tᵀQx_t + u_tᵀRu_t (+ x_Tᵀ Q_f x_T) of controls ``u [T, m]`` from ``x0 [n]`` (Eq. 11.3.1)."""
    xs = rollout_open_loop(problem, x0, u)
    stage = jnp.einsum("ti,ij,tj->", xs[:-1], problem.Q, xs[:-1]) + jnp.einsum(
        "ti,ij,tj->", u, problem.R, u)
    terminal = 0.0 if problem.Qf is None else xs[-1] @ problem.Qf @ xs[-1]
    return stage + terminal


@_door
@jax.jit
def open_loop_grad(problem: LQRProblem, x0: jax.Array, u: jax.Array) -> jax.Array:
    """∇_u J by ``jax.grad`` of ``open_loop_cost`` (reverse-mode autodiff); ``u [T, m]`` → ``[T, m]``."""
    return jax.grad(open_loop_cost, argnums=2)(problem, x0, u)


@_door
@jax.jit
def open_loop_adjoint_grad(problem: LQRProblem, x0: jax.Array, u: jax.Array) -> jax.Array:
    """∇_u J by back-propagation through the block diagram of Fig. 11.3.1 (Eqs. 11.3.3–11.3.6).

    A forward pass stores x_t; a reverse ``lax.scan`` carries the adjoint λ_{t+1} = ∇_{x_{t+1}} J:
    λ_T = 2 Q_f x_T (0 without terminal cost), λ_t = 2Qx_t + Aᵀλ_{t+1} (Eq. 11.3.5) and
    ∇_{u_t} J = 2Ru_t + Bᵀλ_{t+1} (Eq. 11.3.6); at t = T−1 these are Eqs. 11.3.3–11.3.4.
    ``x0 [n]``, ``u [T, m]`` → ``[T, m]``.
    """
    xs = rollout_open_loop(problem, x0, u)
    lam_T = (jnp.zeros_like(x0) if problem.Qf is None else 2.0 * problem.Qf @ xs[-1])

    def step(lam_next, xu):
        x_t, u_t = xu
        g_u = 2.0 * problem.R @ u_t + problem.B.T @ lam_next
        lam = 2.0 * problem.Q @ x_t + problem.A.T @ lam_next
        return lam, g_u

    _, grads = jax.lax.scan(step, lam_T, (xs[:-1], u), reverse=True)
    return grads


@_door
@jax.jit
def open_loop_hessian(problem: LQRProblem) -> jax.Array:
    """∇²_u J as a ``[T·m, T·m]`` matrix (J is quadratic in u, so it does not depend on u or x0).

    Its largest eigenvalue L gives the gradient-descent step 1/L used by ``optimise_open_loop``.
    """
    n, m = _check_problem(problem)
    T, dtype = problem.horizon, problem.A.dtype
    flat = lambda v: open_loop_cost(problem, jnp.zeros(n, dtype), v.reshape(T, m))
    return jax.hessian(flat)(jnp.zeros(T * m, dtype))


@_door
@functools.partial(jax.jit, static_argnames=("num_steps", "optimiser"))
def optimise_open_loop(problem: LQRProblem, x0: jax.Array, num_steps: int,
                       optimiser: optax.GradientTransformation | None = None,
                       u0: jax.Array | None = None):
    """Policy search on LQR (§11.3): descend J(u) with the adjoint gradients of Eqs. 11.3.3–11.3.6.

    ``optimiser`` defaults to ``optax.sgd(1 / L)``, L = λ_max(∇²_u J), i.e. plain gradient descent
    (Eq. 11.1.17) with a step that guarantees a decrease. ``u0 [T, m]`` defaults to zeros.
    Returns ``(u [T, m], costs [num_steps + 1])`` (the cost before each step, and after the last).
    """
    n, m = _check_problem(problem)
    chex.assert_shape(x0, (n,))
    if optimiser is None:
        optimiser = optax.sgd(1.0 / jnp.linalg.eigvalsh(open_loop_hessian(problem))[-1])
    u0 = jnp.zeros((problem.horizon, m), x0.dtype) if u0 is None else u0

    def step(carry, _):
        u, opt_state = carry
        cost = open_loop_cost(problem, x0, u)
        updates, opt_state = optimiser.update(open_loop_adjoint_grad(problem, x0, u), opt_state, u)
        return (optax.apply_updates(u, updates), opt_state), cost

    (u, _), costs = jax.lax.scan(step, (u0, optimiser.init(u0)), None, length=num_steps)
    return u, jnp.append(costs, open_loop_cost(problem, x0, u))


# ---------------------------------------------------------------------------------------------
# 2. Riccati: by setting autodiff gradients to zero, in closed form, and at infinite horizon
# ---------------------------------------------------------------------------------------------


@_door
@functools.partial(jax.jit, static_argnames=("horizon",))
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
    n, m = _check_system(A, B, Q, R)
    _check_horizon(horizon)
    _check_square("Qf", Qf, n)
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


def _riccati_step(A, B, Q, R, V_next):
    K = -jnp.linalg.solve(R + B.T @ V_next @ B, B.T @ V_next @ A)
    A_cl = A + B @ K
    return K, _sym(Q + K.T @ R @ K + A_cl.T @ V_next @ A_cl)


@_door
@functools.partial(jax.jit, static_argnames=("horizon",))
def riccati(A, B, Q, R, horizon: int, Qf=None):
    """Finite-horizon LQR gains from the closed-form Riccati recursion (Eq. 11.3.12).

    Convention u = K x: K_t = −(R + BᵀV_{t+1}B)⁻¹BᵀV_{t+1}A and
    V_t = Q + K_tᵀRK_t + (A + BK_t)ᵀV_{t+1}(A + BK_t), from V_T = Q_f (0 by default).
    Same arguments and outputs as ``riccati_via_grad``: ``K [T, m, n]``, ``V [T, n, n]``.
    """
    n, m = _check_system(A, B, Q, R)
    _check_horizon(horizon)
    _check_square("Qf", Qf, n)

    def step(V_next, _):
        K, V = _riccati_step(A, B, Q, R, V_next)
        return V, (K, V)

    _, (K, V) = jax.lax.scan(step, _zeros_if_none(Qf, n, A.dtype), None, length=horizon,
                             reverse=True)
    return K, V


def _is_concrete(*xs) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(xs))


@jax.jit
def _riccati_fixed_point(A, B, Q, R, tol, max_iter):
    def body(state):
        P, _, i = state
        _, P_new = _riccati_step(A, B, Q, R, P)
        return P_new, jnp.max(jnp.abs(P_new - P)) / jnp.maximum(1.0, jnp.max(jnp.abs(P_new))), i + 1

    def cond(state):
        _, delta, i = state
        return (delta > tol) & (i < max_iter)  # a NaN delta stops the loop too (not converged)

    P, delta, iters = jax.lax.while_loop(cond, body, (Q, jnp.asarray(jnp.inf, A.dtype), 0))
    K, _ = _riccati_step(A, B, Q, R, P)
    return K, P, delta, iters


@_door
def infinite_horizon(A, B, Q, R, tol: float = 1e-12, max_iter: int = 10000):
    """Infinite-horizon LQR: the Riccati recursion (Eq. 11.3.12) iterated to its fixed point.

    Convention u = K x: returns ``(K [m, n], P [n, n])`` with P = Q + KᵀRK + (A+BK)ᵀP(A+BK),
    K = −(R + BᵀPB)⁻¹BᵀPA (the discrete algebraic Riccati equation). A ``lax.while_loop`` from
    P = Q stops when max|ΔP| ≤ tol·max(1, max|P|). If it has not converged after ``max_iter``
    iterations (e.g. (A, B) not stabilisable): with concrete inputs it raises ValueError; traced
    (under jit) it returns K and P filled with +inf. Requires float64 for the default ``tol``.
    """
    n, m = _check_system(A, B, Q, R)
    if jnp.finfo(A.dtype).eps > 1e-10 and tol < 1e-6:
        raise ValueError(f"infinite_horizon with tol={tol} needs float64 inputs (got {A.dtype}); "
                         "call it inside `with jax.enable_x64(True):`")

    K, P, delta, iters = _riccati_fixed_point(A, B, Q, R, tol, max_iter)
    converged = delta <= tol
    if _is_concrete(converged):
        if not bool(converged):
            raise ValueError(f"infinite_horizon did not converge in {int(iters)} iterations "
                             f"(last relative change {float(delta):.3g} > tol={tol}); "
                             "is (A, B) stabilisable?")
        return K, P
    return (jnp.where(converged, K, jnp.inf), jnp.where(converged, P, jnp.inf))


# ---------------------------------------------------------------------------------------------
# 3. Exact policy gradients for u = K x (Fazel, Ge, Kakade, Mesbahi 2018)
# ---------------------------------------------------------------------------------------------


@_door
@jax.jit
def solve_discrete_lyapunov(A: jax.Array, S: jax.Array) -> jax.Array:
    """X solving X = S + A X Aᵀ exactly, by a Kronecker linear solve (n² × n²; for small n).

    Same convention as ``scipy.linalg.solve_discrete_lyapunov(A, S)``. ``A, S [n, n]``.
    """
    chex.assert_rank([A, S], 2)
    chex.assert_equal_shape([A, S])
    n = A.shape[0]
    # Row-major vec: vec(A X Aᵀ) = (A ⊗ A) vec(X).
    x = jnp.linalg.solve(jnp.eye(n * n, dtype=A.dtype) - jnp.kron(A, A), S.reshape(-1))
    return x.reshape(n, n)


def _stable_certificate(Y):
    ok = jnp.all(jnp.isfinite(Y))
    Y = jnp.where(ok, _sym(Y), -jnp.eye(Y.shape[0], dtype=Y.dtype))
    return ok & (jnp.linalg.eigvalsh(Y)[0] >= 0.5)


@_door
@jax.jit
def is_stabilising(A, B, K) -> jax.Array:
    """Whether ρ(A + BK) < 1 (u = K x), as a jit-safe boolean scalar.

    Lyapunov test: Y = I + A_K Y A_Kᵀ has a solution Y ⪰ I iff A_K is stable; for an unstable
    A_K the solution is indefinite (or the solve is singular), so min eig(Y) ≥ ½ separates the two
    with a wide margin. ``A [n, n]``, ``B [n, m]``, ``K [m, n]``.
    """
    A_cl = A + B @ K
    return _stable_certificate(solve_discrete_lyapunov(A_cl, jnp.eye(A.shape[0], dtype=A.dtype)))


@_door
def spectral_radius(A, B, K) -> float:
    """ρ(A + BK) for concrete arrays (numpy; not traceable). Convention u = K x."""
    A_cl = np.asarray(A, np.float64) + np.asarray(B, np.float64) @ np.asarray(K, np.float64)
    return float(np.max(np.abs(np.linalg.eigvals(A_cl))))


def _check_policy_args(A, B, Q, R, K, sigma0):
    n, m = _check_system(A, B, Q, R)
    _check_gain(K, n, m)
    _check_square("sigma0", sigma0, n)
    if _is_concrete(A, B, K):
        rho = spectral_radius(A, B, K)
        if not rho < 1.0:
            raise ValueError(f"K is not stabilising: the spectral radius of A + B K is {rho:.6g} "
                             ">= 1, so the infinite-horizon cost C(K) is infinite")


class PolicyEvaluation(NamedTuple):
    """Exact evaluation of u = K x: P_K, Σ_K, E_K, C(K) and whether K is stabilising."""
    P: jax.Array        # [n, n], P = Q + KᵀRK + (A+BK)ᵀP(A+BK)
    Sigma: jax.Array    # [n, n], Σ_K = Σ_t E[x_t x_tᵀ] = Σ0 + (A+BK)Σ_K(A+BK)ᵀ
    E: jax.Array        # [m, n], E_K = (R + BᵀP_K B)K + BᵀP_K A
    cost: jax.Array     # scalar, C(K) = tr(P_K Σ0)
    stable: jax.Array   # bool scalar


@jax.jit
def _evaluate(A, B, Q, R, K, sigma0) -> PolicyEvaluation:
    n = A.shape[0]
    stable = is_stabilising(A, B, jax.lax.stop_gradient(K))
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


def _finite(ev: PolicyEvaluation, x):
    # A finite stand-in for the +inf fields of an unstable evaluation, so that later solves and
    # eigendecompositions stay NaN-free; the caller masks their results with ev.stable.
    return jnp.where(ev.stable, x, jnp.zeros_like(x))


@_door
def evaluate_policy(A, B, Q, R, K, sigma0) -> PolicyEvaluation:
    """Exact policy evaluation of u = K x for x0 ~ (0, Σ0) (Fazel et al. 2018, §2).

    Convention u = K x. ``A [n, n]``, ``B [n, m]``, ``Q [n, n]``, ``R [m, m]``, ``K [m, n]``,
    ``sigma0 [n, n]`` = E[x0 x0ᵀ] ≻ 0. Unstable K: ValueError (concrete inputs) or every field +inf
    and ``stable = False`` (traced inputs).
    """
    _check_policy_args(A, B, Q, R, K, sigma0)
    return _evaluate(A, B, Q, R, K, sigma0)


@_door
def policy_cost(A, B, Q, R, K, sigma0) -> jax.Array:
    """C(K) = E_{x0} Σ_{t≥0} x_tᵀ(Q + KᵀRK)x_t = tr(P_K Σ0) (Fazel et al. 2018, §2).

    Convention u = K x; x_{t+1} = (A + BK)x_t. P_K from an exact discrete-Lyapunov solve.
    Shapes as in ``evaluate_policy``; returns a scalar. Differentiable (``jax.grad`` equals
    ``policy_gradient``). Unstable K: ValueError (concrete) or +inf (traced).
    """
    return evaluate_policy(A, B, Q, R, K, sigma0).cost


# Each direction and step size is a pure function of one PolicyEvaluation (``*_from``); the
# public functions evaluate K and call it, and ``optimise_policy`` evaluates each iterate once and
# reuses the evaluation for direction, step size and the stability check (the public functions
# carry their ``from_evaluation`` rule as an attribute).


def _policy_gradient_from(ev: PolicyEvaluation, B, R, K):
    return 2.0 * ev.E @ ev.Sigma


def _natural_gradient_from(ev: PolicyEvaluation, B, R, K):
    return 2.0 * ev.E


def _gauss_newton_from(ev: PolicyEvaluation, B, R, K):
    d = jnp.linalg.solve(R + B.T @ _finite(ev, ev.P) @ B, _finite(ev, ev.E))
    return jnp.where(ev.stable, d, jnp.inf)


def _natural_step_from(ev: PolicyEvaluation, B, R, K):
    h = jnp.linalg.eigvalsh(R + B.T @ _finite(ev, ev.P) @ B)
    return jnp.where(ev.stable, 1.0 / (h[0] + h[-1]), jnp.inf)


def _gradient_step_from(ev: PolicyEvaluation, B, R, K):
    h_max = jnp.linalg.eigvalsh(R + B.T @ _finite(ev, ev.P) @ B)[-1]
    s_max = jnp.linalg.eigvalsh(_finite(ev, ev.Sigma))[-1]
    return jnp.where(ev.stable, 0.5 / (h_max * s_max), jnp.inf)


def _from_evaluation(rule):
    def attach(fn):
        fn.from_evaluation = rule
        return fn
    return attach


@_from_evaluation(_policy_gradient_from)
@_door
def policy_gradient(A, B, Q, R, K, sigma0) -> jax.Array:
    """Exact ∇C(K) = 2 E_K Σ_K (Fazel et al. 2018, Lemma 1, for u = K x).

    Convention u = K x. Fazel et al. use u = −Kx, giving 2[(R + BᵀPB)K − BᵀPA]Σ_K; substituting
    K → −K (C(K) = C_F(−K), so ∇C(K) = −∇C_F(−K)) gives E_K = (R + BᵀP_K B)K + BᵀP_K A.
    Returns ``[m, n]``; unstable K: ValueError (concrete) or +inf (traced).
    """
    return _policy_gradient_from(evaluate_policy(A, B, Q, R, K, sigma0), B, R, K)


@_from_evaluation(_natural_gradient_from)
@_door
def natural_policy_gradient(A, B, Q, R, K, sigma0) -> jax.Array:
    """Natural gradient ∇C(K) Σ_K⁻¹ = 2 E_K (Fazel et al. 2018; u = K x).

    Convention u = K x. Update K ← K − η · this (``natural_step_size``, or Fazel et al.'s
    constant ``fazel_natural_step_size``). Returns ``[m, n]``; unstable K: ValueError / +inf.
    """
    return _natural_gradient_from(evaluate_policy(A, B, Q, R, K, sigma0), B, R, K)


@_from_evaluation(_gauss_newton_from)
@_door
def gauss_newton_step(A, B, Q, R, K, sigma0) -> jax.Array:
    """Gauss–Newton direction (R + BᵀP_K B)⁻¹ E_K (Fazel et al. 2018, ½ absorbed; u = K x).

    Convention u = K x. This is ½ (R + BᵀPB)⁻¹ ∇C(K) Σ_K⁻¹, so K − 1·(this) is Fazel et al.'s
    Gauss–Newton update with η = ½ and equals one policy-iteration step (Hewer 1971):
    K − (R+BᵀPB)⁻¹[(R+BᵀPB)K + BᵀPA] = −(R + BᵀP_K B)⁻¹BᵀP_K A (greedy w.r.t. P_K).
    Returns ``[m, n]``; unstable K: ValueError / +inf.
    """
    return _gauss_newton_from(evaluate_policy(A, B, Q, R, K, sigma0), B, R, K)


@_from_evaluation(_natural_step_from)
@_door
def natural_step_size(A, B, Q, R, K, sigma0) -> jax.Array:
    """Natural-gradient step η(K) = 1/(λ_min(H_K) + λ_max(H_K)), H_K = R + BᵀP_K B (u = K x).

    Near K*, K ← K − η·2E_K contracts like I − 2ηH_K, and 2/(μ + L) is the best constant step
    for curvatures in [μ, L]. It is ≤ 1/‖H_K‖, the step under which Fazel et al. (2018)
    guarantee a decrease of C (their natural-gradient descent lemma); for m = 1 it is exactly
    policy iteration. Re-evaluated at every iterate by ``optimise_policy``. Unstable K:
    ValueError / +inf as ``evaluate_policy``.
    """
    return _natural_step_from(evaluate_policy(A, B, Q, R, K, sigma0), B, R, K)


@_from_evaluation(_gradient_step_from)
@_door
def gradient_step_size(A, B, Q, R, K, sigma0) -> jax.Array:
    """Gradient-descent step η(K) = 1/(2‖R + BᵀP_K B‖ ‖Σ_K‖) (u = K x; a heuristic).

    The Gauss–Newton part of the Hessian of C is 2(R + BᵀP_K B) ⊗ Σ_K; this is half the inverse of
    its largest eigenvalue (Fazel et al.'s provable constant is a loose polynomial bound).
    Re-evaluated at every iterate by ``optimise_policy``.
    """
    return _gradient_step_from(evaluate_policy(A, B, Q, R, K, sigma0), B, R, K)


@_door
def fazel_natural_step_size(A, B, Q, R, K0, sigma0) -> jax.Array:
    """Fazel et al.'s (2018, convergence theorem) constant natural-gradient step.

    η = 1/(‖R‖ + ‖B‖² C(K0)/σ_min(Σ0)), ‖·‖ the spectral norm. Convention u = K x; ``K0 [m, n]``
    is the stabilising start gain.
    """
    mu = jnp.linalg.eigvalsh(_sym(sigma0))[0]
    return 1.0 / (jnp.linalg.norm(R, 2) + jnp.linalg.norm(B, 2) ** 2
                  * policy_cost(A, B, Q, R, K0, sigma0) / mu)


def _rule(fn):
    """The (ev, B, R, K) form of a direction/step-size function (A, B, Q, R, K, Σ0) -> value."""
    return getattr(fn, "from_evaluation", None)


@_door
def optimise_policy(direction: Callable, A, B, Q, R, K0, sigma0, step_size, num_iters: int,
                    K_star):
    """Iterate K ← K − η · direction(A, B, Q, R, K, Σ0) from K0 (u = K x), tracking ‖K − K*‖/‖K*‖.

    ``direction`` is ``policy_gradient`` (gradient descent), ``natural_policy_gradient`` or
    ``gauss_newton_step`` (η = 1 is policy iteration), or any function of that signature.
    ``step_size`` is a number or a function of the same signature (``gradient_step_size``,
    ``natural_step_size``) evaluated at each iterate. Runs ``num_iters`` steps in one jitted
    ``lax.scan`` (``direction``, a callable ``step_size`` and ``num_iters`` are static); each
    iterate is evaluated once (``evaluate_policy``). If a step would leave the stabilising set,
    K stays at the last stabilising iterate and that error and all later ones are +inf (the step
    size was too large). K0 must be stabilising (ValueError otherwise, for concrete K0).
    Returns ``(K [m, n], rel_errors [num_iters + 1])``, errors[0] being that of K0.
    """
    _check_policy_args(A, B, Q, R, K0, sigma0)
    _check_gain(K_star, *B.shape)
    if callable(step_size):
        step_fn, step_const = step_size, 0.0
    else:
        step_fn, step_const = None, step_size
    return _optimise_policy(direction, step_fn, A, B, Q, R, K0, sigma0, step_const, num_iters,
                            K_star)


@functools.partial(jax.jit, static_argnames=("direction", "step_fn", "num_iters"))
def _optimise_policy(direction, step_fn, A, B, Q, R, K0, sigma0, step_const, num_iters, K_star):
    def rule_of(fn):
        rule = _rule(fn)
        return rule if rule is not None else (lambda ev, B_, R_, K: fn(A, B, Q, R, K, sigma0))

    d_rule = rule_of(direction)
    eta_rule = (lambda *_: step_const) if step_fn is None else rule_of(step_fn)
    scale = jnp.linalg.norm(K_star)

    def step(carry, _):
        K, ev, failed = carry
        K_new = K - eta_rule(ev, B, R, K) * d_rule(ev, B, R, K)
        ev_new = _evaluate(A, B, Q, R, jnp.where(jnp.isfinite(K_new), K_new, 0.0), sigma0)
        failed = failed | ~jnp.all(jnp.isfinite(K_new)) | ~ev_new.stable
        keep = lambda old, new: jnp.where(failed, old, new)
        K, ev = keep(K, K_new), jax.tree_util.tree_map(keep, ev, ev_new)
        return (K, ev, failed), jnp.where(failed, jnp.inf, jnp.linalg.norm(K - K_star) / scale)

    ev0 = _evaluate(A, B, Q, R, K0, sigma0)
    (K, _, _), errs = jax.lax.scan(step, (K0, ev0, ~ev0.stable), None, length=num_iters)
    return K, jnp.concatenate([(jnp.linalg.norm(K0 - K_star) / scale)[None], errs])


def iterations_to_tolerance(rel_errors, tol: float = 1e-8) -> int:
    """First iteration k with rel_errors[k] ≤ tol, or −1 if none (concrete arrays)."""
    hit = np.flatnonzero(np.asarray(rel_errors) <= tol)
    return int(hit[0]) if hit.size else -1


# ---------------------------------------------------------------------------------------------
# 4. Model-based gradient: autodiff through a simulated finite-horizon rollout (§11.3)
# ---------------------------------------------------------------------------------------------


@_door
@jax.jit
def finite_horizon_policy_cost(problem: LQRProblem, K, sigma0) -> jax.Array:
    """Exact E Σ_{t<T} x_tᵀ(Q + KᵀRK)x_t (+ x_Tᵀ Q_f x_T) for u = K x, x0 ~ (0, Σ0), w_t ~ (0, W).

    Convention u = K x. With P_0 = Q_f (or 0), P_{s+1} = Q + KᵀRK + A_KᵀP_sA_K, the cost is
    tr(P_T Σ0) + Σ_{s<T} tr(P_s W). ``K [m, n]``, ``sigma0 [n, n]``; scalar. No stability needed.
    """
    n, m = _check_problem(problem)
    _check_gain(K, n, m)
    _check_square("sigma0", sigma0, n)
    A_cl = problem.A + problem.B @ K
    S = problem.Q + K.T @ problem.R @ K
    W = _zeros_if_none(problem.W, n, K.dtype)

    def step(P, _):
        return S + A_cl.T @ P @ A_cl, jnp.trace(P @ W)

    P_T, noise = jax.lax.scan(step, _zeros_if_none(problem.Qf, n, K.dtype), None,
                              length=problem.horizon)
    return jnp.trace(P_T @ sigma0) + jnp.sum(noise)


@_door
@jax.jit
def finite_horizon_policy_gradient(problem: LQRProblem, K, sigma0) -> jax.Array:
    """Exact gradient of ``finite_horizon_policy_cost`` in K (u = K x), from the closed form

        ∇C_T(K) = 2 Σ_{t<T} [(R + BᵀP_{T−1−t}B)K + BᵀP_{T−1−t}A] Σ_t,

    Σ_0 = Σ0, Σ_{t+1} = A_K Σ_t A_Kᵀ + W (the finite-horizon analogue of Fazel et al.'s Lemma 1:
    the derivative in the gain used at time t only, summed over t). ``K [m, n]`` → ``[m, n]``.
    """
    n, m = _check_problem(problem)
    _check_gain(K, n, m)
    _check_square("sigma0", sigma0, n)
    A, B, R = problem.A, problem.B, problem.R
    A_cl = A + B @ K
    S = problem.Q + K.T @ R @ K
    W = _zeros_if_none(problem.W, n, K.dtype)

    def cost_to_go(P, _):  # P_s for s = 0..T−1
        return S + A_cl.T @ P @ A_cl, P

    _, Ps = jax.lax.scan(cost_to_go, _zeros_if_none(problem.Qf, n, K.dtype), None,
                         length=problem.horizon)

    def forward(Sigma, P_rem):  # time t uses P_{T−1−t}: scan Ps reversed
        E = (R + B.T @ P_rem @ B) @ K + B.T @ P_rem @ A
        return A_cl @ Sigma @ A_cl.T + W, 2.0 * E @ Sigma

    _, terms = jax.lax.scan(forward, sigma0, Ps[::-1])
    return jnp.sum(terms, axis=0)


@_door
@jax.jit
def rollout_cost(problem: LQRProblem, K, x0, noise=None) -> jax.Array:
    """Cost of one simulated closed-loop rollout of u = K x from ``x0 [n]`` (a differentiable model).

    Convention u = K x. x_{t+1} = A x_t + B K x_t + noise_t, ``noise [T, n]`` (None ≡ 0); returns
    Σ_{t<T} x_tᵀQx_t + u_tᵀRu_t (+ x_Tᵀ Q_f x_T). ``jax.grad`` in K back-propagates through the
    dynamics (§11.3: the model-based policy gradient).
    """
    n, m = _check_problem(problem)
    _check_gain(K, n, m)
    chex.assert_shape(x0, (n,))
    noise = jnp.zeros((problem.horizon, n), x0.dtype) if noise is None else noise
    chex.assert_shape(noise, (problem.horizon, n))

    def step(x, w):
        u = K @ x
        return problem.A @ x + problem.B @ u + w, x @ problem.Q @ x + u @ problem.R @ u

    x_T, costs = jax.lax.scan(step, x0, noise)
    return jnp.sum(costs) + (0.0 if problem.Qf is None else x_T @ problem.Qf @ x_T)


@_door
@functools.partial(jax.jit, static_argnames=("num_samples",))
def rollout_policy_gradient(problem: LQRProblem, K, sigma0, key: jax.Array, num_samples: int):
    """Monte-Carlo model-based gradient: mean of ∇_K rollout_cost over reparameterised samples.

    Convention u = K x. x0 = Σ0^{1/2} ε0 and w_t = W^{1/2} ε_t with ε ~ N(0, I), so each sample is
    a deterministic, differentiable function of K; its expectation is the exact
    ``finite_horizon_policy_gradient`` and, for a long horizon (W = Q_f = None), ≈ ∇C(K).
    Returns ``(mean [m, n], standard_error [m, n])`` over ``num_samples`` rollouts.
    """
    n, m = _check_problem(problem)
    _check_gain(K, n, m)
    _check_square("sigma0", sigma0, n)
    L0 = psd_sqrt(sigma0)
    LW = None if problem.W is None else psd_sqrt(problem.W)

    def one(k):
        k0, kw = jax.random.split(k)
        x0 = L0 @ jax.random.normal(k0, (n,), K.dtype)
        w = None if LW is None else jax.random.normal(kw, (problem.horizon, n), K.dtype) @ LW.T
        return jax.grad(rollout_cost, argnums=1)(problem, K, x0, w)

    grads = jax.vmap(one)(jax.random.split(key, num_samples))
    return jnp.mean(grads, axis=0), jnp.std(grads, axis=0, ddof=1) / jnp.sqrt(num_samples)


# ---------------------------------------------------------------------------------------------
# Documented test systems (numpy float64; convert inside `with jax.enable_x64(True):`)
# ---------------------------------------------------------------------------------------------


class ExampleSystem(NamedTuple):
    """A small LQR system with x0 ~ (0, sigma0) and a stabilising start gain K0 (u = K x)."""
    name: str
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    sigma0: np.ndarray
    K0: np.ndarray


def double_integrator() -> ExampleSystem:
    """Unit-step double integrator: position/velocity x, force u.

    A = [[1, 1], [0, 1]], B = [[½], [1]], Q = I₂, R = 1, Σ0 = I₂ (open loop unstable, double
    eigenvalue 1). Start gain K0 = [[−0.5, −1]] (u = K x), for which A + BK0 has |λ| = ½.
    """
    return ExampleSystem("double_integrator", np.array([[1.0, 1.0], [0.0, 1.0]]),
                         np.array([[0.5], [1.0]]), np.eye(2), np.eye(1), np.eye(2),
                         np.array([[-0.5, -1.0]]))


def random_stable_system(seed: int = 0, n: int = 3, m: int = 2,
                         radius: float = 0.9) -> ExampleSystem:
    """A random 3×2 system with stable A: K0 = 0 is stabilising.

    ``numpy.random.default_rng(seed)``: A has i.i.d. N(0, 1) entries rescaled to spectral radius
    ``radius``; B has N(0, 1) entries; Q = I, R = I, Σ0 = I.
    """
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= radius / np.max(np.abs(np.linalg.eigvals(A)))
    B = rng.normal(size=(n, m))
    return ExampleSystem(f"random_stable_{n}x{m}_seed{seed}", A, B, np.eye(n), np.eye(m),
                         np.eye(n), np.zeros((m, n)))


# ---------------------------------------------------------------------------------------------
# 5. Exact return and policy gradient of a linear-Gaussian policy u = Kx + σε (§11.4 on LQR)
# ---------------------------------------------------------------------------------------------


def _check_gaussian_policy(problem: LQRProblem, params, sigma0):
    n, m = _check_problem(problem)
    if not isinstance(params, dict) or set(params) != {"K", "log_std"}:
        raise ValueError("params must be {'K': [m, n], 'log_std': [m]} (linear_gaussian_policy's), "
                         f"got {params if not isinstance(params, dict) else sorted(params)}")
    _check_gain(params["K"], n, m)
    if jnp.shape(params["log_std"]) != (m,):
        raise ValueError(f"log_std must be [m] = [{m}], got {jnp.shape(params['log_std'])}")
    _check_square("sigma0", sigma0, n)
    return n, m


@jax.jit
def gaussian_policy_return(problem: LQRProblem, params, sigma0, gamma=1.0) -> jax.Array:
    """Exact J(θ) = E Σ_{t<T} γᵗ r_t of u = Kx + σε, r_t = −(x_tᵀQx_t + u_tᵀRu_t), x0 ~ (0, Σ0).

    §11.4's J (its gradient is Eq. 11.4.1) on the LQR problem of Eq. 11.3.1 with noise w_t ~ (0, W),
    by the forward moment recursion Σ_{t+1} = A_K Σ_t A_Kᵀ + W + B diag σ² Bᵀ (A_K = A + BK):
    J = −Σ_{t<T} γᵗ [tr((Q + KᵀRK)Σ_t) + tr(R diag σ²)] (− γᵀ tr(Q_f Σ_T)). Convention u = K x.
    ``params = {"K": [m, n], "log_std": [m]}`` (``linear_gaussian_policy``'s), ``sigma0 [n, n]``,
    scalar ``gamma``; returns a scalar. σ = 0, γ = 1: −C_T(K) of Fazel et al. (2018).
    """
    _check_gaussian_policy(problem, params, sigma0)
    A, B, R = problem.A, problem.B, problem.R
    K, sig2 = params["K"], jnp.exp(2.0 * params["log_std"])
    n = A.shape[0]
    A_cl = A + B @ K
    S = problem.Q + K.T @ R @ K
    W_eff = _zeros_if_none(problem.W, n, K.dtype) + (B * sig2) @ B.T
    action_noise_cost = jnp.sum(jnp.diag(R) * sig2)

    def step(Sigma, t):
        cost = jnp.trace(S @ Sigma) + action_noise_cost
        return A_cl @ Sigma @ A_cl.T + W_eff, gamma ** t * cost

    Sigma_T, costs = jax.lax.scan(step, sigma0, jnp.arange(problem.horizon, dtype=sigma0.dtype))
    terminal = 0.0 if problem.Qf is None else gamma ** problem.horizon * jnp.trace(problem.Qf @ Sigma_T)
    return -(jnp.sum(costs) + terminal)


@jax.jit
def gaussian_policy_gradient(problem: LQRProblem, params, sigma0, gamma=1.0):
    """Exact ∇θ J (Eq. 11.4.1) of ``gaussian_policy_return``, θ = (K, log σ), u = Kx + σε.

    ``jax.grad`` of the closed form; the arguments of ``gaussian_policy_return``; returns a pytree
    like ``params`` (``K [m, n]``, ``log_std [m]``). Convention u = K x. At γ = 1 the K part is
    −``finite_horizon_policy_gradient`` with W + B diag σ² Bᵀ (Fazel et al. 2018, Lemma 1).
    """
    return jax.grad(gaussian_policy_return, argnums=1)(problem, params, sigma0, gamma)
