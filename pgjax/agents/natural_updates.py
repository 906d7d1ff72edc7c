"""Natural-gradient optimisers for ``pgjax.agents.train`` (§11.10; NPG, Eq. 11.10.12; TRPO, Schulman et al. 2015).

The natural steps are optax transformations with their own state, so the training loop sees one
optimiser: the policy subtree gets a natural-gradient transform, the critic keeps
``default_optimizer`` (clip + Adam at ``hp.lr``), combined by ``optax.partition`` (``with_critic``).
The loop's ordinary ``gradient_update`` can step both at once; the ``npg`` and ``trpo`` methods use
``natural_update`` instead — one policy step per rollout, then the critic's own minibatch steps.
What a transform needs from the batch comes as *extra args* of
``update(grads, state, params, **extra_args)``, built once per step by an ``optimizer_args``
function ``(policy, params, traj, extras, hp) -> dict`` (``TrainConfig.optimizer_args``):

================================  =========================================  ======================================
transform (policy subtree)        step                                       extra args
================================  =========================================  ======================================
``natural_policy_gradient``       CG on the damped Gauss–Newton KL-Fisher,    ``fvp``, ``kl``
                                  ½Δθᵀ(F+δI)Δθ = max_kl
``trust_region_policy_gradient``  that step + backtracking line search on     ``fvp``, ``kl``, ``surrogate``
                                  surrogate and measured KL (``trpo_step``)
``empirical_natural_gradient``    running-average empirical Fisher G̃          ``scores``, ``kl``
                                  (Eq. 11.10.11), x = (G̃+δI)⁻¹g, then a
                                  step rule: ``kl_normalised`` or ``lagrange``
================================  =========================================  ======================================

Training-loop wiring (``TrainConfig(optimizer=..., optimizer_args=...)``): ``npg_optimizer`` /
``trpo_optimizer`` with ``natural_optimizer_args``; ``empirical_npg_optimizer`` with
``empirical_npg_optimizer_args``. The optimiser factories have the ``(hp, total_updates, anneal_lr)``
signature of ``pgjax.agents.train.default_optimizer``.

The gradient the transforms receive is the objective's (any estimator: REINFORCE weights, GAE, ...);
as for every optax transform it is the gradient of a loss to minimise, so ∇J = −grads. TRPO's
line-search surrogate (1/N) Σ π_θ/π_old · Â needs advantages from the objective's ``prepare``
(``gae``, ``actor_critic``, ``ppo``).

Metrics: optax updates cannot return aux, so each transform keeps its last step's diagnostics in
its state (a ``metrics`` dict: ``kl`` — the measured mean KL(π_old‖π_new) over the batch's states —,
``step_norm``; TRPO adds ``accepted`` and ``step_fraction``), and ``pgjax.agents.train.optimizer_metrics``
copies every such dict into the iteration's metrics.

KL convention: the ½ of TRPO App. C (the lecture's Eq. 11.10.9 omits it; ``pgjax.core.natural``). The
step is normalised on the damped quadratic ½Δθᵀ(F+δI)Δθ = max_kl, so with δ > 0 its undamped
quadratic KL ½ΔθᵀFΔθ is below max_kl; the realised KL (``metrics["kl"]``) follows it to second order.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from pgjax.core import checks as ck
from pgjax.core import natural
from pgjax.agents.objectives import discount_weights, log_probs
from pgjax.agents.train import HParams, default_optimizer, minibatch_epochs, objective_step

StepRule = Callable[[jax.Array, jax.Array], jax.Array]
"""``(g, x) -> Δθ`` on flat vectors: g = ∇̃J, x = (G̃ + δI)⁻¹ g."""

DENSE_FISHER_MAX_PARAMS = 4096
"""Largest policy (number of parameters P) ``empirical_natural_gradient`` accepts: its state is a
dense P×P matrix (64 MiB in float32 at the bound) and each step a P³ solve."""


class NaturalState(NamedTuple):
    """State of the stateless-in-maths NPG / TRPO transforms: the last step's diagnostics."""
    metrics: dict


class EmpiricalFisherState(NamedTuple):
    """``fisher`` [P, P]: the running average G̃ over ``ravel_pytree(policy params)``; ``count``: batches
    folded in so far; ``metrics``: the last step's diagnostics."""
    fisher: jax.Array
    count: jax.Array
    metrics: dict


