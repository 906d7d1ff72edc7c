"""Analytic policy gradients (pgjax.agents.apg) against exact LQR gradients, its NaN guard, and Brax.

References: on the LQR env with u = Kx + σε (ε reparameterised), E[APG] equals the exact gradient
of the expected T-step return, computed in float64 by ``jax.grad`` of ``pgjax.lecture.lqr``'s closed-form
finite-horizon cost with the policy noise folded in as process noise B σ² Bᵀ (γ = 1), or of the
forward-moment closed form ``pgjax.lecture.lqr.gaussian_policy_gradient`` (γ < 1; that one is checked
against pgjax.lecture.lqr and finite differences in ``tests/test_lqr_pg.py``). With truncation length 1
the expectation is the myopic gradient Σ_t [−2RKΣ_t, −2Rσ²] with Σ_t the state covariance, from a
numpy recursion written here. Statistical tolerance: |z| < 4 per parameter (3 parameters).
"""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State
from jax.flatten_util import ravel_pytree

from pgjax import envs
from pgjax.lecture import lqr
from pgjax.agents.apg import apg_loss, apg_update, differentiable, guarded_apply
from pgjax.core.networks import value_init
from pgjax.agents.objectives import OBJECTIVES
from pgjax.core.policies import gaussian_mlp_policy, linear_gaussian_policy
from pgjax.agents.rollout import clip_to_box
from pgjax.agents.train import HParams, TrainConfig, default_optimizer, make_train

T, SIGMA, M = 10, 0.5, 4000
SYS = lqr.double_integrator()
W = 0.01 * np.eye(2)


def _lqr_env():
    return envs.make("lqr", episode_length=T, A=SYS.A, B=SYS.B, Q=SYS.Q, R=SYS.R, sigma0=SYS.sigma0,
                     noise_cov=W)


def _policy():
    return linear_gaussian_policy(jnp.asarray(SYS.K0, jnp.float32), SIGMA)


def _exact_grad_gamma1():
    """∇θ E Σ_{t<T} r_t, θ = (K, log σ), via pgjax.lecture.lqr's closed form (float64, flat [3])."""
    with jax.enable_x64(True):
        A, B, Q, R, S0 = (jnp.asarray(x) for x in (SYS.A, SYS.B, SYS.Q, SYS.R, SYS.sigma0))

        def J(p):
            sig2 = jnp.exp(2 * p["log_std"])
            prob = lqr.LQRProblem(A, B, Q, R, T, W=jnp.asarray(W) + (B * sig2) @ B.T)
            return -(lqr.finite_horizon_policy_cost(prob, p["K"], S0) + T * jnp.sum(jnp.diag(R) * sig2))

        p = {"K": jnp.asarray(SYS.K0), "log_std": jnp.log(jnp.full((1,), SIGMA))}
        return np.asarray(ravel_pytree(jax.grad(J)(p))[0])


def _exact_grad(gamma):
    if gamma == 1.0:
        return _exact_grad_gamma1()
    with jax.enable_x64(True):
        A, B, Q, R, S0 = (jnp.asarray(x) for x in (SYS.A, SYS.B, SYS.Q, SYS.R, SYS.sigma0))
        p = {"K": jnp.asarray(SYS.K0), "log_std": jnp.log(jnp.full((1,), SIGMA))}
        g = lqr.gaussian_policy_gradient(lqr.LQRProblem(A, B, Q, R, T, W=jnp.asarray(W)), p, S0, gamma)
        return np.asarray(ravel_pytree(g)[0])


def _myopic_grad():
    """E of the truncation-length-1 pathwise gradient: Σ_t [∂r_t/∂K, ∂r_t/∂log σ] at fixed x_t."""
    A, B, R, K = SYS.A, SYS.B, SYS.R, SYS.K0
    A_cl, Sigma, gK = A + B @ K, SYS.sigma0.copy(), np.zeros_like(K)
    for _ in range(T):
        gK += -2.0 * R @ K @ Sigma
        Sigma = A_cl @ Sigma @ A_cl.T + SIGMA**2 * B @ B.T + W
    return np.concatenate([gK.ravel(), [-2.0 * R[0, 0] * SIGMA**2 * T]])


@functools.lru_cache(maxsize=None)
def _per_env_grad_fn(truncation_length):
    """jit(keys [M], γ) -> M single-env APG gradients rescaled to estimate ∇ E Σ_t γᵗ r_t: ``[M, 3]``."""
    env, policy = _lqr_env(), _policy()
    params = policy.init(jax.random.PRNGKey(0))

    def one(k, gamma):
        g = jax.grad(lambda p: apg_loss(env, policy, p, k, 1, T, gamma,
                                        truncation_length=truncation_length)[0])(params)
        return -T * ravel_pytree(g)[0]  # loss = −mean_t γᵗ r_t

    return jax.jit(jax.vmap(one, in_axes=(0, None)))


