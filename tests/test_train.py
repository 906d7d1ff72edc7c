"""Training loop: config validation before compilation, seed and hyperparameter sweeps by vmap,
learning on a tabular MDP (against its exact J) and on Brax inverted_pendulum."""
import functools
import subprocess
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax import envs
from pgjax.envs import tabular
from pgjax.agents.objectives import OBJECTIVES
from pgjax.core.policies import gibbs_policy
from pgjax.agents.train import HParams, TrainConfig, make_train, seed_keys
from pgjax.runner.sweep import sweep_seeds

H = 5


def _cfg(**kw):
    env = envs.make("tabular", episode_length=H, num_states=4, num_actions=3, seed=0)
    base = dict(env=env, policy=gibbs_policy(12), objective=OBJECTIVES["reward_to_go"], num_envs=32,
                num_steps=H, num_iterations=40, eval_every=20, eval_envs=4, eval_steps=H,
                episodic=True, hparams=HParams(lr=0.1, gamma=1.0))
    base.update(kw)
    return TrainConfig(**base)


@pytest.mark.parametrize("bad, match", [
    (dict(hparams=HParams(gamma=1.5)), "gamma"),
    (dict(hparams=HParams(lam=-0.1)), "lam"),
    (dict(hparams=HParams(lr=0.0)), "lr"),
    (dict(num_envs=0), "num_envs"),
    (dict(eval_every=7), "eval_every"),
    (dict(num_minibatches=5), "num_minibatches"),
    (dict(episodic=False), "episodic"),
])
def test_invalid_configs_are_rejected_before_compilation(bad, match):
    with pytest.raises(ValueError, match=match):
        make_train(_cfg(**bad))


def test_vmapped_seeds_equal_sequential_seeds():
    train = make_train(_cfg())
    params_v, metrics_v = sweep_seeds(train, seed=3, num_seeds=3)
    jtrain = jax.jit(train)
    for i, k in enumerate(seed_keys(3, 3)):
        params_i, metrics_i = jtrain(k)
        np.testing.assert_allclose(params_v["policy"][i], params_i["policy"], atol=1e-6)
        np.testing.assert_allclose(metrics_v["iter"]["loss"][i], metrics_i["iter"]["loss"], atol=1e-6)


@pytest.mark.long   # two sweeps compiled; test_vmapped_seeds_equal_sequential_seeds keeps vmap = loop in make test
def test_seed_batches_equal_one_vmapped_sweep():
    train = make_train(_cfg())
    params_all, metrics_all = sweep_seeds(train, seed=3, num_seeds=4)
    params_b, metrics_b = sweep_seeds(train, seed=3, num_seeds=4, seed_batch=2)
    np.testing.assert_allclose(params_b["policy"], params_all["policy"], atol=1e-6)
    np.testing.assert_allclose(metrics_b["iter"]["loss"], metrics_all["iter"]["loss"], atol=1e-6)
    with pytest.raises(ValueError, match="seed_batch"):
        sweep_seeds(train, seed=3, num_seeds=4, seed_batch=3)


def test_sweep_warns_on_cpu_without_the_hang_flag(monkeypatch):
    from pgjax.runner import xla_cpu
    monkeypatch.setenv("XLA_FLAGS", "")
    with pytest.warns(RuntimeWarning, match="enable_sweep_hang_workaround"):
        xla_cpu.warn_if_sweep_may_hang(2)
    monkeypatch.setenv("XLA_FLAGS", xla_cpu.SWEEP_HANG_FLAG)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        xla_cpu.warn_if_sweep_may_hang(2)
    assert xla_cpu.enable_sweep_hang_workaround()  # already in XLA_FLAGS: nothing to add


