"""Tests for pgjax.core.natural (§11.9–11.10): FVPs vs explicit matrices and closed forms, CG vs numpy,
the ½-convention second-order KL, duplicated-feature invariance, trust-region and TRPO steps.

Every reference is built independently of the code under test: per-sample Jacobians stacked and
multiplied in numpy, ``jax.hessian`` of a KL written here from its textbook form, Fisher matrices
enumerated with the analytic Gibbs score, numpy.linalg.solve / a Krylov-subspace least-squares
solve, and a plain Python line search. All in float64 (``jax.enable_x64`` scoped per test).
"""
import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from pgjax.core import natural
from pgjax.core.policies import categorical, categorical_mlp_policy, gaussian, gaussian_mlp_policy, gibbs, gibbs_policy
from experiment_scripts import load_experiment

N = 7  # batch of states


@pytest.fixture(autouse=True)
def x64():
    with jax.enable_x64(True):
        yield


def _random_params(policy, seed, scale=0.7):
    """Random float64 params with the layout of ``policy.init`` (numpy: no XLA compiles here)."""
    layout = jax.eval_shape(policy.init, jax.random.PRNGKey(0))
    rng = np.random.default_rng(seed)
    return jax.tree.map(lambda x: jnp.asarray(scale * rng.normal(size=x.shape)), layout)


def gibbs_case(seed=0, d=3, num_actions=5):
    rng = np.random.default_rng(seed)
    features = rng.normal(size=(N, num_actions, d))
    mask = rng.random((N, num_actions)) < 0.7
    mask[:, 0] = True
    # Masked rows hold garbage: the policy must ignore them.
    features = np.where(mask[..., None], features, 1e3)
    actions = np.array([rng.choice(np.flatnonzero(m)) for m in mask])
    policy = gibbs_policy(d)
    return dict(policy=policy, params=jnp.asarray(rng.normal(size=d)),
                obs={"features": jnp.asarray(features), "mask": jnp.asarray(mask)}, actions=jnp.asarray(actions))


def categorical_case(seed=0):
    rng = np.random.default_rng(seed + 100)
    policy = categorical_mlp_policy(3, 4, hidden=(5,))
    return dict(policy=policy, params=_random_params(policy, seed), obs=jnp.asarray(rng.normal(size=(N, 3))),
                actions=jnp.asarray(rng.integers(0, 4, N)))


def gaussian_case(seed=0):
    rng = np.random.default_rng(seed + 200)
    policy = gaussian_mlp_policy(3, 2, hidden=(4,))
    return dict(policy=policy, params=_random_params(policy, seed, scale=0.5),
                obs=jnp.asarray(rng.normal(size=(N, 3))), actions=jnp.asarray(rng.normal(size=(N, 2))))


CASES = {"gibbs": gibbs_case, "categorical": categorical_case, "gaussian": gaussian_case}


def _random_like(params, seed):
    flat, unravel = ravel_pytree(params)
    return unravel(jnp.asarray(np.random.default_rng(seed).normal(size=flat.size)))


def _flat(tree):
    return np.asarray(ravel_pytree(tree)[0])


def reference_empirical_fisher(c):
    """(1/N) JᵀJ in numpy, row i of J = jax.jacrev of sample i's log-prob w.r.t. the flat params."""
    flat, unravel = ravel_pytree(c["params"])
    per_sample_score = jax.vmap(jax.jacrev(lambda f, o, a: c["policy"].log_prob(unravel(f), o, a)),
                                in_axes=(None, 0, 0))
    jac = np.asarray(jax.jit(per_sample_score)(flat, c["obs"], c["actions"]))
    assert jac.shape == (N, flat.size)
    return jac.T @ jac / N


