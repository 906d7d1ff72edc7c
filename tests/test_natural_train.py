"""Tests for pgjax.agents.natural_updates: natural-gradient optax transforms inside ``pgjax.agents.train``'s
one-optimiser loop.

Every update here runs the new path: ``gradient_update`` with ``TrainConfig(optimizer=npg_optimizer |
trpo_optimizer | empirical_npg_optimizer, optimizer_args=...)`` — the transform on the policy subtree,
Adam on the critic, ``optax.partition`` — and is checked against references built independently:

(a) on pgjax's tabular MDP (4 states, 3 actions, one-hot (s, a) features: a 12-parameter Gibbs policy)
    one NPG update equals the trust-region natural step built in numpy: the KL-Fisher
    F = (1/N) Σ_i Σ_a π(a|s_i) s_{i,a} s_{i,a}ᵀ enumerated with the analytic Gibbs score,
    (F + δI) x = g by ``numpy.linalg.solve`` (pseudo-inverse when δ = 0), Δθ scaled so that
    ½Δθᵀ(F + δI)Δθ = max_kl; float64. CG (10 iterations) is exact here: g lies in range(F), which has
    at most 2 dimensions per state, so F + δI has ≤ 8 distinct eigenvalues on the Krylov space of g;
(b) TRPO: the accepted fraction is the first of 0.8^k whose exact mean KL (numpy) is ≤ max_kl and
    whose exact surrogate improves; the realised KL is ≤ max_kl and is the reported metric;
(c) the transforms equal ``pgjax.core.natural``'s ``trust_region_step`` / ``trpo_step`` called directly
    on ∇ of a surrogate (1/N) Σ π_θ/π_old · Â written here from ``policy.log_prob``, to float32
    tolerance, on the tabular MDP and on a small Gaussian MLP policy, and the critic's params equal
    one clip+Adam step on the critic's own gradient (so the critic still learns with Adam while the
    policy takes the natural step);
(d) the empirical-Fisher transform's state is the numpy running average of outer products of the
    scores (Eq. 11.10.11) and its step (1/2λ) G̃⁻¹g by ``numpy.linalg.solve`` (Eq. 11.10.12), or the
    KL-normalised step; through the training loop its scores are the analytic Gibbs scores;
(e) ``make_train`` with each natural optimiser improves the tabular MDP's exact finite-horizon J;
(f) ``experiments/natural_vs_vanilla_brax.py``'s ``arm_optimizer`` (one optimiser state for vanilla,
    NPG and TRPO arms, the method picked by ``lax.switch``) takes each method's own step.
"""
import functools
import inspect

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from experiment_scripts import load_experiment
from pgjax import envs
from pgjax.agents import natural_updates as nt
from pgjax.core import natural
from pgjax.envs import tabular
from pgjax.core.networks import value_init
from pgjax.agents.objectives import OBJECTIVES
from pgjax.core.policies import gaussian_mlp_policy, gibbs, gibbs_policy
from pgjax.agents.rollout import Trajectory
from pgjax.agents.train import (
    HParams,
    TrainConfig,
    default_optimizer,
    gradient_update,
    make_train,
    validate_hparams,
)

H = 5           # episode length (and the horizon of the exact J)
D = 12          # 4 states × 3 actions, one-hot features
NUM_ENVS, NUM_STEPS = 16, 5
HP = {"lr": 0.05, "gamma": 0.9, "lam": 0.9}

OPTIMISERS = {"npg": (nt.npg_optimizer, nt.natural_optimizer_args),
              "trpo": (nt.trpo_optimizer, nt.natural_optimizer_args),
              "empirical": (nt.empirical_npg_optimizer, nt.empirical_npg_optimizer_args)}


@functools.cache
def _env():
    """Built once, outside ``jax.enable_x64`` (its random MDP is drawn with eager float32 ops)."""
    return envs.make("tabular", episode_length=H, num_states=4, num_actions=3, seed=0)


def _cfg(method, policy=None, env=None, **kw):
    optimizer, args = OPTIMISERS[method]
    base = {"env": env, "policy": policy or gibbs_policy(D), "objective": OBJECTIVES["gae"],
                "num_envs": NUM_ENVS, "num_steps": NUM_STEPS, "num_iterations": 1, "eval_every": 1, "eval_envs": 2,
                "eval_steps": H, "optimizer": optimizer, "optimizer_args": args, "hparams": HParams(**HP)}
    base.update(kw)
    return TrainConfig(**base)