def _dtype(params):
    return jnp.result_type(*jax.tree.leaves(params))


def _metrics(params, **names):
    dt = _dtype(params)
    return {k: jnp.asarray(v).astype(dt) for k, v in names.items()}


def _ascent(grads):
    return jax.tree.map(jnp.negative, grads)


def _require(name, value, transform):
    """A TypeError worded ``"{transform}.update: {name} must be …, got None"`` for a missing argument."""
    if value is None and name == "params":
        raise TypeError(f"{transform}.update: params must be passed (the KL and the step are taken at "
                        "them), got None")
    if value is None:
        raise TypeError(f"{transform}.update: {name} must be passed as an extra arg (natural_optimizer_args / "
                        "empirical_npg_optimizer_args in pgjax.agents.natural_updates build it), got None")


# ----------------------------------------------------------------------------- transforms (policy pytree)

def natural_policy_gradient(max_kl, cg_iters: int = 10) -> optax.GradientTransformationExtraArgs:
    """NPG (Eq. 11.10.12, KL-normalised): Δθ = sqrt(2ε/gᵀx)·x, x ≈ (F+δI)⁻¹g by ``cg_iters`` CG steps.

    ``update(grads, state, params, *, fvp, kl)``: ``grads`` = ∇ of the loss (g = −grads);
    ``fvp(v) = (F+δI)v`` on pytrees like ``params`` (damping lives in the product); ``kl(θ)`` the
    measured mean KL from the batch's policy, reported as ``metrics["kl"]``. ``max_kl`` = ε may be
    traced. State: ``NaturalState`` (metrics only).
    """
    def init(params):
        return NaturalState(_metrics(params, kl=0.0, step_norm=0.0))

    def update(grads, state, params=None, *, fvp=None, kl=None, **_):
        for name, v in (("params", params), ("fvp", fvp), ("kl", kl)):
            _require(name, v, "natural_policy_gradient")
        step = natural.trust_region_step(_ascent(grads), fvp, max_kl, cg_iters)
        new = optax.apply_updates(params, step)
        return step, NaturalState(_metrics(params, kl=kl(new), step_norm=optax.tree.norm(step)))

    return optax.GradientTransformationExtraArgs(init, update)


def trust_region_policy_gradient(max_kl, cg_iters: int = 10, backtrack_coef: float = 0.8,
                                 backtrack_iters: int = 10) -> optax.GradientTransformationExtraArgs:
    """TRPO: the natural step of ``natural_policy_gradient``, then ``pgjax.core.natural.trpo_step``'s
    backtracking line search (fractions coef^k; first with surrogate improvement > 0 and measured
    KL ≤ max_kl, else no step).

    ``update(grads, state, params, *, fvp, kl, surrogate)``: ``surrogate(θ)`` the importance-weighted
    objective to maximise. Metrics: ``kl`` (0 when every fraction was rejected), ``accepted``,
    ``step_fraction``, ``step_norm``.
    """
    def init(params):
        return NaturalState(_metrics(params, kl=0.0, accepted=0.0, step_fraction=0.0, step_norm=0.0))

    def update(grads, state, params=None, *, fvp=None, kl=None, surrogate=None, **_):
        for name, v in (("params", params), ("fvp", fvp), ("kl", kl), ("surrogate", surrogate)):
            _require(name, v, "trust_region_policy_gradient")
        new, info = natural.trpo_step(surrogate, kl, params, _ascent(grads), fvp, max_kl, cg_iters,
                                      backtrack_coef, backtrack_iters)
        step = jax.tree.map(lambda n, p: n - p, new, params)
        return step, NaturalState(_metrics(
            params, kl=jnp.where(info.accepted, info.kl, 0.0), accepted=info.accepted,
            step_fraction=info.fraction, step_norm=optax.tree.norm(step)))

    return optax.GradientTransformationExtraArgs(init, update)


def kl_normalised(max_kl) -> StepRule:
    """Δθ = sqrt(2ε / gᵀx)·x: the multiplier λ of Eq. 11.10.12 chosen per step so that the quadratic
    KL ½Δθᵀ(G̃+δI)Δθ = ε (footnote 20; gᵀx = xᵀ(G̃+δI)x). A zero step when gᵀx is not positive."""
    def rule(g, x):
        gx = jnp.vdot(g, x)
        ok = gx > 1e3 * jnp.finfo(gx.dtype).tiny
        return jnp.where(ok, jnp.sqrt(2.0 * max_kl / jnp.where(ok, gx, 1.0)), 0.0) * x
    return rule


