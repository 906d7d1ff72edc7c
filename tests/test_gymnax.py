"""gymnax's tasks through pgjax: the adapter against gymnax's own auto-resetting ``step`` (its
terminated/truncated flags, its env state's ``time`` counter, its ``info["final_observation"]``),
the one-line refusal when gymnax is missing, and a shrunk CartPole-v1 PPO run from the CLI."""
import json
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax import envs
from pgjax.cli import main
from pgjax.envs import gymnax as gx
from pgjax.registry import methods, presets

gymnax = pytest.importorskip("gymnax")  # the `gymnax` extra (make venv installs it)


def _side_by_side(limit: int, actions):
    """Step pgjax's wrapped CartPole-v1 (time limit ``limit``) and gymnax's own ``step`` (its
    ``max_steps_in_episode`` = ``limit``) from the same gymnax state through the first episode's end;
    per step: (ours, theirs) for done, truncation, next obs, reward, step counter."""
    ref_env, ref_params = gymnax.make("CartPole-v1")
    ref_params = ref_params.replace(max_steps_in_episode=limit)
    env = envs.make("CartPole-v1", episode_length=limit)
    state = env.reset(jax.random.PRNGKey(3))
    first_obs = state.obs
    ref_state = state.pipeline_state
    step, ref_step = jax.jit(env.step), jax.jit(ref_env.step)
    rows = []
    for t, a in enumerate(actions):
        # CartPole's transition draws nothing from the key: the two sides step the same dynamics.
        obs, ref_state_next, r, term, trunc, info = ref_step(jax.random.PRNGKey(t), ref_state, a, ref_params)
        state = step(state, jnp.int32(a))
        rows.append(dict(done=(float(state.done), float(term | trunc)),
                         truncation=(float(state.info["truncation"]), float(trunc & ~term)),
                         next_obs=(np.asarray(state.info["next_obs"]), np.asarray(info["final_observation"])),
                         reward=(float(state.reward), float(r)),
                         # gymnax's counter before its reset: the state it would have stepped to
                         steps=(int(state.info["steps"]), int(ref_state.time) + 1),
                         term=bool(term), trunc=bool(trunc)))
        ref_state = ref_state_next
        if term | trunc:
            return rows, state, first_obs
    raise AssertionError(f"no episode end within {len(actions)} steps")


def _check(rows):
    for t, row in enumerate(rows):
        for k in ("done", "truncation", "reward", "steps"):
            assert row[k][0] == row[k][1], (t, k, row[k])
        # the same float32 dynamics compiled in two programs: equal up to rounding
        np.testing.assert_allclose(row["next_obs"][0], row["next_obs"][1], rtol=1e-6, atol=1e-6, err_msg=f"step {t}")


def test_an_episode_that_terminates_matches_gymnax():
    rows, state, first_obs = _side_by_side(500, [1] * 100)     # pushing right: the pole falls
    _check(rows)
    assert rows[-1]["term"] and not rows[-1]["trunc"] and len(rows) < 500
    assert float(state.info["truncation"]) == 0.0 and float(state.done) == 1.0
    np.testing.assert_array_equal(state.obs, first_obs)         # Brax's auto-reset: its first start


def test_an_episode_truncated_at_the_limit_matches_gymnax():
    rows, state, first_obs = _side_by_side(12, [0, 1] * 50)     # alternating: upright for 12 steps
    _check(rows)
    assert len(rows) == 12 and rows[-1]["trunc"] and not rows[-1]["term"]
    assert float(state.info["truncation"]) == 1.0 and float(state.done) == 1.0
    # bootstrapping reads the true final observation, not the auto-reset one
    assert not np.array_equal(state.info["next_obs"], state.obs)
    np.testing.assert_array_equal(state.obs, first_obs)


def test_terminating_on_the_limit_step_is_termination_as_in_brax():
    n = len(_side_by_side(500, [1] * 100)[0])                 # the step at which pushing right ends it
    rows, state, _ = _side_by_side(n, [1] * 100)
    _check(rows)
    assert rows[-1]["term"] and rows[-1]["trunc"]              # gymnax raises both flags
    assert float(state.info["truncation"]) == 0.0               # no bootstrap through a terminal state


def test_the_adapter_counts_with_gymnax_and_keeps_drawing_fresh_randomness():
    """gymnax's own ``time`` in the adapter's state equals the wrapper's step count; after an
    auto-reset the key in ``info["rng"]`` goes on (it is not restored with the first start)."""
    env = envs.make("Asterix-MinAtar", episode_length=5)
    state = env.reset(jax.random.PRNGKey(0))
    step = jax.jit(env.step)
    keys = []
    for t in range(11):
        state = step(state, jnp.int32(t % 5))
        keys.append(np.asarray(state.info["rng"]))
        steps = int(state.info["steps"])
        assert int(state.pipeline_state.time) == (0 if float(state.done) else steps), t
    assert len({k.tobytes() for k in keys}) == len(keys)
    assert state.obs.shape == (400,) and state.obs.dtype == jnp.float32


def test_gymnax_rows_run_every_method_or_refuse_it_in_one_line():
    for name in gx.TASKS:
        row = envs.spec(name)
        assert row.action_space == envs.DISCRETE and not row.unavailable
        assert methods.refusal("apg", name).startswith("apg needs continuous actions")
        assert [m for m in methods.METHODS if methods.refusal(m, name)] == ["apg"]