def _one_step(cfg, params, traj, hp):
    """One ``gradient_update`` step of ``cfg``'s optimiser from a fresh optimiser state."""
    opt = cfg.optimizer(hp, 1, False)
    new, state, aux = gradient_update(cfg)(params, opt.init(params), traj, hp, jax.random.PRNGKey(0), opt)
    return new, state, aux


def _theta(seed, scale=0.7):
    """Policy params: 0 (uniform, the training init) for seed 0, else N(0, scale²) entries."""
    if seed == 0:
        return np.zeros(D)
    return scale * np.random.default_rng(seed).normal(size=D)


def _batch(theta, seed):
    """A [T, B] ``Trajectory`` of the tabular MDP under the Gibbs policy at ``theta``, sampled in numpy.

    T = NUM_STEPS = H: every env runs one episode from p0, truncated by the time limit after its last
    step (what ``pgjax.agents.rollout.rollout`` records for this env, without compiling a rollout)."""
    mdp = jax.tree.map(np.asarray, _env().unwrapped.mdp)
    num_states, num_actions = mdp.r.shape
    rng = np.random.default_rng(100 + seed)
    obs = lambda s: {"features": mdp.features[s], "mask": np.ones(s.shape + (num_actions,), bool),
                     "value_features": np.eye(num_states, dtype=np.float32)[s]}
    s = rng.choice(num_states, NUM_ENVS, p=mdp.p0)
    steps = []
    for t in range(NUM_STEPS):
        p = _probs(theta, mdp.features[s])
        a = np.array([rng.choice(num_actions, p=pi) for pi in p])
        s_next = np.array([rng.choice(num_states, p=mdp.P[si, ai]) for si, ai in zip(s, a)])
        trunc = np.full(NUM_ENVS, float(t == H - 1), np.float32)
        steps.append(Trajectory(obs(s), a.astype(np.int32), mdp.r[s, a].astype(np.float32),
                                np.log(p[np.arange(NUM_ENVS), a]).astype(np.float32),
                                np.zeros(NUM_ENVS, np.float32), trunc, obs(s_next),
                                np.full(NUM_ENVS, t, np.int32)))
        s = s_next
    return jax.tree.map(lambda *xs: np.stack(xs), *steps)


def _to64(tree):
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float64) if np.issubdtype(np.asarray(x).dtype, np.floating)
                        else jnp.asarray(x), tree)


@functools.cache
def _jitted_update(method):
    """jit of (params, traj, hp) -> (new params, metrics, GAE extras) for one update of ``method``
    (hp is traced, so every parametrisation reuses the compiled program)."""
    cfg = _cfg(method)

    def run(params, traj, hp):
        new, _, aux = _one_step(cfg, params, traj, hp)
        return new, aux, cfg.objective.prepare(cfg.policy, params, traj, hp)
    return jax.jit(run)


def _one_update(method, theta, traj, seed, hp):
    """One update of ``method`` in float64 on the numpy batch ``traj`` (drawn at ``theta``).

    Returns (new policy params, metrics, flat features [N, A, d], actions [N], advantages [N]).
    Call inside ``jax.enable_x64(True)``.
    """
    policy = gibbs_policy(D)
    traj = _to64(traj)
    th = jnp.asarray(theta, jnp.float64)
    # the recorded float32 log-probs would put float32 noise into TRPO's ratios: recompute them
    lp = jax.jit(jax.vmap(jax.vmap(lambda o, a: policy.log_prob(th, o, a))))(traj.obs, traj.action)
    traj = traj._replace(log_prob=lp)
    params = {"policy": th, "value": _to64(value_init(jax.random.PRNGKey(seed), 4, (64, 64)))}
    new, aux, extras = _jitted_update(method)(params, traj, _to64(hp))
    feats = np.asarray(traj.obs["features"]).reshape(-1, 3, D)
    return (np.asarray(new["policy"]), jax.tree.map(np.asarray, aux), feats,
            np.asarray(traj.action).reshape(-1), np.asarray(extras["advantages"]).reshape(-1))


# ----------------------------------------------------------------------------- numpy references

def _probs(theta, feats):
    z = feats @ theta                                   # [N, A]
    z = z - z.max(axis=1, keepdims=True)
    p = np.exp(z)
    return p / p.sum(axis=1, keepdims=True)