def lagrange(lam) -> StepRule:
    """Δθ = x / 2λ = (1/2λ) G̃⁻¹∇̃J with a fixed multiplier λ (Eq. 11.10.12 as written)."""
    return lambda g, x: x / (2.0 * lam)


def empirical_natural_gradient(beta, damping, step: StepRule,
                               max_params: int = DENSE_FISHER_MAX_PARAMS) -> optax.GradientTransformationExtraArgs:
    """The lecture's NPG: a running-average empirical Fisher held in the state, then a step rule.

    Each update folds the batch's empirical Fisher Ĝ = (1/N) Σ_i s_i s_iᵀ (s_i = ∇θ log π(a_i|s_i),
    Eq. 11.10.11) into G̃ ← (1−β) G̃ + β Ĝ — the first update sets G̃ = Ĝ (no pull towards the zero
    start; Kakade 2001's Tetris recipe) — solves x = (G̃ + δI)⁻¹ g by ``jnp.linalg.solve`` and returns
    Δθ = ``step(g, x)`` (``kl_normalised(ε)`` or ``lagrange(λ)``). G̃ is singular when a feature
    cancels in the softmax (Tetris's constant feature), so use δ > 0 there.

    ``update(grads, state, params, *, scores, kl)``: ``scores`` a pytree like ``params`` with a leading
    batch axis N on every leaf (per-sample scores); ``kl(θ)`` the measured mean KL (``metrics["kl"]``).
    Dense: G̃ is a [P, P] matrix over ``ravel_pytree(params)``; ``init`` refuses P > ``max_params``
    (for large policies use ``natural_policy_gradient``: matrix-free CG on the KL-Fisher).
    ``beta``, ``damping`` and the step rule's scalars may be traced.
    """
    def init(params):
        size = ravel_pytree(params)[0].size
        ck.value("empirical_natural_gradient.init", "params", size, lambda v: v <= max_params,
                 f"have at most max_params = {max_params} entries (the state is a dense P×P Fisher; "
                 "use natural_policy_gradient / npg_optimizer, matrix-free CG on the KL-Fisher, or raise "
                 "max_params)", lambda v: f"P = {int(v)}")
        dt = _dtype(params)
        return EmpiricalFisherState(jnp.zeros((size, size), dt), jnp.zeros((), jnp.int32),
                                    _metrics(params, kl=0.0, step_norm=0.0))

    def update(grads, state, params=None, *, scores=None, kl=None, **_):
        for name, v in (("params", params), ("scores", scores), ("kl", kl)):
            _require(name, v, "empirical_natural_gradient")
        g, unravel = ravel_pytree(_ascent(grads))
        s = jax.vmap(lambda t: ravel_pytree(t)[0])(scores)
        ck.shape("empirical_natural_gradient.update", "scores", s, (None, g.size),
                 f"laid out like params with a leading batch axis (flattened [N, {g.size}])")
        batch_fisher = (s.T @ s / s.shape[0]).astype(state.fisher.dtype)
        w = jnp.where(state.count == 0, 1.0, beta).astype(state.fisher.dtype)
        fisher = (1.0 - w) * state.fisher + w * batch_fisher
        x = jnp.linalg.solve(fisher + damping * jnp.eye(g.size, dtype=fisher.dtype), g)
        delta = unravel(step(g, x).astype(g.dtype))
        new = optax.apply_updates(params, delta)
        return delta, EmpiricalFisherState(fisher, state.count + 1, _metrics(
            params, kl=kl(new), step_norm=optax.tree.norm(delta)))

    return optax.GradientTransformationExtraArgs(init, update)


# ----------------------------------------------------------------------------- the training loop's optimisers

def on_subtree(key, inner: optax.GradientTransformation) -> optax.GradientTransformationExtraArgs:
    """Apply ``inner`` to ``updates[key]`` / ``params[key]`` of a dict of parameter groups, passing
    the other entries through (under ``optax.partition`` those are ``optax.MaskedNode``s), so a
    transform written for the policy pytree sees exactly that pytree."""
    inner = optax.with_extra_args_support(inner)

    def init(params):
        return inner.init(params[key])

    def update(updates, state, params=None, **extra_args):
        sub, state = inner.update(updates[key], state, None if params is None else params[key],
                                  **extra_args)
        return dict(updates, **{key: sub}), state

    return optax.GradientTransformationExtraArgs(init, update)


