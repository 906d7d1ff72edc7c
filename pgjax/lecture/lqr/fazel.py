"""Natural-gradient and Gauss–Newton steps for u = K x (Fazel, Ge, Kakade and Mesbahi 2018), their step
sizes, and ``optimise_policy``, the iteration that uses them.

Each direction and step size is a pure function of one ``PolicyEvaluation`` (its ``from_evaluation``
attribute); the public function checks its arguments, evaluates K once and applies it, and
``optimise_policy`` evaluates each iterate once and reuses the evaluation for the direction, the
step size and the stability check. Unstable K: ValueError (concrete) or +inf (traced).
"""
from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.core import checks as ck
from pgjax.lecture.lqr import problem as pb
from pgjax.lecture.lqr.evaluation import PolicyEvaluation, evaluate
from pgjax.lecture.lqr.problem import sym as _sym


def _finite(ev: PolicyEvaluation, x):
    # A finite stand-in for the +inf fields of an unstable evaluation, so that later solves and
    # eigendecompositions stay NaN-free; the caller masks their results with ev.stable.
    return jnp.where(ev.stable, x, jnp.zeros_like(x))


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


def _apply(fn, rule, A, B, Q, R, K, sigma0):
    A, B, Q, R, K, sigma0 = pb.policy_args(fn, A, B, Q, R, K, sigma0)
    return rule(evaluate(A, B, Q, R, K, sigma0), B, R, K)


def natural_policy_gradient(A, B, Q, R, K, sigma0) -> jax.Array:
    """Natural gradient ∇C(K) Σ_K⁻¹ = 2 E_K (Fazel et al. 2018; u = K x).

    Convention u = K x. Update K ← K − η · this (``natural_step_size``, or Fazel et al.'s
    constant ``fazel_natural_step_size``). Returns ``[m, n]``; unstable K: ValueError / +inf.
    """
    return _apply("natural_policy_gradient", _natural_gradient_from, A, B, Q, R, K, sigma0)


natural_policy_gradient.from_evaluation = _natural_gradient_from


def gauss_newton_step(A, B, Q, R, K, sigma0) -> jax.Array:
    """Gauss–Newton direction (R + BᵀP_K B)⁻¹ E_K (Fazel et al. 2018, ½ absorbed; u = K x).

    Convention u = K x. This is ½ (R + BᵀPB)⁻¹ ∇C(K) Σ_K⁻¹, so K − 1·(this) is Fazel et al.'s
    Gauss–Newton update with η = ½ and equals one policy-iteration step (Hewer 1971):
    K − (R+BᵀPB)⁻¹[(R+BᵀPB)K + BᵀPA] = −(R + BᵀP_K B)⁻¹BᵀP_K A (greedy w.r.t. P_K).
    Returns ``[m, n]``; unstable K: ValueError / +inf.
    """
    return _apply("gauss_newton_step", _gauss_newton_from, A, B, Q, R, K, sigma0)


gauss_newton_step.from_evaluation = _gauss_newton_from


def natural_step_size(A, B, Q, R, K, sigma0) -> jax.Array:
    """Natural-gradient step η(K) = 1/(λ_min(H_K) + λ_max(H_K)), H_K = R + BᵀP_K B (u = K x).

    Near K*, K ← K − η·2E_K contracts like I − 2ηH_K, and 2/(μ + L) is the best constant step
    for curvatures in [μ, L]. It is ≤ 1/‖H_K‖, the step under which Fazel et al. (2018)
    guarantee a decrease of C (their natural-gradient descent lemma); for m = 1 it is exactly
    policy iteration. Re-evaluated at every iterate by ``optimise_policy``. Unstable K:
    ValueError / +inf as ``evaluate_policy``.
    """
    return _apply("natural_step_size", _natural_step_from, A, B, Q, R, K, sigma0)


natural_step_size.from_evaluation = _natural_step_from