@jax.jit
def _jax_scores(theta, feats):
    one = lambda f: jax.vmap(lambda a: gibbs.score(theta, f, a))(jnp.arange(f.shape[0]))
    return jax.vmap(one)(feats)


def _scores(theta, feats):
    """∇θ log π(a|s_i) for every state and action, [N, A, d], from the analytic ``gibbs.score``."""
    with jax.enable_x64(True):
        return np.asarray(_jax_scores(jnp.asarray(theta, jnp.float64), jnp.asarray(feats, jnp.float64)))


def _reference_step(theta, feats, actions, adv, max_kl, damping):
    """Trust-region natural step sqrt(2ε / gᵀx)·x, (F + δI) x = g, F the enumerated KL-Fisher."""
    s = _scores(theta, feats)                           # [N, A, d]
    p = _probs(theta, feats)                            # [N, A]
    n = len(actions)
    g = np.mean(s[np.arange(n), actions] * adv[:, None], axis=0)
    fisher = np.einsum("na,nai,naj->ij", p, s, s) / n   # E_s E_{a~π} [s sᵀ]
    fd = fisher + damping * np.eye(D)
    x = np.linalg.solve(fd, g) if damping > 0 else np.linalg.pinv(fd, hermitian=True) @ g
    return np.sqrt(2.0 * max_kl / (g @ x)) * x, fisher, g


def _mean_kl(theta_old, theta_new, feats):
    p, q = _probs(theta_old, feats), _probs(theta_new, feats)
    return float(np.mean(np.sum(p * (np.log(p) - np.log(q)), axis=1)))


def _surrogate(theta_old, theta_new, feats, actions, adv):
    n = len(actions)
    ratio = _probs(theta_new, feats)[np.arange(n), actions] / _probs(theta_old, feats)[np.arange(n), actions]
    return float(np.mean(ratio * adv))


# ----------------------------------------------------------------------------- (a) NPG

@pytest.mark.parametrize("seed, max_kl, damping", [(0, 0.01, 0.1), (1, 0.01, 0.1), (2, 0.05, 0.0)])
def test_npg_optimizer_equals_enumerated_trust_region_natural_step(seed, max_kl, damping):
    theta = _theta(seed)
    traj = _batch(theta, seed)
    with jax.enable_x64(True):
        hp = HParams(**HP, max_kl=max_kl, damping=damping)
        new, aux, feats, actions, adv = _one_update("npg", theta, traj, seed, hp)
        step, fisher, _g = _reference_step(theta, feats, actions, adv, max_kl, damping)
    # float64 and CG exact in ≤ 8 iterations (module docstring): agreement to rounding
    np.testing.assert_allclose(new - theta, step, rtol=1e-7, atol=1e-10)
    assert 0.5 * step @ (fisher + damping * np.eye(D)) @ step == pytest.approx(max_kl, rel=1e-9)
    # metrics from the transform's state: the exact mean KL of the step, ≈ its model ½ΔθᵀFΔθ
    kl = _mean_kl(theta, new, feats)
    np.testing.assert_allclose(aux["kl"], kl, rtol=1e-9)
    np.testing.assert_allclose(aux["step_norm"], np.linalg.norm(step), rtol=1e-7)
    assert kl == pytest.approx(0.5 * step @ fisher @ step, rel=0.15), "½ convention of the KL (Eq. 11.10.9)"


# ----------------------------------------------------------------------------- (b) TRPO

@pytest.mark.parametrize("seed, scale, max_kl, damping, backtracks", [
    (0, 0.0, 0.01, 0.1, False), (1, 0.7, 0.02, 0.1, False),
    # peaked policies, no damping: the exact KL of the full step exceeds its quadratic model
    # (by 1.8× and 1.3× on these two batches), so the line search has to shorten the step
    (2, 2.0, 0.5, 0.0, True), (6, 2.0, 0.5, 0.0, True)])