def _textbook_kl(dist_p, dist_q):
    """KL(p‖q) from its definition: Σ p log p/q over allowed actions, or the multivariate-normal formula."""
    if isinstance(dist_p, tuple):
        (mp, lsp), (mq, lsq) = dist_p, dist_q
        cov_p, cov_q_inv = jnp.diag(jnp.exp(2 * lsp)), jnp.diag(jnp.exp(-2 * lsq))
        diff = mq - mp
        return 0.5 * (jnp.trace(cov_q_inv @ cov_p) + diff @ cov_q_inv @ diff - mp.size
                      + 2 * jnp.sum(lsq) - 2 * jnp.sum(lsp))
    allowed = dist_p > -1e29
    logp = dist_p - jax.scipy.special.logsumexp(jnp.where(allowed, dist_p, -jnp.inf))
    logq = dist_q - jax.scipy.special.logsumexp(jnp.where(allowed, dist_q, -jnp.inf))
    return jnp.sum(jnp.where(allowed, jnp.exp(logp) * (logp - logq), 0.0))


def reference_kl_hessian(c):
    """jax.hessian over the flat params of the mean textbook KL from the (constant) old policy."""
    flat, unravel = ravel_pytree(c["params"])
    dist = jax.vmap(c["policy"].dist, in_axes=(None, 0))
    old = dist(c["params"], c["obs"])

    def mean_kl(f):
        return jnp.mean(jax.vmap(_textbook_kl)(old, dist(unravel(f), c["obs"])))
    return np.asarray(jax.jit(jax.hessian(mean_kl))(flat))


# --------------------------------------------------------------------------- FVPs vs explicit matrices

DAMPING = 0.3


@functools.lru_cache(maxsize=None)
def computed(case):
    """Library results (one jit) and independent references for one policy case, as numpy."""
    c = CASES[case]()
    v = _random_like(c["params"], 1)
    pol = c["policy"]

    @jax.jit
    def library(p, o, a, v):
        return dict(emp_fv=natural.empirical_fvp(pol.log_prob, p, o, a, damping=DAMPING)(v),
                    kl_fv=natural.kl_fvp(pol.dist, p, o)(v),
                    gn_fv=natural.gauss_newton_kl_fvp(pol.dist, p, o, damping=DAMPING)(v),
                    emp_F=natural.explicit_empirical_fisher(pol.log_prob, p, o, a),
                    kl_F=natural.explicit_kl_fisher(pol.dist, p, o))
    out = library(c["params"], c["obs"], c["actions"], v)
    return dict(c=c, v=_flat(v), emp_fv=_flat(out["emp_fv"]), kl_fv=_flat(out["kl_fv"]), gn_fv=_flat(out["gn_fv"]),
                emp_F=np.asarray(out["emp_F"]), kl_F=np.asarray(out["kl_F"]),
                ref_emp_F=reference_empirical_fisher(c), ref_kl_F=reference_kl_hessian(c))


@pytest.mark.parametrize("case", CASES)
def test_empirical_fvp_equals_explicit_fisher_times_v(case):
    r = computed(case)
    np.testing.assert_allclose(r["emp_fv"], r["ref_emp_F"] @ r["v"] + DAMPING * r["v"], atol=1e-8, rtol=0)
    np.testing.assert_allclose(r["emp_F"], r["ref_emp_F"], atol=1e-10, rtol=0)


@pytest.mark.parametrize("case", CASES)
def test_kl_fvp_and_gauss_newton_form_equal_hessian_of_mean_kl(case):
    r = computed(case)
    np.testing.assert_allclose(r["kl_fv"], r["ref_kl_F"] @ r["v"], atol=1e-8, rtol=0)
    np.testing.assert_allclose(r["kl_F"], r["ref_kl_F"], atol=1e-10, rtol=0)
    np.testing.assert_allclose(r["gn_fv"], r["ref_kl_F"] @ r["v"] + DAMPING * r["v"], atol=1e-8, rtol=0)


def test_kl_fvp_gibbs_equals_enumerated_expected_fisher():
    """Eq. 11.10.10 with the sampled states: (1/N) Σ_i Σ_a π(a|s_i) s sᵀ, s = gibbs.score (Eq. 11.4.4)."""
    c = gibbs_case(seed=3)
    theta, feats, mask = c["params"], np.asarray(c["obs"]["features"]), np.asarray(c["obs"]["mask"])
    fisher = np.zeros((theta.size, theta.size))
    for i in range(N):
        p = np.asarray(gibbs.probs(theta, feats[i], mask[i]))
        for a in np.flatnonzero(mask[i]):
            s = np.asarray(gibbs.score(theta, feats[i], a, mask[i]))
            fisher += p[a] * np.outer(s, s) / N
    assert np.allclose(p[~mask[i]], 0.0)
    v = jnp.asarray(np.random.default_rng(4).normal(size=theta.size))
    got = jax.jit(lambda t, o, v: natural.kl_fvp(c["policy"].dist, t, o)(v))(theta, c["obs"], v)
    np.testing.assert_allclose(np.asarray(got), fisher @ np.asarray(v), atol=1e-10, rtol=0)