def gradient_step_size(A, B, Q, R, K, sigma0) -> jax.Array:
    """Gradient-descent step η(K) = 1/(2‖R + BᵀP_K B‖ ‖Σ_K‖) (u = K x; a heuristic).

    The Gauss–Newton part of the Hessian of C is 2(R + BᵀP_K B) ⊗ Σ_K; this is half the inverse of
    its largest eigenvalue (Fazel et al.'s provable constant is a loose polynomial bound).
    Re-evaluated at every iterate by ``optimise_policy``.
    """
    return _apply("gradient_step_size", _gradient_step_from, A, B, Q, R, K, sigma0)


gradient_step_size.from_evaluation = _gradient_step_from


def fazel_natural_step_size(A, B, Q, R, K0, sigma0) -> jax.Array:
    """Fazel et al.'s (2018, convergence theorem) constant natural-gradient step.

    η = 1/(‖R‖ + ‖B‖² C(K0)/σ_min(Σ0)), ‖·‖ the spectral norm. Convention u = K x; ``K0 [m, n]``
    is the stabilising start gain.
    """
    A, B, Q, R, K0, sigma0 = pb.policy_args("fazel_natural_step_size", A, B, Q, R, K0, sigma0, "K0")
    mu = jnp.linalg.eigvalsh(_sym(sigma0))[0]
    return 1.0 / (jnp.linalg.norm(R, 2) + jnp.linalg.norm(B, 2) ** 2
                  * evaluate(A, B, Q, R, K0, sigma0).cost / mu)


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
    fn = "optimise_policy"
    ck.function(fn, "direction", direction, "(A, B, Q, R, K, sigma0) -> [m, n]")
    A, B, Q, R, K0, sigma0 = pb.policy_args(fn, A, B, Q, R, K0, sigma0, "K0")
    K_star = pb.gain(fn, "K_star", K_star, *A.shape[:1], B.shape[1])
    num_iters = ck.python_int(fn, "num_iters", num_iters)
    if not callable(step_size):
        ck.positive(fn, "step_size", step_size)
    if callable(step_size):
        step_fn, step_const = step_size, 0.0
    else:
        step_fn, step_const = None, step_size
    return _optimise_policy(direction, step_fn, A, B, Q, R, K0, sigma0, step_const, num_iters,
                            K_star)


@functools.partial(jax.jit, static_argnames=("direction", "step_fn", "num_iters"))
def _optimise_policy(direction, step_fn, A, B, Q, R, K0, sigma0, step_const, num_iters, K_star):
    def rule_of(f):
        rule = getattr(f, "from_evaluation", None)   # the (ev, B, R, K) form of a pgjax direction
        return rule if rule is not None else (lambda ev, B_, R_, K: f(A, B, Q, R, K, sigma0))

    d_rule = rule_of(direction)
    eta_rule = (lambda *_: step_const) if step_fn is None else rule_of(step_fn)
    scale = jnp.linalg.norm(K_star)

    def step(carry, _):
        K, ev, failed = carry
        K_new = K - eta_rule(ev, B, R, K) * d_rule(ev, B, R, K)
        ev_new = evaluate(A, B, Q, R, jnp.where(jnp.isfinite(K_new), K_new, 0.0), sigma0)
        failed = failed | ~jnp.all(jnp.isfinite(K_new)) | ~ev_new.stable
        keep = lambda old, new: jnp.where(failed, old, new)
        K, ev = keep(K, K_new), jax.tree_util.tree_map(keep, ev, ev_new)
        return (K, ev, failed), jnp.where(failed, jnp.inf, jnp.linalg.norm(K - K_star) / scale)

    ev0 = evaluate(A, B, Q, R, K0, sigma0)
    (K, _, _), errs = jax.lax.scan(step, (K0, ev0, ~ev0.stable), None, length=num_iters)
    return K, jnp.concatenate([(jnp.linalg.norm(K0 - K_star) / scale)[None], errs])


def iterations_to_tolerance(rel_errors, tol: float = 1e-8) -> int:
    """First iteration k with rel_errors[k] ≤ tol, or −1 if none (concrete arrays)."""
    hit = np.flatnonzero(np.asarray(rel_errors) <= tol)
    return int(hit[0]) if hit.size else -1