def test_trpo_optimizer_matches_brute_force_line_search(seed, scale, max_kl, damping, backtracks):
    theta = _theta(seed, scale)
    sig = inspect.signature(nt.trust_region_policy_gradient).parameters
    coef, iters = sig["backtrack_coef"].default, sig["backtrack_iters"].default
    traj = _batch(theta, seed)
    with jax.enable_x64(True):
        hp = HParams(**HP, max_kl=max_kl, damping=damping)
        new, aux, feats, actions, adv = _one_update("trpo", theta, traj, seed, hp)
        step, _, _ = _reference_step(theta, feats, actions, adv, max_kl, damping)
    surr_old = _surrogate(theta, theta, feats, actions, adv)
    expected = None
    for k in range(iters):  # the first fraction meeting both conditions, brute force
        cand = theta + coef ** k * step
        if _surrogate(theta, cand, feats, actions, adv) > surr_old and _mean_kl(theta, cand, feats) <= max_kl:
            expected = coef ** k
            break
    assert expected is not None, "test case should have an acceptable step"
    assert aux["accepted"] == 1.0
    np.testing.assert_allclose(aux["step_fraction"], expected, rtol=1e-12)
    np.testing.assert_allclose(new - theta, expected * step, rtol=1e-7, atol=1e-10)
    kl = _mean_kl(theta, new, feats)
    assert kl <= max_kl
    np.testing.assert_allclose(aux["kl"], kl, rtol=1e-9)
    assert _surrogate(theta, new, feats, actions, adv) > surr_old
    assert (expected < 1.0) == backtracks, (expected, _mean_kl(theta, theta + step, feats) / max_kl)


# ----------------------------------------------------------------------------- (c) core steps, critic

def _gaussian_batch(policy, theta, key, obs_size=3, T=6, B=8):
    """A random [T, B] batch for a Gaussian policy: obs ~ N(0, 1), actions sampled at ``theta``."""
    k_obs, k_next, k_act, k_rew = jax.random.split(key, 4)
    obs = jax.random.normal(k_obs, (T, B, obs_size))
    keys = jax.random.split(k_act, T * B).reshape(T, B, 2)
    act = jax.vmap(jax.vmap(lambda o, k: policy.sample(theta, o, k)))(obs, keys)
    lp = jax.vmap(jax.vmap(lambda o, a: policy.log_prob(theta, o, a)))(obs, act)
    trunc = jnp.zeros((T, B)).at[-1].set(1.0)
    return Trajectory(obs, act, jax.random.normal(k_rew, (T, B)), lp, jnp.zeros((T, B)), trunc,
                      jax.random.normal(k_next, (T, B, obs_size)), jnp.broadcast_to(jnp.arange(T)[:, None], (T, B)))


def _setups():
    """(policy, params, traj) for the tabular Gibbs policy and a small Gaussian MLP (float32)."""
    theta = _theta(1)
    tab = (gibbs_policy(D), {"policy": jnp.asarray(theta, jnp.float32),
                             "value": value_init(jax.random.PRNGKey(1), 4, (64, 64))},
           jax.tree.map(jnp.asarray, _batch(theta, 1)))
    gpol = gaussian_mlp_policy(3, 2, hidden=(8,))
    gparams = {"policy": gpol.init(jax.random.PRNGKey(2)), "value": value_init(jax.random.PRNGKey(3), 3, (8,))}
    gtraj = _gaussian_batch(gpol, gparams["policy"], jax.random.PRNGKey(4))
    return {"tabular": tab, "gaussian": (gpol, gparams, gtraj)}


def _flat(x):
    return x.reshape((-1,) + x.shape[2:])


