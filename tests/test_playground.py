"""MuJoCo Playground's DM Control suite through pgjax.envs.playground: the adapter speaks Brax's
protocol and keeps termination and truncation apart (checked against Playground's own wrappers),
the presets are Playground's published settings scaled as stated, a missing install and a failed
model fetch are each one line."""
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax import envs
from pgjax.cli import main
from pgjax.envs import playground
from pgjax.registry import methods, presets

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

needs_playground = pytest.mark.skipif(not playground.installed(), reason=f"MuJoCo Playground: {playground.INSTALL}")

TASK = "PendulumSwingup"   # the cheapest DM Control task to compile (benchmarks/playground_backends.py)
L, T, B, NAN_AT = 4, 11, 2, 6   # time limit, steps, envs; env 0's physics is made NaN before step NAN_AT


def _nan_qvel(data, t):
    bad = (t == NAN_AT) & (jnp.arange(B) == 0)
    return data.replace(qvel=jnp.where(bad[:, None], jnp.nan, data.qvel))


class _Walk:
    """Playground's env interface on a 1-D walk, x ← x + a from x = 0 (``data`` = {"x"}), ending when
    x ≥ 3: the adapter and pgjax's wrappers without MJX's compile."""
    action_size, observation_size = 1, 1

    def reset(self, rng):
        from mujoco_playground import State   # deferred like the adapter's import: the optional suite
        return State(data={"x": jnp.zeros(())}, obs=jnp.zeros((1,)), reward=jnp.zeros(()), done=jnp.zeros(()),
                     metrics={"x": jnp.zeros(())}, info={"rng": rng})

    def step(self, state, action):
        x = state.data["x"] + action[0]
        return state.replace(data={"x": x}, obs=x[None], reward=x, done=(x >= 3).astype(jnp.float32),
                             metrics={"x": x})


@needs_playground
def test_the_adapter_keeps_termination_and_truncation_apart_on_a_toy_playground_env():
    """Env 0 walks (a = 1) and ends its episode at step 3 each time (terminated); env 1 stands (a = 0)
    and is cut at the time limit 4 (truncated); a Python counter is the reference, and the true final
    observation survives the auto-reset in ``info["next_obs"]``."""
    env = envs.wrap_for_training(playground.PlaygroundEnv(_Walk()), 4)
    acts = jnp.array([[1.0], [0.0]])

    def roll(s, _):
        s = jax.vmap(env.step)(s, acts)
        return s, (s.done, s.info["truncation"], s.info["next_obs"][:, 0], s.obs[:, 0])
    s0 = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    done, trunc, next_x, x = map(np.asarray, jax.jit(lambda s: jax.lax.scan(roll, s, None, 9)[1])(s0))
    t = np.arange(1, 10)
    np.testing.assert_array_equal(done[:, 0], t % 3 == 0)
    np.testing.assert_array_equal(trunc[:, 0], np.zeros(9))
    np.testing.assert_array_equal(done[:, 1], t % 4 == 0)
    np.testing.assert_array_equal(trunc[:, 1], t % 4 == 0)
    np.testing.assert_array_equal(next_x[:, 0], (t - 1) % 3 + 1)       # 1, 2, 3, 1, 2, 3, …: s' before reset
    np.testing.assert_array_equal(x[:, 0], np.where(t % 3 == 0, 0, t % 3))  # the reset observation at an end
    assert isinstance(s0.pipeline_state, dict) and set(s0.info) >= {"rng", "truncation", "next_obs"}