def _per_env_grads(gamma, truncation_length=None):
    keys = jax.random.split(jax.random.PRNGKey(7), M)
    return np.asarray(_per_env_grad_fn(truncation_length)(keys, jnp.float32(gamma)), np.float64)


def _z(samples, ref):
    return (samples.mean(0) - ref) / (samples.std(0, ddof=1) / np.sqrt(len(samples)))


@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_apg_on_lqr_is_unbiased_for_exact_gradient(gamma):
    g = _per_env_grads(gamma)
    z = _z(g, _exact_grad(gamma))
    assert np.all(np.abs(z) < 4), z


def test_truncation_length_one_gives_the_myopic_gradient():
    g = _per_env_grads(1.0, truncation_length=1)
    assert np.all(np.abs(_z(g, _myopic_grad())) < 4)
    # and it is not the full gradient (the test can fail): the dynamics matter on the double integrator
    assert np.max(np.abs(_z(g, _exact_grad_gamma1()))) > 8


class _NormEnv(Env):
    """x0 = 1, x' = x + a, reward −‖x'‖: finite gradient unless x' = 0, where ∇‖x‖ = 0·∞ = NaN."""

    def reset(self, rng):
        x = jnp.ones((1,), jnp.float32)
        z = jnp.zeros((), jnp.float32)
        return State(pipeline_state=x, obs=x, reward=z, done=z, metrics={}, info={"rng": rng})

    def step(self, state, action):
        x = state.pipeline_state + action
        return state.replace(pipeline_state=x, obs=x, reward=-jnp.sqrt(jnp.sum(jnp.square(x))))

    @property
    def observation_size(self):
        return 1

    @property
    def action_size(self):
        return 1

    @property
    def backend(self):
        return "pgjax"


def _update_fn(env, policy, num_envs=4, num_steps=5, action_to_env=None, **apg_kw):
    cfg = TrainConfig(env=env, policy=policy, objective=OBJECTIVES["reward_to_go"], num_envs=num_envs,
                      num_steps=num_steps, episodic=True, action_to_env=action_to_env)
    hp = HParams(lr=0.01, gamma=0.99)
    opt = default_optimizer(hp, 10)
    update = jax.jit(lambda p, o, k: apg_update(cfg, **apg_kw)(p, o, None, hp, k, opt))
    return update, opt


def _params(policy, obs_size):
    return {"policy": policy.init(jax.random.PRNGKey(0)),
            "value": value_init(jax.random.PRNGKey(1), obs_size, (8,))}


def _equal(a, b):
    return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_nan_guard_skips_update_and_reports():
    """Deterministic u = Kx from x0 = 1: K = −1 lands on x' = 0 (NaN gradient), K = 0.5 does not."""
    policy = linear_gaussian_policy(jnp.full((1, 1), 0.5, jnp.float32), 1.0)
    update, opt = _update_fn(envs.wrap_for_training(_NormEnv(), 5), policy, deterministic=True)
    for K, nan in ((-1.0, True), (0.5, False)):
        p0 = _params(policy, 1)
        p0["policy"]["K"] = jnp.full((1, 1), K, jnp.float32)
        o0 = opt.init(p0)
        p1, o1, aux = update(p0, o0, jax.random.PRNGKey(2))
        assert set(aux) >= {"loss", "grad_norm", "entropy", "policy_loss", "value_loss",
                            "nonfinite_grad"}
        if nan:
            assert float(aux["nonfinite_grad"]) == 1.0 and np.isfinite(aux["loss"])
            assert not np.isfinite(aux["grad_norm"])
            assert _equal(p0, p1) and _equal(o0, o1)
        else:
            assert float(aux["nonfinite_grad"]) == 0.0 and np.isfinite(aux["grad_norm"])
            assert not np.array_equal(p0["policy"]["K"], p1["policy"]["K"])
            assert _equal(p0["value"], p1["value"])  # no critic: zero grads, Adam moves nothing


def test_guarded_apply_with_inf_gradient():
    import optax
    params = {"w": jnp.ones(3)}
    opt = optax.adam(0.1)
    state = opt.init(params)
    p, s, skipped = guarded_apply({"w": jnp.array([1.0, jnp.inf, 0.0])}, params, state, opt)
    assert float(skipped) == 1.0 and _equal(p, params) and _equal(s, state)
    p, s, skipped = guarded_apply({"w": jnp.ones(3)}, params, state, opt)
    assert float(skipped) == 0.0 and np.allclose(p["w"], 0.9)