@pytest.mark.parametrize("setup", ["tabular", "gaussian"])
def test_transforms_equal_the_core_steps_and_critic_takes_one_adam_step(setup):
    policy, params, traj = _setups()[setup]
    hp = HParams(**HP, max_kl=0.02, damping=0.1)

    @jax.jit
    def run(params, traj):
        out = {method: _one_step(_cfg(method, policy=policy), params, traj, hp) for method in ("npg", "trpo")}
        cfg = _cfg("npg", policy=policy)
        extras = cfg.objective.prepare(policy, params, traj, hp)
        # the policy's references: pgjax.core.natural on ∇ of the importance-weighted surrogate
        theta, obs, actions = params["policy"], jax.tree.map(_flat, traj.obs), _flat(traj.action)
        adv, old_lp = extras["advantages"].reshape(-1), traj.log_prob.reshape(-1)
        log_prob = jax.vmap(policy.log_prob, in_axes=(None, 0, 0))
        surrogate = lambda p: jnp.mean(jnp.exp(log_prob(p, obs, actions) - old_lp) * adv)
        fvp = natural.gauss_newton_kl_fvp(policy.dist, theta, obs, damping=hp.damping)
        kl = natural.mean_kl(policy.dist, theta, obs)
        g = jax.grad(surrogate)(theta)
        npg = optax.apply_updates(theta, natural.trust_region_step(g, fvp, hp.max_kl))
        trpo, info = natural.trpo_step(surrogate, kl, theta, g, fvp, hp.max_kl)
        refs = {"npg": (npg, {"kl": kl(npg)}),
                "trpo": (trpo, {"kl": info.kl, "accepted": info.accepted, "step_fraction": info.fraction})}
        # the critic's reference: clip + Adam on the critic's gradient alone, the policy never seen
        v_grad = jax.grad(lambda v: cfg.objective.loss(policy, dict(params, value=v), traj, extras, hp)[0])(
            params["value"])
        adam = default_optimizer(hp, 1)
        upd, _ = adam.update(v_grad, adam.init(params["value"]), params["value"])
        return out, refs, optax.apply_updates(params["value"], upd)

    out, refs, value_ref = run(params, traj)
    for method, (new, state, aux) in out.items():
        ref, ref_aux = refs[method]
        for a, b in zip(jax.tree.leaves(new["policy"]), jax.tree.leaves(ref)):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6, err_msg=method)
        for k, v in ref_aux.items():
            np.testing.assert_allclose(aux[k], v, rtol=1e-4, atol=1e-7, err_msg=(method, k))
        assert aux["kl"] > 0 and (method == "npg" or aux["accepted"] == 1.0)
        step = jax.tree.map(lambda a, b: a - b, new["policy"], params["policy"])
        assert float(optax.tree.norm(step)) > 1e-3, "the policy took a natural step"
        for a, b in zip(jax.tree.leaves(new["value"]), jax.tree.leaves(value_ref)):
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7, err_msg=f"{method}: critic ≠ one Adam step")
        assert not np.allclose(jax.tree.leaves(new["value"])[0], jax.tree.leaves(params["value"])[0])