# Compiles two MJX rollouts: about 24 s cold, 12 s warm on 2 cores, so `make test-long`;
# test_the_adapter_keeps_termination_and_truncation_apart_on_a_toy_playground_env keeps the promise
# in make test (the same adapter and wrappers, no MJX).
@pytest.mark.long
@needs_playground
def test_adapter_matches_playgrounds_own_wrappers_and_keeps_truncation_apart():
    """pgjax's wrapped env against Playground's ``wrap_for_brax_training`` (same reset keys, same
    actions): equal obs, rewards and done; Playground's own count of finished episodes
    (``AutoResetWrapper_done_count``) equals the sum of pgjax's ``done``; ``truncation`` is 1 exactly
    where a Python step counter reaches the time limit, and 0 at the NaN divergence (termination)."""
    from mujoco_playground import wrapper   # deferred like the adapter's import: the optional suite
    ours = envs.make(TASK, episode_length=L)
    theirs = wrapper.wrap_for_brax_training(ours.unwrapped.playground_env, episode_length=L)
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (T, B, ours.action_size), minval=-1.0, maxval=1.0)

    def roll_ours():
        s = jax.vmap(ours.reset)(jax.vmap(jax.random.split)(keys)[..., 1])   # the keys Playground's reset uses

        def one(s, xs):
            t, a = xs
            s = jax.vmap(ours.step)(s.replace(pipeline_state=_nan_qvel(s.pipeline_state, t)), a)
            return s, (s.obs, s.reward, s.done, s.info["truncation"], s.info["next_obs"])
        return jax.lax.scan(one, s, (jnp.arange(T), actions))[1]

    def roll_theirs():
        s = theirs.reset(keys)

        def one(s, xs):
            t, a = xs
            s = theirs.step(s.replace(data=_nan_qvel(s.data, t)), a)
            return s, (s.obs, s.reward, s.done, s.info["AutoResetWrapper_done_count"])
        return jax.lax.scan(one, s, (jnp.arange(T), actions))[1]

    obs, reward, done, trunc, next_obs = map(np.asarray, jax.jit(roll_ours)())
    p_obs, p_reward, p_done, p_count = map(np.asarray, jax.jit(roll_theirs)())
    np.testing.assert_allclose(obs, p_obs, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(reward, p_reward, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(done, p_done)
    np.testing.assert_array_equal(np.cumsum(done, axis=0), p_count)
    expect_trunc = np.zeros((T, B))
    for b in range(B):
        since_reset = 0
        for t in range(T):
            since_reset += 1
            diverged = b == 0 and t == NAN_AT
            expect_trunc[t, b] = since_reset == L and not diverged
            if since_reset == L or diverged:
                since_reset = 0
    assert expect_trunc.sum() >= 3
    np.testing.assert_array_equal(trunc, expect_trunc)
    assert done[NAN_AT, 0] == 1 and trunc[NAN_AT, 0] == 0              # terminated, not truncated
    assert np.isnan(next_obs[NAN_AT, 0]).any() and np.isfinite(obs[NAN_AT, 0]).all()  # true s' kept; reset obs
    np.testing.assert_array_equal(np.maximum(trunc, done), done)       # truncation ⊂ done


@needs_playground
def test_presets_are_playgrounds_published_ppo_settings_scaled_to_the_cpu():
    """The kept settings equal ``brax_ppo_config``'s for every task; the scaled ones follow the rule
    the preset states (envs ÷ 32, one unroll per env per update, minibatches of 16 envs)."""
    from mujoco_playground.config import dm_control_suite_params   # deferred: the optional suite
    for name in playground.TASKS:
        c = dm_control_suite_params.brax_ppo_config(name)
        p = presets.resolve(name, "ppo")
        assert (p["gamma"], p["lr"], p["ent_coef"], p["reward_scale"]) == (
            c.discounting, c.learning_rate, c.entropy_cost, c.reward_scaling), name
        assert (p["num_steps"], p["num_epochs"], p["episode_length"], p["normalize_obs"]) == (
            c.unroll_length, c.num_updates_per_batch, c.episode_length, c.normalize_observations), name
        assert c.action_repeat == 1, name   # pgjax's time limit counts env steps
        assert p["num_envs"] == c.num_envs // 32 and p["num_envs"] // p["num_minibatches"] == 16, name
        assert p["backend"] == playground.IMPLS[0] == "jax"
        assert methods.refusal("apg", name) and not methods.refusal("ppo", name)


@needs_playground
def test_warp_installed_with_playground_leaves_mjx_on_its_jax_implementation_on_the_cpu():
    """Playground brings warp-lang; pgjax keeps it out of MJX's import (2 s of every command:
    ``envs._quiet``), warp stays importable, and MJX (what Brax's mjx backend builds on) builds
    jax-implementation models."""
    import mujoco
    from mujoco import mjx
    import mujoco.mjx.warp as mjx_warp
    assert not mjx_warp.WARP_INSTALLED
    r = subprocess.run([sys.executable, "-c", "import sys, pgjax.envs; print('warp' in sys.modules)"],
                       capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=ROOT), check=True)
    assert r.stdout.strip() == "False" and "Failed to import" not in r.stdout + r.stderr
    import warp  # noqa: F401   (installed, and importable once MJX has been imported)
    m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><joint/><geom size='.1'/></body></worldbody></mujoco>")
    assert mjx.put_model(m).impl.value == "jax"
    assert envs.make("inverted_pendulum", wrap=False).sys.impl.value == "jax"


@needs_playground
def test_a_row_builds_a_config_whose_env_speaks_brax_protocol():
    """``make_config`` on a Playground row: the adapted env's reset/step trace (eval_shape only) to a
    Brax ``State`` with Playground's ``data`` as ``pipeline_state``, on MJX's jax implementation."""
    from brax.envs.base import State
    cfg = presets.make_config("CartpoleBalance", "ppo", num_envs=2, num_minibatches=1, num_iterations=1,
                              eval_every=1, eval_envs=1, episode_length=8, num_steps=4)
    bare = cfg.env.unwrapped
    assert isinstance(bare, playground.PlaygroundEnv) and bare.playground_env.mjx_model.impl.value == "jax"
    s = jax.eval_shape(cfg.env.reset, jax.random.PRNGKey(0))
    s2 = jax.eval_shape(cfg.env.step, s, jnp.zeros((bare.action_size,)))
    assert isinstance(s2, State) and s2.obs.shape == (bare.observation_size,) == (5,)
    assert type(s2.pipeline_state).__name__ == "Data" and {"truncation", "next_obs", "steps"} <= set(s2.info)


def test_without_playground_its_rows_say_how_to_install_it_in_one_line(monkeypatch, capsys, tmp_path):
    """With ``mujoco_playground`` unimportable the rows are refused for every method, in one line
    naming the pip command, before any output; ``envs.make`` says the same (``ValueError``)."""
    monkeypatch.setitem(__import__("sys").modules, "mujoco_playground", None)   # as if not installed
    assert not playground.installed() and playground.INSTALL in playground.not_installed_reason()
    for name, what in playground.TASKS.items():
        monkeypatch.setitem(envs.ENVS, name, envs._playground_row(name, what))
    assert all(playground.INSTALL in methods.refusal(m, "CartpoleBalance") for m in methods.METHODS)
    out = tmp_path / "run"
    assert main(["train", "--env", "CartpoleBalance", "--method", "ppo", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pgjax: error: ") and playground.INSTALL in err[0], err
    assert not out.exists()
    with pytest.raises(ValueError, match=r"pip install 'pgjax\[playground\]'"):
        envs.make("HopperHop", wrap=False)


@needs_playground
def test_a_task_whose_models_must_be_fetched_is_refused_in_one_line_offline(monkeypatch, capsys, tmp_path):
    """A locomotion task with no mujoco_menagerie yet and a fetch that fails (no network): one
    ``ValueError`` line saying what was fetched and why it failed; Playground's progress output and
    error prints are swallowed; its clone was the thing that was tried."""
    from mujoco_playground._src import mjx_env   # deferred: the optional suite
    tried = []

    def no_network(url, path, sha):
        tried.append(url)
        raise subprocess.CalledProcessError(128, ["git", "clone", url])
    monkeypatch.setattr(mjx_env, "EXTERNAL_DEPS_PATH", type(mjx_env.EXTERNAL_DEPS_PATH)(tmp_path / "deps"))
    monkeypatch.setattr(mjx_env, "MENAGERIE_PATH", type(mjx_env.MENAGERIE_PATH)(tmp_path / "deps" / "menagerie"))
    monkeypatch.setattr(mjx_env, "_clone_with_progress", no_network)
    with pytest.raises(ValueError) as e:
        playground.load("Go1JoystickFlatTerrain")
    msg = str(e.value)
    assert "\n" not in msg and "mujoco_menagerie" in msg and "CalledProcessError" in msg, msg
    assert tried and "mujoco_menagerie" in tried[0]
    captured = capsys.readouterr()
    assert captured.out == captured.err == ""
    with pytest.raises(ValueError, match="no env 'CartpoleBalanse'"):
        playground.load("CartpoleBalanse")


def test_a_playground_task_without_a_row_is_refused_in_one_line_naming_the_rows(capsys, tmp_path):
    assert main(["train", "--env", "Go1JoystickFlatTerrain", "--out", str(tmp_path / "o")]) == 2
    (err,) = capsys.readouterr().err.strip().splitlines()
    assert "is a MuJoCo Playground task without a pgjax row" in err and "CartpoleBalance" in err, err
    assert not (tmp_path / "o").exists()


@needs_playground
def test_a_shrunk_dm_control_run_trains_through_the_cli(tmp_path):
    """`pgjax train --env CartpoleBalance` shrunk (2 envs, 2 iterations): it compiles and writes its
    artefacts. About 37 s on 2 cores from a cold cache with make test's LLVM -O0 (110 s at XLA's
    default; MJX compiles slowly), so it is make test's one DM Control run."""
    argv = ["train", "--env", "CartpoleBalance", "--method", "ppo", "--out", str(tmp_path / "r"), "--quiet",
            "--num-envs", "2", "--num-steps", "4", "--num-iterations", "2", "--eval-every", "1",
            "--eval-envs", "1", "--episode-length", "8", "--num-minibatches", "1", "--num-epochs", "1",
            "--hidden", "4", "--critic-hidden", "4"]
    assert main(argv) == 0
    assert (tmp_path / "r" / "metrics.csv").read_text().count("\n") == 3   # header + 2 iterations
