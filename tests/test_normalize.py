"""Observation normalisation (``pgjax.core.normalize``) against numpy, and in the run: carried in the
``Runner``, applied in rollouts and evaluation, checkpointed and resumed exactly; reward scaling."""
import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax.core import normalize
from pgjax.registry import presets
from pgjax.runner import runs
from pgjax.cli import main
from pgjax.agents.rollout import evaluate
from pgjax.agents.train import make_parts, make_train
from pgjax.runner.sweep import sweep_seeds


def _np_stats(x, k=1):
    x = np.asarray(x, np.float64).reshape((-1,) + x.shape[x.ndim - k:])
    return len(x), x.mean(0), x.var(0)


def _check(stats, x, rtol=1e-5):
    n, mean, var = _np_stats(x)
    assert float(stats.count) == n
    np.testing.assert_allclose(stats.mean, mean, rtol=rtol, atol=1e-4)
    np.testing.assert_allclose(normalize.variance(stats), var, rtol=rtol)


def _batch(seed, shape, loc=3.0):
    r = np.random.default_rng(seed)
    return (loc + r.standard_normal(shape) * np.array([0.5, 2.0, 10.0])).astype(np.float32)


def test_statistics_equal_numpy_single_merged_and_many_batches():
    s0 = normalize.init(jax.ShapeDtypeStruct((3,), jnp.float32))
    assert float(s0.count) == 0
    np.testing.assert_array_equal(normalize.normalize(s0, jnp.array([1.0, -2.0, 3.0])), [1.0, -2.0, 3.0])
    a, b = _batch(0, (7, 5, 3)), _batch(1, (2, 11, 3), loc=-4.0)      # [T, B, obs], sizes 35 and 22
    _check(normalize.update(s0, a), a)
    merged = normalize.merge(normalize.batch_stats(a, 1), normalize.batch_stats(b, 1))
    _check(merged, np.concatenate([a.reshape(-1, 3), b.reshape(-1, 3)]))
    _check(normalize.update(normalize.update(s0, a), b), np.concatenate([a.reshape(-1, 3), b.reshape(-1, 3)]))
    # many small batches of varying size, far from zero mean (the one-pass formula would cancel)
    rng = np.random.default_rng(2)
    parts = [_batch(10 + i, (int(rng.integers(1, 6)), 3), loc=1000.0) for i in range(60)]
    step = jax.jit(normalize.update)
    s = s0
    for p in parts:
        s = step(s, p)
    _check(s, np.concatenate(parts), rtol=1e-4)
    z = normalize.normalize(s, np.concatenate(parts))
    np.testing.assert_allclose(np.mean(z, 0), 0.0, atol=1e-3)
    np.testing.assert_allclose(np.std(z, 0), 1.0, rtol=1e-3)
    with pytest.raises(ValueError, match="sample shape"):
        normalize.update(s0, np.zeros((4, 2), np.float32))
    with pytest.raises(TypeError, match="flat float array"):
        normalize.init({"features": jnp.zeros((3, 2)), "mask": jnp.ones(3, bool)})


def test_vmapped_over_seeds_equals_a_loop_and_matches_brax():
    batches = np.stack([_batch(i, (6, 4, 3), loc=float(i)) for i in range(3)])
    s0 = normalize.init(jnp.zeros(3))
    stacked = jax.tree.map(lambda x: jnp.stack([x] * 3), s0)
    v = jax.jit(jax.vmap(lambda s, b: normalize.update(normalize.update(s, b), 2.0 * b)))(stacked, batches)
    for i in range(3):
        one = normalize.update(normalize.update(s0, batches[i]), 2.0 * batches[i])
        for x, y in zip(jax.tree.leaves(one), jax.tree.leaves(v)):
            np.testing.assert_allclose(y[i], x, rtol=1e-6)
    rs = pytest.importorskip("brax.training.acme.running_statistics")
    b = rs.update(rs.update(rs.init_state(jnp.zeros(3)), batches[0]), 2.0 * batches[0])
    one = normalize.update(normalize.update(s0, batches[0]), 2.0 * batches[0])
    np.testing.assert_allclose(one.mean, b.mean, rtol=1e-5)
    np.testing.assert_allclose(np.sqrt(normalize.variance(one)), b.std, rtol=1e-5)


def _lqr(**kw):
    base = dict(normalize_obs=True, num_envs=8, num_steps=16, num_iterations=4, eval_every=2,
                eval_envs=4, episode_length=20)
    return presets.make_config("lqr", "gae", **dict(base, **kw))