def held_when(flag: str, inner: optax.GradientTransformation) -> optax.GradientTransformationExtraArgs:
    """``inner``, except that an update called with the extra arg ``flag=True`` is a zero update that
    leaves the state as it was (the other extra args are not needed then). ``with_critic`` holds the
    policy's transform in the critic's own steps and the critic's Adam in the policy's step."""
    inner = optax.with_extra_args_support(inner)

    def update(updates, state, params=None, **extra_args):
        if extra_args.get(flag, False):
            return jax.tree.map(jnp.zeros_like, updates), state
        return inner.update(updates, state, params, **extra_args)

    return optax.GradientTransformationExtraArgs(inner.init, update)


def with_critic(policy_transform, hp: HParams, total_updates: int,
                anneal_lr: bool = False) -> optax.GradientTransformationExtraArgs:
    """One optimiser for ``{"policy": ..., "value": ...}``: ``policy_transform`` on the policy subtree,
    ``pgjax.agents.train.default_optimizer`` (clip + Adam at ``hp.lr``) on the critic, by ``optax.partition``.
    Extra args reach both (Adam ignores them); ``policy_only=True`` holds the critic and
    ``critic_only=True`` the policy (``natural_update``'s two kinds of step)."""
    return optax.partition(
        {"policy": held_when("critic_only", on_subtree("policy", policy_transform)),
         "value": held_when("policy_only", default_optimizer(hp, total_updates, anneal_lr))},
        {"policy": "policy", "value": "value"})


def natural_update(config):
    """npg / trpo's update rule: one natural step of the policy on the whole rollout, then
    ``num_epochs`` × ``num_minibatches`` Adam steps of the critic's regression on minibatches.

    The policy's step reads the Fisher, KL and surrogate of all ``[T, B]`` samples, at the critic's
    advantages from before the fit (``objective.prepare``); the critic then regresses on the same
    targets, shuffled over envs each epoch, as TRPO fits its value function apart from the policy
    step (Schulman et al. 2015, §8; Schulman et al. 2016, §6.1). With 1 × 1 it is the single
    combined step of ``pgjax.agents.train.gradient_update``. Needs an optimiser built by ``with_critic``
    and ``config.optimizer_args``."""
    obj, policy = config.objective, config.policy
    E, M = config.num_epochs, config.num_minibatches
    policy_step = objective_step(obj, policy, config.optimizer_args)

    def update(params, opt_state, traj, hp, key, optimizer):
        extras = obj.prepare(policy, params, traj, hp)
        params, opt_state, metrics = policy_step(params, opt_state, traj, extras, hp, optimizer,
                                                 policy_only=True)

        def critic_step(carry, batch):
            params, opt_state = carry
            tr, ex = batch
            value_grad = jax.grad(lambda v: obj.loss(policy, dict(params, value=v), tr, ex, hp)[0])
            # zeros for the policy: held_when("critic_only") ignores them, and another optimiser would not move it
            g = dict(jax.tree.map(jnp.zeros_like, params), value=value_grad(params["value"]))
            updates, opt_state = optimizer.update(g, opt_state, params, critic_only=True)
            return (optax.apply_updates(params, updates), opt_state), None

        if E == 1 and M == 1:
            params, opt_state = critic_step((params, opt_state), (traj, extras))[0]
        else:
            (params, opt_state), _ = minibatch_epochs(critic_step, (params, opt_state), (traj, extras),
                                                      key, E, M)
        return params, opt_state, metrics

    return update


def npg_optimizer(hp: HParams, total_updates: int, anneal_lr: bool = False):
    """``natural_policy_gradient(hp.max_kl)`` on the policy (+ Adam on the critic); extra args from
    ``natural_optimizer_args`` (damping ``hp.damping`` is in its FVP)."""
    return with_critic(natural_policy_gradient(hp.max_kl), hp, total_updates, anneal_lr)


