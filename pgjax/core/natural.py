"""Natural policy gradient (§11.9–11.10): Fisher-vector products, CG, trust-region steps and TRPO.

Everything acts on parameter pytrees (dicts, lists of layers, ...) and never builds the Fisher
matrix unless asked to (the ``explicit_*`` functions, meant for small P and for tests):

- ``empirical_fvp``: F v with F = (1/N) Σ_i s_i s_iᵀ, s_i = ∇θ log π(a_i|s_i) (Eq. 11.10.11),
  computed as (1/N) Jᵀ(J v) from a forward-mode (J v) and a reverse-mode (Jᵀ u) pass.
- ``kl_fvp``: H v with H the Hessian of the mean KL(π_old ‖ π_θ) at θ = θ_old. H is the expected
  Fisher of Eq. 11.10.10 over the sampled states (actions integrated out exactly), computed by
  forward-over-reverse differentiation (Pearlmutter 1994; Schulman et al. 2015, App. C).
  ``gauss_newton_kl_fvp`` gives the same product as Jᵀ M J v through the distribution parameters,
  at about the cost of ``empirical_fvp`` (see benchmarks/fisher.py).
- ``natural_gradient``: truncated conjugate gradient for F x = g (the lecture's "iterative methods
  ... and terminate early", Eq. 11.10.12); ``pinv_natural_gradient`` for a singular F (duplicated
  features, §11.10, G = [[1, 1], [1, 1]]).
- ``trust_region_step`` / ``trpo_step``: step-size chosen from a KL budget ε (footnote 20).

KL convention (lecture erratum). §11.10 (Eq. 11.10.9) writes KL(p_θ ‖ p_{θ+Δθ}) ≈ ΔθᵀGΔθ. The
second-order Taylor expansion of the KL is ½ΔθᵀGΔθ (the KL and its gradient vanish at Δθ = 0 and
its Hessian is G; Schulman et al. 2015, App. C). This module uses the ½ convention throughout:
``trust_region_step`` returns Δθ = sqrt(2ε / gᵀx)·x with x ≈ F⁻¹g, so that ½ΔθᵀFΔθ = ε.

Sign convention: ``grad`` is ∇θ J of an objective to MAXIMISE, and the update functions ascend.

Arguments are checked at the door (``pgjax.core.checks``): pytree layouts, float leaves (an integer
``grad`` is a TypeError), a finite ``grad`` and positive ``max_kl``/``step_size`` when concrete.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree
from jax.scipy.sparse.linalg import cg

from pgjax.core import checks as ck

Params = Any
Fvp = Callable[[Params], Params]

_NEG = -1e30  # the masked-logit value of pgjax.core.policies.gibbs; -inf is clamped up to it


# ----------------------------------------------------------------------------- pytree helpers

def _tree_vdot(a, b) -> jax.Array:
    """Σ over leaves of ⟨a_leaf, b_leaf⟩ (the Euclidean inner product of two pytrees)."""
    return sum(jnp.vdot(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def _tree_axpy(alpha, x, y):
    """y + alpha · x on pytrees."""
    return jax.tree.map(lambda xi, yi: yi + alpha * xi, x, y)


def _check_grad(fn: str, grad, params=None) -> None:
    """``grad``: float leaves (an integer gradient is a TypeError), laid out like ``params`` if given,
    and finite when concrete (CG on a NaN gradient silently returns zeros)."""
    ck.float_tree(fn, "grad", grad, finite=True)
    if params is not None:
        ck.same_structure(fn, "grad", grad, params)


# ----------------------------------------------------------------------------- KL divergences

def categorical_kl(logits_p: jax.Array, logits_q: jax.Array) -> jax.Array:
    """KL(p ‖ q) = Σ_a p(a) (log p(a) − log q(a)) over the last axis (Eq. 11.10.8); ``[..., A]`` -> ``[...]``.

    Masked actions carry logits ≈ −1e30 (or −inf, clamped to −1e30): where p(a) = 0 the term is 0,
    and values, gradients and Hessians stay finite as long as q gives mass wherever p does.
    """
    fn = "categorical_kl"
    logits_p, logits_q = ck.floating(fn, "logits_p", logits_p), ck.floating(fn, "logits_q", logits_q)
    ck.shape(fn, "logits_p", logits_p, (..., None), "[..., A]")
    ck.same_shape(fn, logits_p=logits_p, logits_q=logits_q)
    logp = jax.nn.log_softmax(jnp.maximum(logits_p, _NEG), axis=-1)
    logq = jax.nn.log_softmax(jnp.maximum(logits_q, _NEG), axis=-1)
    p = jnp.exp(logp)
    return jnp.sum(jnp.where(p > 0, p * (logp - logq), 0.0), axis=-1)


def diag_gaussian_kl(mean_p, log_std_p, mean_q, log_std_q) -> jax.Array:
    """KL(N(μ_p, σ_p²) ‖ N(μ_q, σ_q²)) (diagonal), summed over the last axis; ``[..., m]`` -> ``[...]``.

    Σ_j log σ_q/σ_p + (σ_p² + (μ_p − μ_q)²) / (2σ_q²) − ½.
    """
    fn = "diag_gaussian_kl"
    mean_p, log_std_p, mean_q, log_std_q = (
        ck.floating(fn, k, v) for k, v in (("mean_p", mean_p), ("log_std_p", log_std_p),
                                           ("mean_q", mean_q), ("log_std_q", log_std_q)))
    ck.same_shape(fn, mean_p=mean_p, mean_q=mean_q)
    ck.same_shape(fn, log_std_p=log_std_p, log_std_q=log_std_q)
    ck.shape(fn, "mean_p", mean_p, (..., None), "[..., m]")
    var_ratio = jnp.exp(2.0 * (log_std_p - log_std_q))
    mahal = jnp.square(mean_p - mean_q) * jnp.exp(-2.0 * log_std_q)
    return jnp.sum(log_std_q - log_std_p + 0.5 * (var_ratio + mahal - 1.0), axis=-1)


def _dist_kl(dist_p, dist_q) -> jax.Array:
    """KL between two distribution parameter sets: logits arrays, or ``(mean, log_std)`` tuples."""
    if isinstance(dist_p, tuple):
        return diag_gaussian_kl(*dist_p, *dist_q)
    return categorical_kl(dist_p, dist_q)


def _check_dist_inputs(fn: str, dist_fn, params, obs) -> int:
    """Validate ``dist_fn``, params, the batch axis of ``obs`` and the per-sample ``dist_fn`` output
    (logits ``[A]`` or ``(mean [m], log_std [m])``); returns N."""
    ck.function(fn, "dist_fn", dist_fn)
    ck.float_tree(fn, "params", params)
    n = ck.batch_size(fn, obs=obs)
    out = jax.eval_shape(dist_fn, params, jax.tree.map(lambda x: x[0], obs))
    shapes = [getattr(d, "shape", d) for d in (out if isinstance(out, tuple) else (out,))]
    gaussian = isinstance(out, tuple) and len(shapes) == 2 and shapes[0] == shapes[1] and len(shapes[0]) == 1
    if not (gaussian or (not isinstance(out, tuple) and len(shapes[0]) == 1)):
        raise ValueError(f"{fn}: dist_fn must return logits [A] (categorical/Gibbs) or a tuple "
                         f"(mean [m], log_std [m]) for one observation, got shapes {shapes}")
    return n


def mean_kl(dist_fn: Callable, old_params: Params, obs) -> Callable[[Params], jax.Array]:
    """θ ↦ (1/N) Σ_i KL(π_old(·|s_i) ‖ π_θ(·|s_i)), the old policy held fixed (stop-gradient).

    ``dist_fn(params, obs_i)`` gives logits ``[A]`` or ``(mean [m], log_std [m])``; ``obs`` leaves are
    ``[N, ...]``. This is the measured KL that TRPO constrains (Schulman et al. 2015, Eq. 12).
    """
    _check_dist_inputs("mean_kl", dist_fn, old_params, obs)
    batched = jax.vmap(dist_fn, in_axes=(None, 0))
    old = jax.lax.stop_gradient(batched(old_params, obs))

    def kl(params):
        return jnp.mean(jax.vmap(_dist_kl)(old, batched(params, obs)))
    return kl


# ----------------------------------------------------------------------------- Fisher-vector products

def _damped(fn: str, fvp: Fvp, params: Params, damping) -> Fvp:
    """Wrap a raw product with the structure check of ``v`` and Tikhonov damping (F + δI) v."""
    ck.positive(fn, "damping", damping, strict=False)

    def damped_fvp(v):
        ck.same_structure(fn, "v", v, params)
        fv = fvp(v)
        return jax.tree.map(lambda a, b: a + damping * b, fv, v)
    return damped_fvp


def empirical_fvp(log_prob_fn: Callable, params: Params, obs, actions, damping=0.0) -> Fvp:
    """v ↦ (F + δI) v with the empirical Fisher F = (1/N) Σ_i s_i s_iᵀ (Eq. 11.10.11), matrix-free.

    ``log_prob_fn(params, obs_i, action_i)`` is one sample's log π(a_i|s_i) (a scalar); ``obs`` (a
    pytree, e.g. ``{"features": [N, A, d], "mask": [N, A]}``) and ``actions`` (``[N]`` or ``[N, m]``)
    carry a leading batch axis. With ℓ(θ) = [log π(a_i|s_i)]_i ∈ R^N and J = ∂ℓ/∂θ, F v = (1/N) Jᵀ(J v):
    J v by forward mode (``jax.linearize``, i.e. ``jax.jvp`` with its primal pass done once) and Jᵀu by
    ``jax.vjp``; neither J nor F is formed. ``v`` must be laid out like ``params``.
    (Amari 1998; Kakade 2001; Bagnell & Schneider 2003.)
    """
    fn = "empirical_fvp"
    ck.function(fn, "log_prob_fn", log_prob_fn)
    ck.float_tree(fn, "params", params)
    n = ck.batch_size(fn, obs=obs, actions=actions)

    def per_sample(p):
        return jax.vmap(log_prob_fn, in_axes=(None, 0, 0))(p, obs, actions)

    out = jax.eval_shape(per_sample, params)
    if out.shape != (n,):
        raise ValueError(f"{fn}: log_prob_fn must return a scalar per sample (batched: [{n}]), "
                         f"got shape {out.shape}")
    _, jvp_fn = jax.linearize(per_sample, params)
    _, vjp_fn = jax.vjp(per_sample, params)

    def fvp(v):
        (fv,) = vjp_fn(jvp_fn(v) / n)
        return fv
    return _damped(fn, fvp, params, damping)


def kl_fvp(dist_fn: Callable, params: Params, obs, damping=0.0) -> Fvp:
    """v ↦ (H + δI) v, H = ∇²θ mean_i KL(π_old(·|s_i) ‖ π_θ(·|s_i)) at θ = θ_old = ``params``.

    H is the Fisher of Eq. 11.10.10 with the states sampled and the actions integrated out exactly
    (the second-order KL is ½ΔθᵀHΔθ, see the module docstring). Forward-over-reverse: ``jax.linearize``
    (a ``jax.jvp`` whose primal work is shared across calls) of ``jax.grad`` of the mean KL.
    ``dist_fn(params, obs_i)`` returns logits ``[A]`` (masked entries −1e30 allowed) or
    ``(mean [m], log_std [m])``; ``obs`` leaves are ``[N, ...]``. (Schulman et al. 2015, App. C.)
    """
    _check_dist_inputs("kl_fvp", dist_fn, params, obs)
    kl = mean_kl(dist_fn, params, obs)
    _, hvp = jax.linearize(jax.grad(kl), params)
    return _damped("kl_fvp", hvp, params, damping)


def gauss_newton_kl_fvp(dist_fn: Callable, params: Params, obs, damping=0.0) -> Fvp:
    """The same product as ``kl_fvp``, as (1/N) Σ_i J_iᵀ M_i J_i v: cheaper, exact at θ = θ_old.

    J_i = ∂ dist_fn(θ, s_i)/∂θ (the distribution parameters: logits, or mean and log-std) and M_i the
    Hessian of KL(π_old ‖ ·) in those parameters (e.g. diag(p) − ppᵀ for logits). The network's own
    curvature drops out because ∂KL/∂(dist params) = 0 at π = π_old: the generalised Gauss–Newton
    matrix (Schraudolph 2002; Martens 2014). J v by ``jax.linearize``, Jᵀu by ``jax.vjp``, M u by
    forward-over-reverse on the small distribution-parameter space. Arguments as in ``kl_fvp``.
    """
    n = _check_dist_inputs("gauss_newton_kl_fvp", dist_fn, params, obs)

    def batched(p):
        return jax.vmap(dist_fn, in_axes=(None, 0))(p, obs)
    old, jvp_fn = jax.linearize(batched, params)
    _, vjp_fn = jax.vjp(batched, params)
    old = jax.lax.stop_gradient(old)

    def kl_hvp(d, t):  # M_i t for one sample, t like d
        return jax.jvp(jax.grad(lambda q: _dist_kl(d, q)), (d,), (t,))[1]

    def fvp(v):
        mu = jax.vmap(kl_hvp)(old, jvp_fn(v))
        (fv,) = vjp_fn(jax.tree.map(lambda x: x / n, mu))
        return fv
    return _damped("gauss_newton_kl_fvp", fvp, params, damping)


# ----------------------------------------------------------------------------- explicit Fisher (small P)

def explicit_empirical_fisher(log_prob_fn: Callable, params: Params, obs, actions) -> jax.Array:
    """The empirical Fisher (1/N) JᵀJ as a ``[P, P]`` matrix over ``ravel_pytree(params)`` (Eq. 11.10.11).

    J = ``jax.jacrev`` of the per-sample log-probs ``[N]`` w.r.t. the flat params ``[P]``. Only for
    small P (memory N·P + P²); argument conventions as in ``empirical_fvp``.
    """
    fn = "explicit_empirical_fisher"
    ck.function(fn, "log_prob_fn", log_prob_fn)
    ck.float_tree(fn, "params", params)
    n = ck.batch_size(fn, obs=obs, actions=actions)
    flat, unravel = ravel_pytree(params)

    def per_sample(f):
        return jax.vmap(log_prob_fn, in_axes=(None, 0, 0))(unravel(f), obs, actions)
    jac = jax.jacrev(per_sample)(flat)
    if jac.shape != (n, flat.size):
        raise ValueError(f"{fn}: log_prob_fn must return a scalar per sample; the Jacobian has shape {jac.shape}")
    return jac.T @ jac / n


def explicit_kl_fisher(dist_fn: Callable, params: Params, obs) -> jax.Array:
    """The Hessian of the mean KL at ``params`` (the expected Fisher, Eq. 11.10.10) as a ``[P, P]`` matrix.

    ``jax.hessian`` over ``ravel_pytree(params)``; argument conventions as in ``kl_fvp``.
    """
    _check_dist_inputs("explicit_kl_fisher", dist_fn, params, obs)
    flat, unravel = ravel_pytree(params)
    kl = mean_kl(dist_fn, params, obs)
    return jax.hessian(lambda f: kl(unravel(f)))(flat)


def pinv_natural_gradient(grad: Params, fisher_matrix: jax.Array, rcond: float | None = None) -> Params:
    """G⁺ ∇θJ with the Moore–Penrose pseudo-inverse (§11.10, singular G from duplicated features).

    ``grad`` is a pytree with P entries in all, ``fisher_matrix`` ``[P, P]`` symmetric PSD (the order of
    ``ravel_pytree(grad)``). Singular values below ``rcond``·σ_max are dropped (default: jnp's
    10·P·eps), so nothing moves in the null space of G. Returns a pytree like ``grad``.
    """
    fn = "pinv_natural_gradient"
    _check_grad(fn, grad)
    flat, unravel = ravel_pytree(grad)
    fisher_matrix = ck.floating(fn, "fisher_matrix", fisher_matrix)
    ck.shape(fn, "fisher_matrix", fisher_matrix, (flat.size, flat.size), "[P, P] (P = the size of grad)")
    ck.finite(fn, "fisher_matrix", fisher_matrix)
    if rcond is not None:
        ck.positive(fn, "rcond", rcond, strict=False)
    return unravel(jnp.linalg.pinv(fisher_matrix, rtol=rcond, hermitian=True) @ flat)


# ----------------------------------------------------------------------------- natural gradient, trust region

def natural_gradient(grad: Params, fvp: Fvp, cg_iters: int = 10, tol: float = 1e-10) -> Params:
    """x ≈ F⁻¹ ∇θJ by at most ``cg_iters`` conjugate-gradient steps from x = 0 (Eq. 11.10.12, truncated CG).

    ``fvp`` maps a pytree like ``grad`` to F times it (``empirical_fvp``, ``kl_fvp``, or any SPD
    operator); ``tol`` is relative to ‖grad‖ (``jax.scipy.sparse.linalg.cg``). On a singular PSD F with
    ∇J in its range, CG from 0 stays in range(F) and tends to the pseudo-inverse solution G⁺∇J.
    Note jax's ``cg`` spends one product on the initial residual (b − F·0), so ``cg_iters + 1`` FVPs.
    """
    fn = "natural_gradient"
    _check_grad(fn, grad)
    ck.function(fn, "fvp", fvp)
    ck.python_int(fn, "cg_iters", cg_iters)
    ck.positive(fn, "tol", tol, strict=False)
    return _natural_gradient(grad, fvp, cg_iters, tol)


def _natural_gradient(grad: Params, fvp: Fvp, cg_iters: int, tol: float = 1e-10) -> Params:
    x, _ = cg(fvp, grad, tol=tol, maxiter=cg_iters)
    return x


def _scale_to_kl(x: Params, gx: jax.Array, max_kl) -> Params:
    """Scale x by sqrt(2ε / gᵀx); a zero step when gᵀx is not safely positive (no NaN)."""
    tiny = jnp.finfo(jnp.result_type(gx)).tiny
    ok = gx > 1e3 * tiny
    scale = jnp.where(ok, jnp.sqrt(2.0 * max_kl / jnp.where(ok, gx, 1.0)), 0.0)
    return jax.tree.map(lambda xi: scale.astype(xi.dtype) * xi, x)


def trust_region_step(grad: Params, fvp: Fvp, max_kl, cg_iters: int = 10) -> Params:
    """Δθ = sqrt(2ε / gᵀx) x, x ≈ F⁻¹g by CG: the natural step whose second-order KL ½ΔθᵀFΔθ is ε.

    Lecture footnote 20 / Eq. 11.10.3 with λ chosen so the (½-convention, see module docstring)
    quadratic KL meets ``max_kl`` = ε. CG iterates satisfy xᵀFx = gᵀx (the residual is orthogonal to
    the Krylov space that contains x), so no extra product is needed. Returns zeros when gᵀx ≤ 0.
    (Schulman et al. 2015, App. C.)
    """
    _check_step_args("trust_region_step", grad, fvp, cg_iters)
    ck.positive("trust_region_step", "max_kl", max_kl)
    return _trust_region_step(grad, fvp, max_kl, cg_iters)


def _check_step_args(fn: str, grad, fvp, cg_iters, params=None) -> None:
    _check_grad(fn, grad, params)
    ck.function(fn, "fvp", fvp)
    ck.python_int(fn, "cg_iters", cg_iters)


def _trust_region_step(grad: Params, fvp: Fvp, max_kl, cg_iters: int) -> Params:
    x = _natural_gradient(grad, fvp, cg_iters)
    return _scale_to_kl(x, _tree_vdot(grad, x), max_kl)


class TRPOInfo(NamedTuple):
    """What ``trpo_step``'s line search did (all scalars).

    ``kl`` and ``improvement`` are measured at the accepted candidate, or at the last candidate tried
    when none was accepted (then the old params are returned and ``fraction`` is 0).
    """
    accepted: jax.Array              # bool: some fraction met both conditions
    backtracks: jax.Array            # int32: index k of the accepted fraction coef^k (-1 if none)
    fraction: jax.Array              # coef^k of the accepted step, 0.0 if none
    kl: jax.Array                    # measured mean KL(π_old ‖ π_new)
    improvement: jax.Array           # surrogate(new) − surrogate(old)
    expected_improvement: jax.Array  # gᵀΔθ of the full step (first-order prediction)


def trpo_step(surrogate_fn: Callable[[Params], jax.Array], kl_fn: Callable[[Params], jax.Array],
              params: Params, grad: Params, fvp: Fvp, max_kl=0.01, cg_iters: int = 10,
              backtrack_coef: float = 0.8, backtrack_iters: int = 10):
    """One TRPO update: the trust-region natural step, then a backtracking line search; jittable.

    Tries θ + coef^k Δθ for k = 0..``backtrack_iters``−1 (``lax.while_loop``) and keeps the first with
    surrogate improvement > 0 and measured ``kl_fn`` ≤ ``max_kl``; otherwise returns ``params``.
    ``surrogate_fn(θ)`` is the importance-weighted objective (1/N) Σ π_θ(a|s)/π_old(a|s) Â (to maximise),
    ``kl_fn(θ)`` the mean KL from the old policy (e.g. ``mean_kl``), ``grad`` = ∇ surrogate at
    ``params``. Returns ``(new_params, TRPOInfo)``. (Schulman et al. 2015, Alg. 1 and App. C.)
    """
    fn = "trpo_step"
    ck.function(fn, "surrogate_fn", surrogate_fn)
    ck.function(fn, "kl_fn", kl_fn)
    ck.float_tree(fn, "params", params)
    _check_step_args(fn, grad, fvp, cg_iters, params)
    ck.positive(fn, "max_kl", max_kl)
    ck.python_int(fn, "backtrack_iters", backtrack_iters)
    ck.unit_interval(fn, "backtrack_coef", backtrack_coef)
    ck.value(fn, "backtrack_coef", backtrack_coef, lambda v: (v > 0) & (v < 1), "be in (0, 1)")

    step = _trust_region_step(grad, fvp, max_kl, cg_iters)
    surr_old = surrogate_fn(params)
    dtype = jnp.result_type(surr_old)

    def candidate(k):
        return _tree_axpy(jnp.asarray(backtrack_coef, dtype) ** k, step, params)

    def cond(state):
        k, accepted, _, _ = state
        return jnp.logical_and(~accepted, k < backtrack_iters)

    def body(state):
        k, _, _, _ = state
        cand = candidate(k)
        improvement = surrogate_fn(cand) - surr_old
        kl = kl_fn(cand)
        accepted = jnp.logical_and(improvement > 0, kl <= max_kl)  # False on NaN
        return k + 1, accepted, kl.astype(dtype), improvement.astype(dtype)

    init = (jnp.asarray(0, jnp.int32), jnp.asarray(False), jnp.zeros((), dtype), jnp.zeros((), dtype))
    k, accepted, kl, improvement = jax.lax.while_loop(cond, body, init)
    k_acc = jnp.where(accepted, k - 1, -1)
    fraction = jnp.where(accepted, jnp.asarray(backtrack_coef, dtype) ** jnp.maximum(k_acc, 0), 0.0)
    new_params = jax.tree.map(lambda p, s: jnp.where(accepted, p + fraction.astype(p.dtype) * s, p),
                              params, step)
    info = TRPOInfo(accepted=accepted, backtracks=k_acc, fraction=fraction, kl=kl,
                    improvement=improvement, expected_improvement=_tree_vdot(grad, step))
    return new_params, info


# ----------------------------------------------------------------------------- update rules

def npg_update(params: Params, grad: Params, fvp: Fvp, step_size, cg_iters: int = 10) -> Params:
    """θ + α F⁻¹∇θJ with a fixed step size α = 1/(2λ) (Eq. 11.10.12), F⁻¹ by truncated CG; ascent."""
    ck.float_tree("npg_update", "params", params)
    _check_step_args("npg_update", grad, fvp, cg_iters, params)
    ck.positive("npg_update", "step_size", step_size)
    return _tree_axpy(step_size, _natural_gradient(grad, fvp, cg_iters), params)


def trust_region_update(params: Params, grad: Params, fvp: Fvp, max_kl, cg_iters: int = 10) -> Params:
    """θ + Δθ with Δθ = ``trust_region_step`` (second-order KL of the step = ``max_kl``); ascent."""
    ck.float_tree("trust_region_update", "params", params)
    _check_step_args("trust_region_update", grad, fvp, cg_iters, params)
    ck.positive("trust_region_update", "max_kl", max_kl)
    return _tree_axpy(1.0, _trust_region_step(grad, fvp, max_kl, cg_iters), params)


__all__ = ["categorical_kl", "diag_gaussian_kl", "mean_kl", "empirical_fvp", "kl_fvp", "gauss_newton_kl_fvp",
           "explicit_empirical_fisher", "explicit_kl_fisher", "pinv_natural_gradient",
           "natural_gradient", "trust_region_step", "TRPOInfo", "trpo_step", "npg_update",
           "trust_region_update"]