def test_importing_pgjax_leaves_xla_flags_settable():
    """enable_sweep_hang_workaround only works before JAX's backend exists; no pgjax import may
    create it (a module-level jnp constant would)."""
    code = ("import pgjax.agents.train, pgjax.cli, pgjax.agents.rollout, pgjax.core.natural, pgjax.lecture.cpi, "
            "pgjax.lecture.lqr, "
            "pgjax.envs.tetris\nfrom jax._src import xla_bridge\n"
            "assert not xla_bridge.backends_are_initialized()")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, timeout=120)


@pytest.mark.long   # ≈ 15 s cold; make test keeps the promise through the runner's vmap over HParams:
# test_sweep.py::test_each_run_of_a_sweep_equals_that_run_trained_alone_and_a_diverged_config_scores_nan
def test_hyperparameter_sweep_by_vmap_equals_single_runs():
    train = make_train(_cfg())
    hps = HParams(lr=jnp.array([0.03, 0.3]), gamma=1.0)
    axes = HParams(*[0 if f == "lr" else None for f in HParams._fields])
    key = jax.random.PRNGKey(0)
    params_v, _ = jax.jit(jax.vmap(train, in_axes=(None, axes)))(key, hps)
    for i, lr in enumerate([0.03, 0.3]):
        p, _ = jax.jit(train)(key, HParams(lr=lr, gamma=1.0))
        np.testing.assert_allclose(params_v["policy"][i], p["policy"], rtol=1e-5, atol=1e-6)


_ALSO_LONG = pytest.mark.long   # one compile each; reinforce and baseline (a critic) stay in make test


@pytest.mark.parametrize("name", ["reinforce", pytest.param("reward_to_go", marks=_ALSO_LONG), "baseline",
                                  pytest.param("time_baseline", marks=_ALSO_LONG),
                                  pytest.param("eligibility", marks=_ALSO_LONG)])
def test_training_on_tabular_mdp_improves_exact_return(name):
    cfg = _cfg(objective=OBJECTIVES[name], num_iterations=60, eval_every=60,
               hparams=HParams(lr=0.05 if name != "eligibility" else 0.2, gamma=1.0))
    params, metrics = jax.jit(make_train(cfg))(jax.random.PRNGKey(1))
    mdp = cfg.env.unwrapped.mdp
    j0 = float(tabular.finite_horizon_return(mdp, jnp.zeros(12), H))
    j1 = float(tabular.finite_horizon_return(mdp, params["policy"], H))
    jstar = _exact_ascent_optimum()
    assert j1 > j0 + 0.3 * (jstar - j0), (name, j0, j1, jstar)


@functools.lru_cache(maxsize=None)
def _exact_ascent_optimum():
    """J after 300 steps of exact gradient ascent on the exact finite-horizon J (the scale of the
    improvement test); one jitted loop, computed once per worker (eagerly it took minutes)."""
    mdp = _cfg().env.unwrapped.mdp
    ascend = jax.jit(lambda th: jax.lax.fori_loop(
        0, 300, lambda i, t: t + 0.5 * tabular.finite_horizon_gradient(mdp, t, H), th))
    return float(tabular.finite_horizon_return(mdp, ascend(jnp.zeros(12)), H))


@pytest.mark.long   # three trainings; test_method_pairs runs each critic code path in make test
def test_critic_objectives_improve_on_tabular_mdp():
    for name in ("actor_critic", "gae", "ppo"):
        cfg = _cfg(objective=OBJECTIVES[name], episodic=False, num_steps=10, num_iterations=60,
                   eval_every=60, num_epochs=2 if name == "ppo" else 1,
                   num_minibatches=2 if name == "ppo" else 1,
                   hparams=HParams(lr=0.05, gamma=0.9, lam=0.9))
        params, _ = jax.jit(make_train(cfg))(jax.random.PRNGKey(2))
        mdp = cfg.env.unwrapped.mdp
        j0 = float(tabular.finite_horizon_return(mdp, jnp.zeros(12), H))
        j1 = float(tabular.finite_horizon_return(mdp, params["policy"], H))
        assert j1 > j0 + 0.1, (name, j0, j1)