def test_a_missing_gymnax_is_one_line_saying_how_to_install_it(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "six", None)      # what a clean venv with gymnax 1.0.1 lacks
    why = gx.missing()
    assert why == f"six is not installed; install with: {gx.INSTALL}"
    monkeypatch.setitem(sys.modules, "gymnax", None)
    assert gx.missing() == f"gymnax and six are not installed; install with: {gx.INSTALL}"
    monkeypatch.setitem(envs.ENVS, "CartPole-v1", envs._gymnax_row("CartPole-v1", gx.TASKS["CartPole-v1"]))
    assert main(["train", "--env", "CartPole-v1", "--method", "ppo", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and gx.INSTALL in err[0] and "Traceback" not in err[0], err
    with pytest.raises(ImportError, match="pip install"):
        gx.GymnaxEnv("CartPole-v1")


def test_shrunk_cartpole_ppo_trains_from_the_cli(tmp_path):
    """``pgjax train --env CartPole-v1 --method ppo`` shrunk to 2 × 200 env steps (a few seconds warm);
    the full preset (500 in 100k steps) is tests/test_gymnax.py::test_cartpole_preset_reaches_500."""
    out = tmp_path / "run"
    assert main(["train", "--env", "CartPole-v1", "--method", "ppo", "--num-envs", "5", "--num-steps", "20",
                 "--num-iterations", "4", "--eval-every", "2", "--eval-envs", "2", "--episode-length", "50",
                 "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "finished", summary


@pytest.mark.long
def test_cartpole_preset_reaches_500(tmp_path):
    """The CartPole-v1 preset (rejax's PPO settings, 100k steps): 30 s cold, 12 s warm on 2 cores; the
    cheap sibling in make test is test_shrunk_cartpole_ppo_trains_from_the_cli."""
    out = tmp_path / "run"
    assert main(["train", "--env", "CartPole-v1", "--method", "ppo", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["eval_return_mean"] == 500.0, summary


def _trace_every_method(env):
    """Trace (no XLA compile) init and one chunk of every accepted method on ``env``, shrunk."""
    from pgjax.agents.train import make_parts
    for m in methods.METHODS:
        if methods.refusal(m, env):
            continue
        kw = dict(num_envs=2, num_iterations=1, eval_every=1, eval_envs=1, episode_length=8)
        keys = presets.applicable(env, m)
        kw.update({k: v for k, v in dict(num_steps=4, num_epochs=1, num_minibatches=1, critic_epochs=1,
                                         critic_minibatches=1).items() if k in keys})
        cfg = presets.make_config(env, m, **kw)
        init, run_chunk = make_parts(cfg)
        runner = jax.eval_shape(init, jax.random.PRNGKey(0), cfg.hparams)
        _, metrics = jax.eval_shape(run_chunk, runner, cfg.hparams)
        assert metrics["eval_return"].shape == (1,), m


def test_every_accepted_method_traces_on_cartpole():
    _trace_every_method("CartPole-v1")


@pytest.mark.long
@pytest.mark.parametrize("env", [e for e in gx.TASKS if e != "CartPole-v1"])
def test_every_accepted_method_traces_on_the_other_gymnax_tasks(env):
    """6-25 s each on 2 cores (MinAtar's steps trace slower); make test's sibling traces CartPole-v1."""
    _trace_every_method(env)


def test_the_conv_policy_is_a_distribution_over_the_actions_of_a_numpy_convolution():
    """``categorical_conv_policy`` (benchmarks/minatar_policy.py's other side): its logits equal a
    direct numpy 'SAME' convolution + ReLU + MLP, and its probabilities sum to 1."""
    from pgjax.core import networks
    from pgjax.core.policies import categorical_conv_policy
    shape, actions = (5, 4, 3), 4
    pol = categorical_conv_policy(shape, actions, channels=(2,), hidden=(6,))
    params = pol.init(jax.random.PRNGKey(0))
    obs = jax.random.uniform(jax.random.PRNGKey(1), (int(np.prod(shape)),))
    x = np.pad(np.asarray(obs).reshape(shape), ((1, 1), (1, 1), (0, 0)))
    w, b = (np.asarray(params["conv"][0][k]) for k in ("w", "b"))
    h = np.array([[np.einsum("ijc,ijco->o", x[r:r + 3, c:c + 3], w) for c in range(shape[1])]
                  for r in range(shape[0])]) + b
    z = np.maximum(h, 0).reshape(-1)
    (l1, l2) = params["mlp"]
    ref = np.maximum(z @ np.asarray(l1["w"]) + np.asarray(l1["b"]), 0) @ np.asarray(l2["w"]) + np.asarray(l2["b"])
    np.testing.assert_allclose(pol.dist(params, obs), ref, rtol=1e-5, atol=1e-6)
    logp = np.array([pol.log_prob(params, obs, a) for a in range(actions)])
    np.testing.assert_allclose(np.exp(logp).sum(), 1.0, rtol=1e-6)
    assert 0 <= int(pol.sample(params, obs, jax.random.PRNGKey(2))) < actions
    assert networks.conv_apply(params, obs, shape).shape == (actions,)