def test_invalid_apg_options_are_rejected():
    cfg = TrainConfig(env=_lqr_env(), policy=_policy(), objective=OBJECTIVES["reward_to_go"],
                      num_envs=4, num_steps=T, episodic=True)
    with pytest.raises(ValueError, match="truncation_length"):
        apg_update(cfg, truncation_length=0)
    from pgjax.core.policies import categorical_mlp_policy
    with pytest.raises(ValueError, match="continuous"):
        apg_update(TrainConfig(env=_lqr_env(), policy=categorical_mlp_policy(2, 3),
                               objective=OBJECTIVES["reward_to_go"], episodic=True))


@pytest.mark.long   # a training run; apg's unbiasedness test stays in make test
def test_apg_update_in_training_loop_improves_exact_lqr_return():
    cfg = TrainConfig(env=_lqr_env(), policy=_policy(), objective=OBJECTIVES["reward_to_go"],
                      num_envs=64, num_steps=T, num_iterations=30, eval_every=15, eval_envs=8,
                      eval_steps=T, episodic=True, update=apg_update,
                      hparams=HParams(lr=0.03, gamma=1.0, max_grad_norm=1.0))
    params, metrics = jax.jit(make_train(cfg))(jax.random.PRNGKey(0))
    assert np.all(np.asarray(metrics["iter"]["nonfinite_grad"]) == 0.0)
    assert np.all(np.asarray(metrics["iter"]["value_loss"]) == 0.0)

    with jax.enable_x64(True):
        A, B, Q, R, S0 = (jnp.asarray(x) for x in (SYS.A, SYS.B, SYS.Q, SYS.R, SYS.sigma0))

        def J(K, log_std):
            sig2 = jnp.exp(2 * log_std)
            prob = lqr.LQRProblem(A, B, Q, R, T, W=jnp.asarray(W) + (B * sig2) @ B.T)
            return -(lqr.finite_horizon_policy_cost(prob, K, S0) + T * jnp.sum(jnp.diag(R) * sig2))

        p = params["policy"]
        j0 = float(J(jnp.asarray(SYS.K0), jnp.log(jnp.full((1,), SIGMA))))
        j1 = float(J(jnp.asarray(np.asarray(p["K"], np.float64)),
                     jnp.asarray(np.asarray(p["log_std"], np.float64))))
    assert j1 > j0 + 0.1 * abs(j0), (j0, j1)


def test_mjx_env_is_rejected_until_made_differentiable():
    """MJX's solver loop (opt.iterations > 1) cannot be reverse-differentiated: apg_update says so
    before tracing; ``differentiable`` returns a one-iteration copy and leaves the original alone.
    (Gradients through MJX are exercised by experiments/apg_vs_likelihood_ratio.py.)"""
    bare = envs.make("inverted_pendulum", backend="mjx", wrap=False)
    policy = gaussian_mlp_policy(4, 1, (8,))  # obs (q, qd) [4], action [1]; literal: Brax's
    # observation_size property runs a reset eagerly (slow op by op)
    cfg = lambda env: TrainConfig(env=envs.wrap_for_training(env, 10), policy=policy,
                                  objective=OBJECTIVES["reward_to_go"], episodic=True)
    with pytest.raises(ValueError, match="while_loop"):
        apg_update(cfg(bare))
    fixed = differentiable(bare)
    assert int(fixed.sys.opt.iterations) == 1 and int(bare.sys.opt.iterations) > 1
    apg_update(cfg(fixed))  # accepted
    with pytest.raises(ValueError, match="bare env"):
        differentiable(envs.wrap_for_training(bare, 10))


@pytest.mark.long
def test_one_apg_update_through_brax_inverted_pendulum_is_finite():
    """Spring backend (the cheapest Brax pipeline to compile a gradient through)."""
    bare = envs.make("inverted_pendulum", backend="spring", wrap=False)
    assert differentiable(bare) is bare  # nothing to change off MJX
    env = envs.wrap_for_training(bare, 100)
    policy = gaussian_mlp_policy(4, 1, (16,), init_log_std=-1.0)
    smooth = lambda obs, a, next_obs, r: 1.0 - (next_obs[1] / 0.2) ** 2
    update, opt = _update_fn(env, policy, num_envs=2, num_steps=8, action_to_env=clip_to_box,
                             truncation_length=4, reward_fn=smooth)
    p0 = _params(policy, 4)
    p1, _, aux = update(p0, opt.init(p0), jax.random.PRNGKey(2))
    assert float(aux["nonfinite_grad"]) == 0.0
    assert np.isfinite(aux["grad_norm"]) and float(aux["grad_norm"]) > 0
    assert not _equal(p0["policy"], p1["policy"])
