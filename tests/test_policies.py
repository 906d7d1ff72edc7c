"""Policies: analytic Gibbs score vs jax.grad, masks, the §11.8 worked example, sampling laws."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax.core.policies import categorical, gaussian, gibbs, linear_gaussian


def test_gibbs_analytic_score_equals_autodiff():
    key = jax.random.PRNGKey(0)
    for i in range(5):
        k1, k2, k3, key = jax.random.split(key, 4)
        theta = jax.random.normal(k1, (4,))
        feats = jax.random.normal(k2, (6, 4))
        for a in range(6):
            np.testing.assert_allclose(gibbs.score(theta, feats, a),
                                       jax.grad(gibbs.log_prob)(theta, feats, a), rtol=1e-5, atol=1e-5)


def test_gibbs_masked_score_and_probs():
    key = jax.random.PRNGKey(1)
    theta = jax.random.normal(key, (3,))
    feats = jax.random.normal(jax.random.PRNGKey(2), (5, 3))
    mask = jnp.array([True, False, True, True, False])
    feats_garbage = feats.at[1].set(1e6).at[4].set(jnp.nan)  # masked rows must not leak
    p = gibbs.probs(theta, feats_garbage, mask)
    assert np.all(np.isfinite(np.asarray(p)))
    assert float(p[1]) == 0.0 and float(p[4]) == 0.0
    # reference: softmax over the allowed rows only
    allowed = np.asarray(feats)[[0, 2, 3]] @ np.asarray(theta)
    ref = np.exp(allowed - allowed.max())
    ref /= ref.sum()
    np.testing.assert_allclose(np.asarray(p)[[0, 2, 3]], ref, rtol=1e-5)
    for a in (0, 2, 3):
        s = gibbs.score(theta, feats_garbage, a, mask)
        g = jax.grad(gibbs.log_prob)(theta, feats, a, mask)
        assert np.all(np.isfinite(np.asarray(s)))
        np.testing.assert_allclose(s, g, rtol=1e-5, atol=1e-5)
    assert np.isfinite(float(gibbs.entropy(theta, feats_garbage, mask)))


def test_gibbs_never_samples_masked_actions():
    theta = jnp.array([5.0])
    feats = jnp.array([[1.0], [3.0], [2.0]])
    mask = jnp.array([True, False, True])
    keys = jax.random.split(jax.random.PRNGKey(0), 5000)
    a = jax.vmap(lambda k: gibbs.sample(theta, feats, k, mask))(keys)
    assert not np.any(np.asarray(a) == 1)


def test_lecture_11_8_worked_example():
    """θ=1, f=(3,1), Q=(1,100): ∇J = Σ_a π(a) (f(a) − E f) Q(a) ≈ −20.79 (lecture §11.8)."""
    theta, feats, q = jnp.array([1.0]), jnp.array([[3.0], [1.0]]), jnp.array([1.0, 100.0])
    p = gibbs.probs(theta, feats)
    grad = sum(p[a] * gibbs.score(theta, feats, a)[0] * q[a] for a in range(2))
    # closed form: p0 = e²/(e²+1), E f = 1 + 2 p0
    p0 = np.e**2 / (np.e**2 + 1)
    ef = 3 * p0 + 1 * (1 - p0)
    exact = p0 * (3 - ef) * 1 + (1 - p0) * (1 - ef) * 100
    np.testing.assert_allclose(float(grad), exact, rtol=1e-5)
    assert abs(exact - (-20.79)) < 0.01


def test_gibbs_sampling_matches_probs():
    theta = jnp.array([0.5, -1.0])
    feats = jnp.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    keys = jax.random.split(jax.random.PRNGKey(3), 20000)
    a = np.asarray(jax.vmap(lambda k: gibbs.sample(theta, feats, k))(keys))
    freq = np.bincount(a, minlength=3) / a.size
    p = np.asarray(gibbs.probs(theta, feats))
    se = np.sqrt(p * (1 - p) / a.size)
    assert np.all(np.abs(freq - p) < 5 * se)


def test_categorical_mlp_log_prob_normalised_and_entropy():
    params = categorical.init(jax.random.PRNGKey(0), 3, 4, (8,))
    obs = jnp.array([0.1, -0.2, 0.3])
    lps = jnp.array([categorical.log_prob(params, obs, a) for a in range(4)])
    np.testing.assert_allclose(float(jnp.sum(jnp.exp(lps))), 1.0, rtol=1e-6)
    np.testing.assert_allclose(float(categorical.entropy(params, obs)),
                               float(-jnp.sum(jnp.exp(lps) * lps)), rtol=1e-6)


def test_gaussian_log_prob_matches_scipy():
    from scipy.stats import norm
    params = gaussian.init(jax.random.PRNGKey(0), 3, 2, (8,), init_log_std=-0.3)
    obs = jnp.array([0.4, 0.1, -0.5])
    a = jnp.array([0.2, -0.7])
    mean, log_std = gaussian.dist(params, obs)
    ref = norm.logpdf(np.asarray(a), np.asarray(mean), np.exp(np.asarray(log_std))).sum()
    np.testing.assert_allclose(float(gaussian.log_prob(params, obs, a)), ref, rtol=1e-5)
    ref_h = norm.entropy(np.asarray(mean), np.exp(np.asarray(log_std))).sum()
    np.testing.assert_allclose(float(gaussian.entropy(params, obs)), ref_h, rtol=1e-5)


def test_linear_gaussian_score_closed_form():
    """∇_K log N(u; Kx, σ²I) = (u − Kx) xᵀ / σ²."""
    K = jnp.array([[0.5, -0.2, 0.1]])
    params = linear_gaussian.init(K, 0.3)
    x, u = jnp.array([1.0, 2.0, -1.0]), jnp.array([0.4])
    g = jax.grad(linear_gaussian.log_prob)(params, x, u)["K"]
    ref = np.outer(np.asarray(u - K @ x), np.asarray(x)) / 0.3**2
    np.testing.assert_allclose(g, ref, rtol=1e-5)


def test_gibbs_rejects_bad_shapes_with_argument_names():
    with pytest.raises(ValueError, match="features"):
        gibbs.log_prob(jnp.zeros(3), jnp.zeros((4, 2)), 0)
    with pytest.raises(ValueError, match="mask"):
        gibbs.log_prob(jnp.zeros(2), jnp.zeros((4, 2)), 0, jnp.ones(3, bool))
    with pytest.raises(ValueError, match="gibbs.log_prob: theta must have rank 1"):
        gibbs.log_prob(jnp.zeros((2, 2)), jnp.zeros((4, 2)), 0)