def test_kl_fvp_gaussian_equals_closed_form_fisher():
    """Diagonal Gaussian: F = (1/N) Σ_i J_μ,iᵀ diag(σ⁻²) J_μ,i on the mean net, 2·I on log σ, 0 across."""
    c = gaussian_case(seed=5)
    params, obs = c["params"], c["obs"]
    flat_mean, unravel_mean = ravel_pytree(params["mean"])
    inv_var = np.exp(-2 * np.asarray(params["log_std"]))
    mean_of = lambda f, o: gaussian.dist({"mean": unravel_mean(f), "log_std": params["log_std"]}, o)[0]
    jacs = np.asarray(jax.jit(jax.vmap(jax.jacrev(mean_of), (None, 0)))(flat_mean, obs))  # [N, m, P_mean]
    f_mean = sum(j.T @ (inv_var[:, None] * j) for j in jacs) / N
    v = _random_like(params, 6)
    got = jax.jit(lambda p, o, v: natural.kl_fvp(gaussian.dist, p, o)(v))(params, obs, v)
    np.testing.assert_allclose(_flat(got["mean"]), f_mean @ _flat(v["mean"]), atol=1e-10, rtol=0)
    np.testing.assert_allclose(np.asarray(got["log_std"]), 2 * np.asarray(v["log_std"]), atol=1e-10, rtol=0)


# --------------------------------------------------------------------------- KL functions

def test_categorical_kl_masked_logits_finite_and_correct():
    rng = np.random.default_rng(7)
    lp, lq = rng.normal(size=(2, 6))
    mask = np.array([1, 0, 1, 1, 0, 1], bool)
    p = np.exp(lp[mask]) / np.exp(lp[mask]).sum()
    q = np.exp(lq[mask]) / np.exp(lq[mask]).sum()
    expected = np.sum(p * np.log(p / q))
    derivatives = jax.jit(lambda p, q: (natural.categorical_kl(p, q),
                                        jax.grad(natural.categorical_kl, argnums=1)(p, q),
                                        jax.hessian(natural.categorical_kl, argnums=1)(p, q)))
    for neg in (-1e30, -np.inf):
        mp, mq = jnp.where(mask, lp, neg), jnp.where(mask, lq, neg)
        kl, grad, hess = derivatives(mp, mq)
        np.testing.assert_allclose(float(kl), expected, rtol=1e-12)
        assert np.all(np.isfinite(grad)) and np.all(np.isfinite(hess))
        # ∂KL/∂logits_q = q − p on allowed actions, 0 on masked ones
        np.testing.assert_allclose(np.asarray(grad)[mask], q - p, atol=1e-12)
        np.testing.assert_allclose(np.asarray(grad)[~mask], 0.0, atol=0)
    assert float(natural.categorical_kl(jnp.where(mask, lp, -1e30), jnp.where(mask, lp, -1e30))) == 0.0


def test_diag_gaussian_kl_matches_multivariate_formula():
    rng = np.random.default_rng(8)
    mp, lsp, mq, lsq = rng.normal(size=(4, 3))
    cov_p, cov_q = np.diag(np.exp(2 * lsp)), np.diag(np.exp(2 * lsq))
    inv_q = np.linalg.inv(cov_q)
    expected = 0.5 * (np.trace(inv_q @ cov_p) + (mq - mp) @ inv_q @ (mq - mp) - 3
                      + np.log(np.linalg.det(cov_q) / np.linalg.det(cov_p)))
    np.testing.assert_allclose(float(natural.diag_gaussian_kl(mp, lsp, mq, lsq)), expected, rtol=1e-12)