@pytest.mark.parametrize("method", ["npg", pytest.param("trpo", marks=pytest.mark.long)])   # trpo: ≈ 13 s
# more in make test-long; npg keeps the promise of natural_update's step order in make test
def test_natural_update_takes_one_policy_step_then_the_critics_own_minibatch_steps(method):
    """``natural_update`` (the npg / trpo methods' rule). At 1 × 1 it equals ``gradient_update``'s one
    combined step. At E × M = 3 × 2 the policy is that same natural step on the whole batch (the
    critic's fit never moves it), and the critic equals E·M clip+Adam steps on its own loss, built
    here in a Python loop over the minibatches of each epoch's permutation (the keys
    ``minibatch_epochs`` draws), at the advantages and targets of the critic before the fit."""
    policy, params, traj = _setups()["gaussian"]                 # T = 6, B = 8
    hp = HParams(**HP, max_kl=0.02, damping=0.1)
    E, M, B, key = 3, 2, 8, jax.random.PRNGKey(5)

    def run(cfg):
        opt = cfg.optimizer(hp, cfg.num_epochs * cfg.num_minibatches, False)
        return nt.natural_update(cfg)(params, opt.init(params), traj, hp, key, opt)

    one = jax.jit(lambda: run(_cfg(method, policy=policy, num_envs=B)))()
    fit = jax.jit(lambda: run(_cfg(method, policy=policy, num_envs=B, num_epochs=E, num_minibatches=M)))()
    combined = jax.jit(lambda: _one_step(_cfg(method, policy=policy, num_envs=B), params, traj, hp))()
    for a, b in zip(jax.tree.leaves(one[0]), jax.tree.leaves(combined[0])):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    for k in ("kl", "step_norm"):
        np.testing.assert_allclose(one[2][k], combined[2][k], rtol=1e-5, atol=1e-8, err_msg=k)
    for a, b in zip(jax.tree.leaves(fit[0]["policy"]), jax.tree.leaves(one[0]["policy"])):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7, err_msg="the critic's fit moved the policy")
    assert float(optax.tree.norm(jax.tree.map(jnp.subtract, fit[0]["policy"], params["policy"]))) > 1e-3

    obj = OBJECTIVES["gae"]
    extras = obj.prepare(policy, params, traj, hp)
    value_loss = jax.jit(lambda v, tr, ex: obj.loss(policy, dict(params, value=v), tr, ex, hp)[0])
    adam = default_optimizer(hp, E * M)
    v, state = params["value"], adam.init(params["value"])
    for k in jax.random.split(key, E):
        perm = np.asarray(jax.random.permutation(k, B))
        for m in range(M):
            take = lambda x: x[:, perm[m * B // M:(m + 1) * B // M]]
            g = jax.grad(value_loss)(v, jax.tree.map(take, traj), jax.tree.map(take, extras))
            upd, state = adam.update(g, state, v)
            v = optax.apply_updates(v, upd)
    for a, b in zip(jax.tree.leaves(fit[0]["value"]), jax.tree.leaves(v)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6, err_msg="critic ≠ E·M Adam steps")
    assert value_loss(fit[0]["value"], traj, extras) < value_loss(one[0]["value"], traj, extras)


# ----------------------------------------------------------------------------- (d) empirical Fisher

def test_empirical_fisher_state_is_running_average_and_step_solves_it():
    """The transform alone, on a 2-leaf pytree (P = 5) and 3 batches of random scores: G̃ after each
    update equals the numpy running average (first batch: G̃ = Ĝ), the fixed-λ step equals
    (1/2λ)(G̃ + δI)⁻¹g, and the KL-normalised step has ½Δθᵀ(G̃ + δI)Δθ = ε along the same direction."""
    beta, lam, damping, eps = 0.3, 2.0, 0.05, 0.01
    rng = np.random.default_rng(0)
    params = {"a": np.zeros(3), "b": np.zeros((2,))}
    with jax.enable_x64(True):
        fixed = nt.empirical_natural_gradient(beta, damping, nt.lagrange(lam))
        normed = nt.empirical_natural_gradient(beta, damping, nt.kl_normalised(eps))
        p64 = _to64(params)
        s_fixed, s_normed = fixed.init(p64), normed.init(p64)
        g_ref = None
        for i in range(3):
            n = 40 + 10 * i
            scores = rng.normal(size=(n, 5)) * np.array([1.0, 2.0, 0.5, 1.0, 3.0])
            g = rng.normal(size=5)
            f_hat = scores.T @ scores / n
            g_ref = f_hat if i == 0 else (1 - beta) * g_ref + beta * f_hat
            args = {"scores": _to64({"a": scores[:, :3], "b": scores[:, 3:]}), "kl": lambda p: jnp.zeros(())}
            grads = _to64({"a": -g[:3], "b": -g[3:]})     # a loss gradient: ∇J = −grads
            d_fixed, s_fixed = fixed.update(grads, s_fixed, p64, **args)
            d_normed, s_normed = normed.update(grads, s_normed, p64, **args)
            np.testing.assert_allclose(s_fixed.fisher, g_ref, rtol=1e-12)
            assert int(s_fixed.count) == i + 1
            x = np.linalg.solve(g_ref + damping * np.eye(5), g)
            d1 = np.concatenate([d_fixed["a"], d_fixed["b"]])
            d2 = np.concatenate([d_normed["a"], d_normed["b"]])
            np.testing.assert_allclose(d1, x / (2 * lam), rtol=1e-10)
            np.testing.assert_allclose(0.5 * d2 @ (g_ref + damping * np.eye(5)) @ d2, eps, rtol=1e-10)
            np.testing.assert_allclose(d2 / np.linalg.norm(d2), x / np.linalg.norm(x), atol=1e-12)
            np.testing.assert_allclose(s_fixed.metrics["step_norm"], np.linalg.norm(d1), rtol=1e-10)


def test_empirical_npg_optimizer_in_the_loop_uses_the_gibbs_scores():
    """Through ``gradient_update``: G̃ after one update is (1/N) Σ s sᵀ over the batch's analytic Gibbs
    scores (numpy), and Δθ = (1/2λ)(G̃ + δI)⁻¹ g with g the GAE policy gradient (numpy)."""
    theta = _theta(1)
    traj = _batch(theta, 1)
    lam, damping = 0.25, 0.01
    with jax.enable_x64(True):
        cfg = _cfg("empirical", optimizer=functools.partial(nt.empirical_npg_optimizer, step=nt.lambda_step))
        hp = _to64(HParams(**HP, damping=damping, npg_lambda=lam))
        params = {"policy": jnp.asarray(theta), "value": _to64(value_init(jax.random.PRNGKey(1), 4, (64, 64)))}
        t64 = _to64(traj)
        new, state, aux = jax.jit(lambda p, t: _one_step(cfg, p, t, hp))(params, t64)
        adv = np.asarray(cfg.objective.prepare(cfg.policy, params, t64, hp)["advantages"]).reshape(-1)
    feats = np.asarray(traj.obs["features"]).reshape(-1, 3, D)
    actions = np.asarray(traj.action).reshape(-1)
    s = _scores(theta, feats)[np.arange(len(actions)), actions]        # [N, d]
    fisher = s.T @ s / len(actions)
    g = np.mean(s * adv[:, None], axis=0)
    (inner,) = [n for n in jax.tree.leaves(state, is_leaf=lambda n: isinstance(n, nt.EmpiricalFisherState))
                if isinstance(n, nt.EmpiricalFisherState)]
    np.testing.assert_allclose(inner.fisher, fisher, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(new["policy"]) - theta,
                               np.linalg.solve(fisher + damping * np.eye(D), g) / (2 * lam), rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(aux["kl"], _mean_kl(theta, np.asarray(new["policy"]), feats), rtol=1e-9)


def test_dense_fisher_size_bound_and_missing_extra_args_are_clear_errors():
    tx = nt.empirical_natural_gradient(0.2, 1e-3, nt.lagrange(1.0), max_params=10)
    with pytest.raises(ValueError, match=r"empirical_natural_gradient.init: params must have at most "
                                         r"max_params = 10 entries \(the state is a dense P×P Fisher.*"
                                         r"npg_optimizer.*got P = 11"):
        tx.init({"w": jnp.zeros(11)})
    tx = nt.natural_policy_gradient(0.01)
    with pytest.raises(TypeError, match="natural_policy_gradient.update: fvp must be passed .*natural_optimizer_args"):
        tx.update(jnp.zeros(3), tx.init(jnp.zeros(3)), jnp.zeros(3))
    for bad in ({"fisher_beta": 0.0}, {"fisher_beta": 1.5}, {"npg_lambda": 0.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            validate_hparams(HParams(**bad))


# ----------------------------------------------------------------------------- (e) learning through make_train

@functools.cache
def _best_exact_return():
    """J at the end of 300 exact-gradient ascent steps from θ = 0 (a scale for the improvement)."""
    mdp = _env().unwrapped.mdp
    grad = jax.jit(lambda th: tabular.finite_horizon_gradient(mdp, th, H))
    th = jnp.zeros(D)
    for _ in range(300):
        th = th + 0.5 * grad(th)
    return float(tabular.finite_horizon_return(mdp, th, H))


@pytest.mark.parametrize("method, objective, fit", [("npg", "gae", False),
                                                   pytest.param("trpo", "gae", False, marks=pytest.mark.long),
                                                   pytest.param("trpo", "gae", True, marks=pytest.mark.long),
                                                   pytest.param("empirical", "reward_to_go", False,
                                                                marks=pytest.mark.long)])
def test_make_train_with_natural_optimisers_improves_exact_return(method, objective, fit):
    """40 iterations × 32 envs × 10 steps, 2 vmapped seeds: each trained policy closes ≥ 75 % of the
    gap J* − J(0) of the exact J (J* by exact gradient ascent); the per-iteration metrics carry the
    transforms' kl (and TRPO's accepted / step_fraction), and TRPO's accepted steps respect max_kl.
    ``fit``: through ``natural_update`` with a 2 × 4 critic fit (the trpo method's rule)."""
    hp = HParams(**HP, max_kl=0.01, damping=0.1, fisher_beta=0.2)
    more = dict(update=nt.natural_update, num_epochs=2, num_minibatches=4) if fit else {}
    cfg = _cfg(method, env=_env(), objective=OBJECTIVES[objective], episodic=objective != "gae",
               num_envs=32, num_steps=10 if objective == "gae" else H, num_iterations=40, eval_every=20,
               hparams=hp, **more)
    params, metrics = jax.jit(jax.vmap(make_train(cfg)))(jax.random.split(jax.random.PRNGKey(0), 2))
    mdp = _env().unwrapped.mdp
    j0 = float(tabular.finite_horizon_return(mdp, jnp.zeros(D), H))
    jstar = _best_exact_return()
    for th in params["policy"]:
        j1 = float(tabular.finite_horizon_return(mdp, th, H))
        assert j1 > j0 + 0.75 * (jstar - j0), (method, j0, j1, jstar)
    it = jax.tree.map(np.asarray, metrics["iter"])
    assert it["kl"].shape == (2, 40) and np.all(np.isfinite(it["kl"])) and np.all(it["kl"] >= 0)
    if method == "trpo":
        accepted = it["accepted"] > 0
        assert accepted.mean() > 0.5 and set(np.unique(it["accepted"])) <= {0.0, 1.0}
        assert np.all(it["kl"][accepted] <= hp.max_kl * (1 + 1e-5))  # float32 run
        assert np.all((it["step_fraction"] > 0) == accepted)
    else:  # no line search: the measured KL only tracks the quadratic budget
        assert np.all(it["kl"] < 3 * hp.max_kl)


def test_natural_optimizer_args_gives_no_surrogate_without_advantages():
    """NPG works with any estimator's weights; TRPO's surrogate needs the objective's advantages."""
    policy, params, traj = _setups()["tabular"]
    args = nt.natural_optimizer_args(policy, params, traj, {}, HParams())
    assert set(args) == {"fvp", "kl"}
    tx = nt.trust_region_policy_gradient(0.01)
    with pytest.raises(TypeError, match="trust_region_policy_gradient.update: surrogate must be passed"):
        tx.update(jnp.zeros(D), tx.init(params["policy"]), params["policy"], **args)


@pytest.mark.parametrize("weighting", [0.0, 1.0])
def test_trpo_surrogate_ascends_the_objective_the_step_ascends(weighting):
    """At θ_old, ∇ of the line search's surrogate equals −∇ of the objective's policy loss (the
    direction the natural step preconditions), with and without γᵗ-weighting: a surrogate that
    ignored ``discount_weighting`` would score another objective than the step ascends."""
    policy, params, traj = _setups()["tabular"]
    hp = HParams(**dict(HP, gamma=0.9, discount_weighting=weighting, ent_coef=0.0))
    obj = _cfg("trpo", policy=policy).objective
    extras = obj.prepare(policy, params, traj, hp)
    surrogate = nt.natural_optimizer_args(policy, params, traj, extras, hp)["surrogate"]
    g_sur = jax.grad(surrogate)(params["policy"])
    g_loss = jax.grad(lambda th: obj.loss(policy, dict(params, policy=th), traj, extras, hp)[1]["policy_loss"])(
        params["policy"])
    np.testing.assert_allclose(g_sur, -g_loss, rtol=1e-4, atol=1e-6)
    if weighting:   # the weights matter here: the unweighted surrogate's gradient is another vector
        flat = nt.natural_optimizer_args(policy, params, traj, extras, hp._replace(discount_weighting=0.0))
        assert not np.allclose(jax.grad(flat["surrogate"])(params["policy"]), -g_loss, rtol=1e-3, atol=1e-5)


# ----------------------------------------------------------------------------- (f) the experiment's arms

@pytest.mark.long   # the experiment script's optimisers; the transforms' own tests stay in make test
def test_experiment_arm_optimizer_takes_each_methods_own_step():
    """``arm_optimizer`` at ``method = i`` gives the params and metrics of ``OPTIMIZERS[i]`` alone
    (one ``gradient_update`` step, extra args from ``natural_optimizer_args``), and ``step_kl`` is
    the measured mean KL of the step taken, for every method."""
    brax = load_experiment("natural_vs_vanilla_brax")
    policy, params, traj = _setups()["gaussian"]
    base = HParams(**HP, max_kl=0.02, damping=0.1)
    arm_cfg = _cfg("npg", policy=policy, optimizer=brax.arm_optimizer)
    obs = jax.tree.map(_flat, traj.obs)

    @jax.jit
    def run():
        out = []
        for i, (make_optimizer, optimizer_args) in enumerate(zip(brax.OPTIMIZERS, brax.OPTIMIZER_ARGS)):
            own = _one_step(_cfg("npg", policy=policy, optimizer=make_optimizer, optimizer_args=optimizer_args),
                            params, traj, base)
            arm = _one_step(arm_cfg, params, traj, brax.ArmHParams(*base, method=i))
            out.append((own, arm, natural.mean_kl(policy.dist, params["policy"], obs)(arm[0]["policy"])))
        return out

    for name, ((own, _, own_aux), (arm, _, arm_aux), kl) in zip(brax.METHODS, run()):
        for a, b in zip(jax.tree.leaves(arm), jax.tree.leaves(own)):
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7, err_msg=name)
        for k in brax.METRIC_KEYS:
            np.testing.assert_allclose(arm_aux[k], own_aux.get(k, 0.0), rtol=1e-6, atol=1e-8, err_msg=(name, k))
        np.testing.assert_allclose(arm_aux["step_kl"], kl, rtol=1e-5, atol=1e-9, err_msg=name)
        assert arm_aux["step_kl"] > 0, name
