"""Every (env, method) pair of `pgjax list` trains one short iteration or is refused in one line
(split from test_methods.py so that pytest-xdist's per-file scheduling can balance the two)."""
import os

import jax
import pytest

from pgjax import envs
from pgjax.envs import gymnax as gymnax_tasks
from pgjax.registry import methods
from pgjax.registry import presets
from pgjax.cli import main
from pgjax.cli.listing import list_text

ALL_PAIRS = os.environ.get("PGJAX_ALL_PAIRS") == "1"  # every Brax pair too (slow: each compiles a Brax env)
# gymnax's tasks trace and train every method in tests/test_gymnax.py (CartPole-v1 in make test)
OWN_ENVS = [n for n, e in envs.ENVS.items() if not e.backends and n not in gymnax_tasks.TASKS]
TINY = dict(num_envs=2, num_iterations=1, eval_every=1, eval_envs=1)


def _tiny(env, method):
    s = dict(TINY)
    keys = presets.applicable(env, method)
    if "num_steps" in keys:
        s["num_steps"] = 4
    if "num_minibatches" in keys:
        s.update(num_epochs=1, num_minibatches=1)
    if "critic_minibatches" in keys:
        s.update(critic_epochs=1, critic_minibatches=1)
    if env not in ("two_action",):
        s["episode_length"] = 8 if env != "tetris" else 4
    if "hidden" in keys:
        s["hidden"] = (4,)
    return s


def _argv(env, method, out):
    argv = ["train", "--env", env, "--method", method, "--out", str(out), "--quiet", "--cache", ""]
    for k, v in _tiny(env, method).items():
        argv += [f"--{k.replace('_', '-')}", ",".join(map(str, v)) if isinstance(v, tuple) else str(v)]
    return argv


PAIRS = [(e, m) for e in envs.ENVS for m in methods.METHODS]


def test_refused_pairs_are_listed_and_refused_in_one_line(capsys, tmp_path):
    refused = [(e, m) for e, m in PAIRS if methods.refusal(m, e)]
    assert ("tabular", "apg") in refused and ("lqr", "apg") not in refused
    listing = list_text()
    for e, m in refused:
        assert f"{e} × {m}:" in listing
        assert main(_argv(e, m, tmp_path / f"{e}-{m}")) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("pgjax: error: ") and "Traceback" not in err[0]
        assert not (tmp_path / f"{e}-{m}").exists()  # refused before any output or compilation


def _trace(env, method, **extra):
    """Trace (no XLA compile) init + one chunk: every Python-level error of the pair shows here."""
    from pgjax.agents.train import make_parts
    cfg = presets.make_config(env, method, **_tiny(env, method), **extra)
    init, run_chunk = make_parts(cfg)
    runner = jax.eval_shape(init, jax.random.PRNGKey(0), cfg.hparams)
    _, metrics = jax.eval_shape(run_chunk, runner, cfg.hparams)
    assert metrics["eval_return"].shape == (1,)


# The natural-gradient code paths through the CLI: an optimiser with extra args and its own update
# rule, and the empirical-Fisher one. Monte Carlo (reinforce) and minibatched optax (ppo) train
# through the CLI in test_sweep.py / test_runs.py; the others on the tabular MDP in test_train.py /
# test_natural_train.py; every method is traced below.
TRAINED = ("trpo", "npg_empirical")


def test_methods_of_each_code_path_train_one_iteration_on_the_tabular_mdp(tmp_path):
    for m in TRAINED:
        assert main(_argv("tabular", m, tmp_path / m)) == 0, m
        assert (tmp_path / m / "summary.json").exists()
    for m in methods.METHODS:
        if m not in TRAINED and not methods.refusal(m, "tabular"):
            _trace("tabular", m)


# tetris and the Brax pendulum cost about 40 s each on 2 cores from a cold cache, lqr 15 s: `make test-long`.
_SLOW_TO_TRACE = {"tetris", "inverted_pendulum", "lqr"}   # lqr: ≈ 15 s; test_normalize trains lqr in make test


@pytest.mark.parametrize("env", [pytest.param(e, marks=pytest.mark.long) if e in _SLOW_TO_TRACE else e
                                 for e in [e for e in OWN_ENVS if e != "tabular"] + ["inverted_pendulum"]])
def test_every_method_traces_on_the_other_envs_and_one_trains(env, tmp_path):
    """Every accepted method traces its whole chunk program; on pgjax's envs gae (a critic method)
    compiles and trains one iteration through the CLI (every pair: PGJAX_ALL_PAIRS=1, minutes).
    The Brax env traces one method per code path (the methods differ only in objective and
    update, which the continuous lqr env traces for every method) with the spring backend (MJX
    traces ~5x slower here), and apg with MJX, whose solver loop it must replace to differentiate."""
    brax = {"backend": "spring"} if envs.spec(env).backends else {}
    for m in methods.METHODS:
        if not methods.refusal(m, env) and (not brax or m in TRAINED + ("gae", "apg")):
            _trace(env, m, **({} if m == "apg" else brax))
    if not brax:  # Brax inverted_pendulum trains (gae) in test_cli's shortened demo
        assert main(_argv(env, "gae", tmp_path / "gae")) == 0


@pytest.mark.parametrize("env", [n for n in envs.BRAX_ENVS if n != "inverted_pendulum"
                                 and not envs.spec(n).unavailable])
def test_every_brax_env_builds_a_config_for_every_method(env):
    """Every Brax env: each method is accepted; ppo's config is built (env + policy + loop)."""
    for m in methods.METHODS:
        assert methods.refusal(m, env) is None
        presets.resolve(env, m, **_tiny(env, m))
    cfg = presets.make_config(env, "ppo", **_tiny(env, "ppo"))
    assert cfg.policy.discrete is False and cfg.action_to_env is not None


def test_swimmer_is_refused_because_it_still_cannot_step_under_the_pins():
    """Swimmer is refused (one line, every method) while Brax's swimmer cannot step under the pins;
    when an upgrade fixes it, this test fails: clear ``unavailable`` in its env row then."""
    assert all("cannot run under the pinned versions" in methods.refusal(m, "swimmer") for m in methods.METHODS)
    with pytest.raises(presets.ConfigError, match="a_min"):
        presets.make_config("swimmer", "ppo")
    bare = envs.make("swimmer", wrap=False, backend="generalized")
    state = jax.eval_shape(bare.reset, jax.random.PRNGKey(0))
    with pytest.raises(TypeError, match="a_min"):
        jax.eval_shape(bare.step, state, jax.numpy.zeros((bare.action_size,)))


@pytest.mark.skipif(not ALL_PAIRS, reason="PGJAX_ALL_PAIRS=1 trains every pair (slow)")
@pytest.mark.parametrize("env", list(envs.ENVS))
def test_every_pair_trains_one_iteration(env, tmp_path):
    assert any(not methods.refusal(m, env) for m in methods.METHODS) or envs.spec(env).unavailable
    for m in methods.METHODS:
        if not methods.refusal(m, env):
            assert main(_argv(env, m, tmp_path / m)) == 0, (env, m)