def trpo_optimizer(hp: HParams, total_updates: int, anneal_lr: bool = False):
    """``trust_region_policy_gradient(hp.max_kl)`` on the policy (+ Adam on the critic); extra args
    from ``natural_optimizer_args`` (the objective must give advantages)."""
    return with_critic(trust_region_policy_gradient(hp.max_kl), hp, total_updates, anneal_lr)


def kl_step(hp: HParams) -> StepRule:
    """``kl_normalised(hp.max_kl)``: the empirical NPG step scaled to a quadratic KL of max_kl."""
    return kl_normalised(hp.max_kl)


def lambda_step(hp: HParams) -> StepRule:
    """``lagrange(hp.npg_lambda)``: the empirical NPG step Δθ = (1/2λ) G̃⁻¹∇̃J (Eq. 11.10.12)."""
    return lagrange(hp.npg_lambda)


def empirical_npg_optimizer(hp: HParams, total_updates: int, anneal_lr: bool = False, *,
                            step: Callable[[HParams], StepRule] = kl_step):
    """The lecture's NPG, ``empirical_natural_gradient(hp.fisher_beta, hp.damping, step(hp))``, on the
    policy (+ Adam on the critic); extra args from ``empirical_npg_optimizer_args``. ``step`` picks
    the step rule from the hyperparameters: ``kl_step`` (default, KL-normalised to ``hp.max_kl``) or
    ``lambda_step`` (fixed ``hp.npg_lambda``), e.g. ``functools.partial(empirical_npg_optimizer,
    step=lambda_step)``."""
    return with_critic(empirical_natural_gradient(hp.fisher_beta, hp.damping, step(hp)),
                       hp, total_updates, anneal_lr)


def _flat(tree):
    """[T, B, ...] leaves -> [T·B, ...]."""
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), tree)


def natural_optimizer_args(policy, params, traj, extras, hp) -> dict:
    """Extra args of ``npg_optimizer`` / ``trpo_optimizer`` for one batch, at the current params:

    ``fvp`` — ``gauss_newton_kl_fvp`` over the batch's states with damping ``hp.damping`` (the Hessian
    of the mean KL, actions integrated out exactly; ~1.7× cheaper than ``kl_fvp``); ``kl`` —
    ``mean_kl`` over those states; ``surrogate`` — (1/N) Σ exp(log π_θ − log π_old) γ^(t·w) Â, only
    when ``extras`` holds ``"advantages"`` (π_old = ``traj.log_prob``; γ^(t·w) the step weights of
    ``objectives.discount_weights``, so the line search scores the objective the step ascends).
    """
    theta, obs = params["policy"], _flat(traj.obs)
    args = {"fvp": natural.gauss_newton_kl_fvp(policy.dist, theta, obs, damping=hp.damping),
            "kl": natural.mean_kl(policy.dist, theta, obs)}
    if "advantages" in extras:
        adv = (extras["advantages"] * discount_weights(traj, hp)).reshape(-1)
        old_lp = traj.log_prob.reshape(-1)

        def surrogate(p):
            lp = log_probs(policy, dict(params, policy=p), traj).reshape(-1)
            return jnp.mean(jnp.exp(lp - old_lp) * adv)
        args["surrogate"] = surrogate
    return args


def empirical_npg_optimizer_args(policy, params, traj, extras, hp) -> dict:
    """Extra args of ``empirical_npg_optimizer``: ``scores`` — ∇θ log π(a|s) of every sample of the
    batch (a pytree like ``params["policy"]`` with a leading [T·B] axis) — and ``kl`` (``mean_kl``)."""
    theta, obs = params["policy"], _flat(traj.obs)
    scores = jax.vmap(jax.grad(policy.log_prob), in_axes=(None, 0, 0))(theta, obs, _flat(traj.action))
    return {"scores": scores, "kl": natural.mean_kl(policy.dist, theta, obs)}


__all__ = [
    "DENSE_FISHER_MAX_PARAMS",
    "EmpiricalFisherState",
    "NaturalState",
    "StepRule",
    "empirical_natural_gradient",
    "empirical_npg_optimizer",
    "empirical_npg_optimizer_args",
    "kl_normalised",
    "kl_step",
    "lagrange",
    "lambda_step",
    "natural_optimizer_args",
    "natural_policy_gradient",
    "npg_optimizer",
    "on_subtree",
    "trpo_optimizer",
    "trust_region_policy_gradient",
    "with_critic",
]