@pytest.mark.parametrize("case", ["gibbs", "categorical"])
def test_second_order_kl_is_half_quadratic_form(case):
    """KL(π_θ‖π_{θ+Δθ}) / (½ΔθᵀFΔθ) → 1 as Δθ → 0, the error ∝ |Δθ| (Eq. 11.10.9 erratum)."""
    r = computed(case)
    c, fisher = r["c"], r["ref_kl_F"]
    flat, unravel = ravel_pytree(c["params"])
    u = np.random.default_rng(10).normal(size=flat.size)
    u /= np.sqrt(0.5 * u @ fisher @ u)  # ½uᵀFu = 1

    dist = jax.jit(jax.vmap(c["policy"].dist, in_axes=(None, 0)))
    zp = np.asarray(dist(c["params"], c["obs"]))
    allowed = zp > -1e29

    def exact_kl(params_q):  # numpy: mean over states of Σ p log p/q over the allowed actions
        zq = np.asarray(dist(params_q, c["obs"]))
        total = 0.0
        for i in range(N):
            logp = zp[i, allowed[i]] - np.logaddexp.reduce(zp[i, allowed[i]])
            logq = zq[i, allowed[i]] - np.logaddexp.reduce(zq[i, allowed[i]])
            total += np.sum(np.exp(logp) * (logp - logq)) / N
        return total

    errors = []
    for h in (1e-2, 1e-4):
        quad = 0.5 * (h * u) @ fisher @ (h * u)
        errors.append(abs(exact_kl(unravel(flat + h * u)) / quad - 1.0))
    assert errors[1] < 1e-3
    assert errors[1] < 0.05 * errors[0]  # third-order remainder: the error falls ~100× for h/100


# --------------------------------------------------------------------------- CG, pseudo-inverse, steps