def test_a_normalising_lqr_run_moves_the_stats_stays_finite_and_evaluates_normalised():
    cfg = _lqr()
    params, m = sweep_seeds(make_train(cfg), seed=0, num_seeds=2)
    st = m["obs_stats"]
    assert np.all(np.asarray(st.count) == 4 * 8 * 16)
    assert np.all(np.abs(np.asarray(st.mean)) > 0) and np.all(np.asarray(normalize.variance(st)) != 1.0)
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves((params, m)))
    assert not np.allclose(st.mean[0], st.mean[1])   # each seed keeps its own stats
    # the chunk's evaluation acts on observations normalised with the runner's current stats
    init, run_chunk = make_parts(cfg)
    runner, out = jax.jit(run_chunk)(init(jax.random.PRNGKey(5), cfg.hparams), cfg.hparams)
    ev = lambda pol: evaluate(cfg.env, pol, runner.params["policy"], jax.random.fold_in(runner.key, 7),
                              cfg.eval_envs, cfg.eval_steps, cfg.action_to_env)
    np.testing.assert_allclose(out["eval_return"], ev(normalize.normalized_policy(cfg.policy, runner.obs_stats)),
                               rtol=1e-5)
    assert not np.allclose(out["eval_return"], ev(cfg.policy))
    off = presets.make_config("lqr", "gae", num_envs=8, num_iterations=2, eval_every=2)
    assert not off.normalize_obs and jax.eval_shape(make_parts(off)[0], jax.random.PRNGKey(0),
                                                    off.hparams).obs_stats is None


@pytest.mark.long   # a Brax compile; the LQR run keeps normalisation in training in make test
def test_a_short_normalising_brax_run_on_spring():
    pytest.importorskip("brax")
    cfg = presets.make_config("inverted_pendulum", "ppo", backend="spring", normalize_obs=True,
                              num_envs=4, num_steps=8, num_iterations=2, eval_every=2, eval_envs=2,
                              episode_length=20, num_epochs=1, num_minibatches=1, hidden=(8,))
    params, m = jax.jit(make_train(cfg))(jax.random.PRNGKey(0))
    assert float(m["obs_stats"].count) == 2 * 4 * 8 and np.any(np.asarray(m["obs_stats"].m2) > 0)
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves((params, m)))


def test_normalize_obs_is_refused_where_it_cannot_apply():
    with pytest.raises(presets.ConfigError, match="per-action features"):
        presets.make_config("tabular", "gae", normalize_obs=True)
    with pytest.raises(presets.ConfigError, match="not used by apg"):
        presets.make_config("lqr", "apg", normalize_obs=True)
    with pytest.raises(presets.ConfigError, match="reward_scale must be > 0"):
        presets.make_config("tabular", "gae", reward_scale=0.0)
    assert "normalize_obs" in presets.make_config("inverted_pendulum", "ppo").recipe["settings"]


def _argv(out, extra=()):
    return ["train", "--env", "lqr", "--method", "gae", "--normalize-obs", "--seeds", "2",
            "--num-envs", "8", "--num-steps", "16", "--episode-length", "20", "--iterations", "6",
            "--eval-every", "2", "--eval-envs", "4", "--out", str(out), "--quiet", *extra]


class Crash(BaseException):
    pass


def _crash_after(k, done):
    if done == k:
        raise Crash


@pytest.mark.long   # two runs compiled; resume identity itself is in test_runs
def test_checkpoint_holds_the_stats_and_resume_is_identical(tmp_path, monkeypatch):
    ref, out = tmp_path / "ref", tmp_path / "run"
    assert main(_argv(ref)) == 0
    real = runs.run
    monkeypatch.setattr(runs, "run", functools.partial(real, on_chunk=functools.partial(_crash_after, 1)))
    with pytest.raises(Crash):
        main(_argv(out))
    monkeypatch.setattr(runs, "run", real)
    _, _, state, _ = runs.load_run(str(out))
    assert np.all(np.asarray(state["groups"][0].obs_stats.count) == 2 * 8 * 16)   # saved after chunk 1
    assert main(["train", "--resume", str(out), "--quiet"]) == 0
    assert (out / "metrics.csv").read_bytes() == (ref / "metrics.csv").read_bytes()
    final = lambda d: jax.tree.map(np.asarray, [(g.params, g.obs_stats) for g in runs.load_run(str(d))[2]["groups"]])
    assert jax.tree.all(jax.tree.map(np.array_equal, final(out), final(ref)))
    assert final(ref)[0][1].count[0] == 6 * 8 * 16
    assert main(["eval", str(ref), "--episodes", "4"]) == 0
    assert json.loads((ref / "eval.json").read_text())["finite"]


def test_reward_scale_multiplies_what_the_estimator_sees_not_the_reported_returns():
    """reward_to_go has no advantage normalisation: ×2 rewards is exactly ×2 policy loss and
    gradient at the first iteration (the rollout is the same); train_return stays the env's."""
    cfg = presets.make_config("tabular", "reward_to_go", num_envs=8, num_iterations=1, eval_every=1)
    train = jax.jit(make_train(cfg))

    def first(scale):
        _, m = train(jax.random.PRNGKey(3), cfg.hparams._replace(reward_scale=scale))
        return {k: float(m["iter"][k][0]) for k in ("policy_loss", "grad_norm", "train_return", "reward_per_step")}
    one, two = first(1.0), first(2.0)
    assert one["policy_loss"] != 0
    np.testing.assert_allclose(two["policy_loss"], 2 * one["policy_loss"], rtol=1e-6)
    np.testing.assert_allclose(two["grad_norm"], 2 * one["grad_norm"], rtol=1e-6)
    assert two["train_return"] == one["train_return"] and two["reward_per_step"] == one["reward_per_step"]