def _spd(n, seed, cond=100.0):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (q * np.geomspace(1.0, 1.0 / cond, n)) @ q.T


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cg_solves_spd_systems_like_numpy(seed):
    a = _spd(12, seed)
    b = np.random.default_rng(seed + 10).normal(size=12)
    unravel = ravel_pytree({"u": jnp.zeros(4), "w": jnp.zeros((2, 4))})[1]

    @jax.jit
    def solve(a, b):  # as a flat vector, and laid out as the pytree {"u": [4], "w": [2, 4]}
        flat = natural.natural_gradient(b, lambda v: a @ v, cg_iters=60, tol=1e-14)
        tree = natural.natural_gradient(unravel(b), lambda v: unravel(a @ ravel_pytree(v)[0]), cg_iters=60, tol=1e-14)
        return flat, tree
    x, xt = solve(jnp.asarray(a), jnp.asarray(b))
    np.testing.assert_allclose(np.asarray(x), np.linalg.solve(a, b), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(_flat(xt), np.linalg.solve(a, b), rtol=1e-8, atol=1e-10)


def test_truncated_cg_minimises_the_quadratic_over_the_krylov_space():
    """k CG steps = argmin ½xᵀAx − bᵀx over span{b, Ab, …, A^{k−1}b} (the lecture's early-terminated CG)."""
    a, k = _spd(10, 3, cond=30.0), 3
    b = np.random.default_rng(4).normal(size=10)
    basis, _ = np.linalg.qr(np.stack([np.linalg.matrix_power(a, j) @ b for j in range(k)], axis=1))
    expected = basis @ np.linalg.solve(basis.T @ a @ basis, basis.T @ b)
    x = jax.jit(lambda a, b: natural.natural_gradient(b, lambda v: a @ v, cg_iters=k))(jnp.asarray(a), jnp.asarray(b))
    np.testing.assert_allclose(np.asarray(x), expected, rtol=1e-8, atol=1e-10)
    assert np.linalg.norm(np.asarray(x) - np.linalg.solve(a, b)) > 1e-3  # truly truncated


def _duplicated_bandit(seed=11, copies=100, num_actions=6, num_states=20):
    """Contextual bandit with features (holes, height) and the §11.9 parameterisation of 100 copies."""
    rng = np.random.default_rng(seed)
    f = np.stack([rng.integers(0, 5, (num_states, num_actions)), rng.integers(0, 10, (num_states, num_actions))],
                 -1).astype(float)
    mask = rng.random((num_states, num_actions)) < 0.8
    mask[:, 0] = True
    reward = -f[..., 0] - 0.5 * f[..., 1]
    dup = np.vstack([np.tile([1.0, 0.0], (copies, 1)), [[0.0, 1.0]]])
    obs1 = {"features": jnp.asarray(f), "mask": jnp.asarray(mask)}
    obs2 = {"features": jnp.asarray(f @ dup.T), "mask": jnp.asarray(mask)}

    def objective(w, obs):  # exact expected reward by enumerating actions
        logits = jax.vmap(gibbs.logits, (None, 0, 0))(w, obs["features"], obs["mask"])
        return jnp.mean(jnp.sum(jax.nn.softmax(logits) * reward, -1))
    return obs1, obs2, dup, objective


def test_duplicated_features_vanilla_step_is_100x_and_natural_step_is_invariant():
    obs1, obs2, dup, objective = _duplicated_bandit()
    theta = np.array([-0.2, -0.1])
    split = np.where(np.arange(100) < 50, 1.9, 0.1) / 100  # an uneven split of the holes weight
    phi = np.concatenate([-0.2 * split, [-0.1]])
    np.testing.assert_allclose(dup.T @ phi, theta, atol=1e-14)  # the same policy

    @jax.jit
    def analyse(w, obs):
        dist = gibbs_policy(w.shape[0]).dist
        g = jax.grad(objective)(w, obs)
        fisher = natural.explicit_kl_fisher(dist, w, obs)
        fvp = natural.kl_fvp(dist, w, obs, damping=1e-10)
        step = natural.trust_region_step(g, fvp, 0.01)
        return dict(g=g, fisher=fisher, pinv=natural.pinv_natural_gradient(g, fisher),
                    cg=natural.natural_gradient(g, fvp, cg_iters=10), step=step,
                    kl=natural.mean_kl(dist, w, obs)(w + step))
    r1, r2 = (jax.tree.map(np.asarray, analyse(w, o)) for w, o in ((theta, obs1), (phi, obs2)))
    # §11.9: ∇φ_i J = ∇θ_1 J for every copy, so the effective holes step is 100× larger
    np.testing.assert_allclose(r2["g"][:100], np.full(100, r1["g"][0]), rtol=1e-10)
    np.testing.assert_allclose(dup.T @ r2["g"] / r1["g"], [100.0, 1.0], rtol=1e-10)
    # §11.10: G_φ is singular (rank 2); the pseudo-inverse direction has θ's effective weights
    assert np.linalg.matrix_rank(r2["fisher"], tol=1e-8 * np.abs(r2["fisher"]).max()) == 2
    x1 = np.linalg.solve(r1["fisher"], r1["g"])  # θ-space Fisher is nonsingular
    np.testing.assert_allclose(dup.T @ r2["pinv"], x1, rtol=1e-8)
    np.testing.assert_allclose(r1["pinv"], x1, rtol=1e-8)
    # nothing moves in the null space: the min-norm solution splits holes equally over the copies
    np.testing.assert_allclose(r2["pinv"][:100], np.full(100, r2["pinv"][0]), rtol=1e-8)
    # CG from 0 on the singular system (tiny damping) reaches the same direction
    np.testing.assert_allclose(dup.T @ r2["cg"], x1, rtol=1e-6)
    # trust-region steps: the same policy change and the same measured KL
    np.testing.assert_allclose(dup.T @ r2["step"], r1["step"], rtol=1e-6)
    np.testing.assert_allclose(r2["kl"], r1["kl"], rtol=1e-6)


def test_trust_region_step_has_second_order_kl_epsilon():
    r = computed("categorical")
    c, fisher = r["c"], r["ref_kl_F"]
    adv = jnp.asarray(np.random.default_rng(13).normal(size=N))
    eps = 0.02

    @jax.jit
    def run(p, o, a, adv):
        # a policy gradient lies in range(F) (F is singular here: P = 44 > N·(A−1) = 21)
        g = jax.grad(lambda q: jnp.mean(jax.vmap(categorical.log_prob, (None, 0, 0))(q, o, a) * adv))(p)
        fvp = natural.kl_fvp(categorical.logits, p, o)
        return (g, natural.trust_region_step(g, fvp, eps, cg_iters=3),  # truncated CG
                natural.trust_region_step(g, fvp, eps, cg_iters=50),   # converged CG
                natural.trust_region_update(p, g, fvp, eps, cg_iters=3),
                natural.npg_update(p, g, lambda v: jax.tree.map(lambda x: 2.0 * x, v), 0.1))
    grad, step3, step50, p_tr, p_npg = run(c["params"], c["obs"], c["actions"], adv)
    g, p0 = _flat(grad), _flat(c["params"])
    for step in (step3, step50):  # ½ΔθᵀFΔθ = ε holds for truncated CG too (Galerkin: xᵀFx = gᵀx)
        s = _flat(step)
        np.testing.assert_allclose(0.5 * s @ fisher @ s, eps, rtol=1e-8)
        assert s @ g > 0
    x = np.linalg.pinv(fisher, rcond=1e-10, hermitian=True) @ g  # converged: the direction is F⁺g
    np.testing.assert_allclose(_flat(step50), x * np.sqrt(2 * eps / (g @ x)), rtol=1e-6)
    np.testing.assert_allclose(_flat(p_tr), p0 + _flat(step3), rtol=1e-12)
    np.testing.assert_allclose(_flat(p_npg), p0 + 0.1 * g / 2.0, rtol=1e-12)  # F = 2I: x = g/2


def test_trust_region_step_zero_without_nan_when_no_ascent_direction():
    @jax.jit
    def steps(g):
        return (natural.trust_region_step({"a": jnp.zeros_like(g)}, lambda v: v, 0.01),  # g = 0
                natural.trust_region_step({"a": g}, lambda v: jax.tree.map(lambda x: -x, v), 0.01))  # gᵀx < 0
    for s in steps(jnp.ones(3)):
        np.testing.assert_array_equal(np.asarray(s["a"]), 0.0)


# --------------------------------------------------------------------------- TRPO

MAX_KL, COEF, ITERS = 0.01, 0.8, 10


@jax.jit
def _trpo_run(params, obs, actions, adv, kl_scale, grad_sign):
    """trpo_step on a categorical-MLP surrogate, plus every fraction's improvement and KL (brute force)."""
    logp = lambda p: jax.vmap(categorical.log_prob, (None, 0, 0))(p, obs, actions)
    old_logp = logp(params)
    surrogate = lambda p: jnp.mean(jnp.exp(logp(p) - old_logp) * adv)
    kl_old = natural.mean_kl(categorical.logits, params, obs)
    kl = lambda p: kl_scale * kl_old(p)  # kl_scale > 1: a stricter measured KL forces backtracking
    grad = jax.tree.map(lambda g: grad_sign * g, jax.grad(surrogate)(params))
    fvp = natural.kl_fvp(categorical.logits, params, obs, damping=1e-3)
    new, info = natural.trpo_step(surrogate, kl, params, grad, fvp, max_kl=MAX_KL, backtrack_coef=COEF,
                                  backtrack_iters=ITERS)
    full = natural.trust_region_step(grad, fvp, MAX_KL)
    at = lambda f: jax.tree.map(lambda p, s: p + f * s, params, full)
    fractions = COEF ** jnp.arange(ITERS)
    all_improvements = jax.vmap(lambda f: surrogate(at(f)) - surrogate(params))(fractions)
    all_kls = jax.vmap(lambda f: kl(at(f)))(fractions)
    return new, info, full, all_improvements, all_kls, surrogate(new) - surrogate(params), kl(new)


def _trpo_case(seed, kl_scale, grad_sign=1.0):
    c = categorical_case(seed)
    adv = jnp.asarray(np.random.default_rng(seed).normal(size=N))
    out = _trpo_run(c["params"], c["obs"], c["actions"], adv, kl_scale, grad_sign)
    return c, jax.tree.map(np.asarray, out)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("kl_scale", [1.0, 6.0])
def test_trpo_accepts_first_fraction_within_kl_that_improves(seed, kl_scale):
    c, (new, info, full, imps, kls, improvement, kl) = _trpo_case(seed, kl_scale)
    ok = np.flatnonzero((imps > 0) & (kls <= MAX_KL))  # plain reference line search
    assert ok.size > 0 and bool(info.accepted)
    k = ok[0]
    assert int(info.backtracks) == k
    if kl_scale > 1:
        assert k > 0  # the full step's measured KL is ≈ 6ε
    np.testing.assert_allclose(_flat(new), _flat(c["params"]) + COEF**k * _flat(full), rtol=1e-10, atol=1e-14)
    assert kl <= MAX_KL and improvement > 0
    np.testing.assert_allclose([info.kl, info.improvement, info.fraction], [kl, improvement, COEF**k], rtol=1e-8)


def test_trpo_rejects_and_returns_old_params_when_no_fraction_improves():
    c, (new, info, _, imps, _, _, _) = _trpo_case(3, 1.0, grad_sign=-1.0)  # grad points downhill
    assert np.all(imps <= 0)
    assert not bool(info.accepted) and int(info.backtracks) == -1 and float(info.fraction) == 0.0
    np.testing.assert_array_equal(_flat(new), _flat(c["params"]))


# --------------------------------------------------------------------------- bad input

def test_mismatched_pytree_structure_raises_naming_both():
    c = categorical_case()
    bad = {"w": jnp.zeros(3)}
    wrong_shape = jax.tree.map(lambda x: jnp.zeros(x.shape + (1,)), c["params"])
    makers = (lambda p: natural.empirical_fvp(categorical.log_prob, p, c["obs"], c["actions"]),
              lambda p: natural.kl_fvp(categorical.logits, p, c["obs"]),
              lambda p: natural.gauss_newton_kl_fvp(categorical.logits, p, c["obs"]))
    for make in makers:  # traced under jit: the check fires while tracing, before any compilation
        with pytest.raises(ValueError, match=r"v must have the same pytree structure.*PyTreeDef.*PyTreeDef"):
            jax.jit(lambda p, v: make(p)(v))(c["params"], bad)
        with pytest.raises(ValueError, match="shapes"):
            jax.jit(lambda p, v: make(p)(v))(c["params"], wrong_shape)
    # and eagerly, on a policy whose linearisation is cheap
    g = gibbs_case()
    fvp = natural.empirical_fvp(g["policy"].log_prob, g["params"], g["obs"], g["actions"])
    with pytest.raises(ValueError, match="PyTreeDef"):
        fvp([g["params"]])
    with pytest.raises(ValueError, match="grad must have the same pytree structure"):
        natural.npg_update(c["params"], bad, lambda v: v, 0.1)


def test_wrong_ranks_and_batch_sizes_raise_clear_errors():
    c = categorical_case()
    with pytest.raises(ValueError, match="leading batch size"):
        natural.empirical_fvp(categorical.log_prob, c["params"], c["obs"], c["actions"][:-1])
    with pytest.raises(ValueError, match="leading batch axis"):
        natural.empirical_fvp(categorical.log_prob, c["params"], c["obs"], jnp.asarray(1))
    with pytest.raises(ValueError, match="scalar per sample"):
        natural.empirical_fvp(lambda p, o, a: categorical.logits(p, o), c["params"], c["obs"], c["actions"])
    with pytest.raises(ValueError, match="dist_fn must return logits"):
        natural.kl_fvp(lambda p, o: categorical.logits(p, o)[None], c["params"], c["obs"])
    with pytest.raises(ValueError, match="fisher_matrix must be"):
        natural.pinv_natural_gradient(c["params"], jnp.eye(3))
    with pytest.raises(ValueError, match="max_kl"):
        natural.trust_region_step(c["params"], lambda v: v, 0.0)


# --------------------------------------------------------------------------- experiment fast mode

def test_correlated_features_experiment_fast(tmp_path):
    module = load_experiment("correlated_features")
    res = module.main(["--fast", "--states", "16", "--updates", "5", "--out", str(tmp_path)])
    np.testing.assert_allclose(res["vanilla_holes_ratio"], 100.0, rtol=1e-8)
    np.testing.assert_allclose(res["vanilla_height_ratio"], 1.0, rtol=1e-8)
    for method in ("pinv", "cg"):
        assert max(res[f"natural_{method}_weight_diff"]) < 1e-6
        assert max(res[f"natural_{method}_kl_diff"]) < 1e-6
    assert res["natural_curve_gap"] < 1e-6 < res["vanilla_curve_gap"]
    assert os.path.exists(res["figure"])
