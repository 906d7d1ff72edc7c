"""Bring your own env (issue 28): a row registered from research code (``pgjax.envs.register``), a name
registered with Brax (``brax.envs.register_environment``), an env object given to ``make_config``; and
the door that refuses, before compiling, an env that does not speak Brax's protocol."""
import hashlib
import json
import time

import jax
import numpy as np
import pytest
from brax import envs as brax_envs

import env_plugin
from pgjax import envs, registry
from pgjax.agents.train import make_train
from pgjax.cli import main
from pgjax.cli.listing import list_text
from pgjax.registry import presets

TINY = ["--num-envs", "2", "--episode-length", "8", "--iterations", "2", "--eval-every", "1",
        "--eval-envs", "2", "--hidden", "8", "--quiet"]


def _row(cls, help="a point pushed along a line (tests/env_plugin.py)"):
    return envs.EnvSpec(lambda **kw: cls(**kw), envs.CONTINUOUS, envs.box_gaussian_for, (), False, True, help)


@pytest.fixture
def brax_name():
    """Registers ``Drift`` with Brax as ``drift_brax`` (Brax's registry has no scratch: undone here)."""
    brax_envs.register_environment("drift_brax", env_plugin.Drift)
    yield "drift_brax"
    brax_envs._envs.pop("drift_brax", None)


def test_an_env_from_outside_the_package_trains_through_pgjax_train_both_ways(brax_name, tmp_path, capsys):
    digest = hashlib.sha256(open(env_plugin.__file__, "rb").read()).hexdigest()
    with registry.scratch():
        assert "drift_brax" in list_text() and "drift_brax" not in envs.ENVS   # listed, no row yet
        envs.register("drift", _row(env_plugin.Drift))
        for name in ("drift", brax_name):
            out = tmp_path / name
            assert main(["train", "--env", name, "--method", "reinforce", "--out", str(out)] + TINY) == 0
            rec = json.loads((out / "config.json").read_text())
            summary = json.loads((out / "summary.json").read_text())
            assert rec["env"] == name and summary["env_steps"] == 2 * 8 * 2
            assert np.isfinite(summary["eval_return_mean"])
            # the env's code is in the program cache's key: the digest of the file defining it
            assert rec["env_code"] == (digest if name == brax_name else
                                       hashlib.sha256(open(__file__, "rb").read()).hexdigest())
        assert main(["eval", str(tmp_path / brax_name), "--episodes", "2"]) == 0   # rebuilt by name
        row = envs.ENVS[brax_name]      # derived on first use, then a row like any other
        assert row.backends == () and row.policy is envs.box_gaussian_for and not row.differentiable
        text = list_text()
        assert "drift_brax" in text.split("methods (--method):")[0].split("also registered")[0]
        assert "drift_brax × apg: apg needs differentiable dynamics" in text
        assert main(["train", "--env", brax_name, "--method", "apg", "--out", str(tmp_path / "a")] + TINY) == 2
    assert "needs differentiable dynamics" in capsys.readouterr().err


def test_a_brax_registered_pipeline_env_lists_the_backends_its_default_first():
    class Pipeline(env_plugin.Drift):
        def __init__(self, backend="spring", **kw):
            self._backend = backend
    brax_envs.register_environment("pipeline_like", Pipeline)
    try:
        with registry.scratch():
            row = envs.spec("pipeline_like")
            assert row.backends[0] == "spring" and set(row.backends) == set(envs.BRAX_BACKENDS) and row.differentiable
            assert envs.spec("pipeline_like") is row and "pipeline_like" in envs.ENVS
            assert "backend" in presets.applicable("pipeline_like", "ppo")
        assert "pipeline_like" not in envs.ENVS                    # scratch forgot the derived row
    finally:
        brax_envs._envs.pop("pipeline_like", None)


def _same_run(name, obj, **name_only):
    """``make_config(obj)`` with the settings ``make_config(name)`` resolves to: same metrics for one key."""
    small = dict(num_envs=2, episode_length=6, num_iterations=2, eval_every=1, eval_envs=2, hidden=(8,))
    with registry.scratch():
        by_name = presets.make_config(name, "reinforce", **name_only, **small)
        settings = {k: v for k, v in presets.resolve(name, "reinforce", **name_only, **small).items()
                    if k not in name_only}
        by_object = presets.make_config(obj, "reinforce", **settings)
        adopted = by_object.recipe["env"]
        assert adopted == type(obj).__name__ and by_object.recipe["env_code"] is None   # not kept in the program cache
        assert presets.make_config(obj, "reinforce", **settings).recipe["env"] == adopted   # the same object, its row
        key = jax.random.PRNGKey(3)
        a, b = (jax.jit(make_train(c))(key)[1] for c in (by_name, by_object))
    jax.tree.map(np.testing.assert_array_equal, a, b)
    assert adopted not in envs.ENVS


def test_an_env_object_runs_as_its_name_does():
    """Brax's trivial ``fast`` env (registered with Brax, not in pgjax's table): by name and as an object."""
    _same_run("fast", brax_envs.get_environment("fast"))


@pytest.mark.long
def test_an_env_object_runs_as_its_built_in_name_does():
    """24 s warm, 49 s cold (two spring-physics compiles); test_an_env_object_runs_as_its_name_does
    keeps the promise in make test on Brax's trivial env."""
    _same_run("inverted_pendulum", brax_envs.get_environment("inverted_pendulum", backend="spring"), backend="spring")


@pytest.mark.parametrize("cls, expect", [
    (env_plugin.BrokenResetRaises, "reset(key) fails when traced: RuntimeError: the model file is missing"),
    (env_plugin.BrokenNotAState, "reset(key) must return a brax.envs.State"),
    (env_plugin.BrokenRewardShape, "reset(key)'s reward must be a float scalar (one env, unbatched), got float32[2]"),
    (env_plugin.BrokenBoolDone, "reset(key)'s done must be a float scalar"),
    (env_plugin.BrokenInfo, "reset(key)'s info must be a dict"),
    (env_plugin.BrokenEmptyObs, "reset(key)'s obs must be an array of numbers"),
    (env_plugin.BrokenNoActionSize, "action_size must be a positive integer"),
    (env_plugin.BrokenActionSize, "step(state, action) fails when traced with an action of float32[1]"),
    (env_plugin.BrokenStepShape, "step(state, action) must return a state like reset's (the rollout's lax.scan "
                                 "carries it): .obs is float32[2] after reset, float32[3] after step"),
])
def test_an_env_that_does_not_speak_the_protocol_is_one_line_before_compiling(cls, expect, capsys, tmp_path):
    with registry.scratch():
        envs.register("broken", _row(cls))
        t = time.perf_counter()
        assert main(["train", "--env", "broken", "--method", "reinforce", "--out", str(tmp_path / "r")] + TINY) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("pgjax: error: env 'broken': ") and expect in err[0], err
        assert time.perf_counter() - t < 10
        with pytest.raises(presets.ConfigError, match="env 'broken'"):    # the library: the same line
            presets.make_config("broken", "reinforce")
        assert main(["sweep", "--env", "broken", "--method", "reinforce", "--grid", "lr=1e-3,3e-4", "--seeds", "1",
                     "--out", str(tmp_path / "s")] + TINY) == 2                  # and the sweep's door
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expect in err[0], err


def test_an_env_object_that_is_not_a_bare_env_is_refused():
    with pytest.raises(presets.ConfigError, match="expected an env name or an env object"):
        presets.make_config(42, "reinforce")
    wrapped = envs.wrap_for_training(env_plugin.Drift(), 10)
    with pytest.raises(presets.ConfigError, match="pass the bare env, not a AutoResetWrapper"):
        presets.make_config(wrapped, "reinforce")
    with registry.scratch(), pytest.raises(presets.ConfigError, match="reset\\(key\\) must return"):
        presets.make_config(env_plugin.BrokenNotAState(), "reinforce")


@pytest.mark.parametrize("argv", [["train", "--env", "hoper"], ["sweep", "--env", "hoper", "--grid", "lr=1e-3"]])
def test_an_unknown_env_lists_the_close_matches_in_one_line(argv, capsys, tmp_path, brax_name):
    assert main(argv + ["--out", str(tmp_path / "x"), "--quiet", "--cache", ""]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pgjax: error: ") and err[0].endswith(
        "unknown env 'hoper'; close matches: hopper, HopperHop (`pgjax list` shows every env)"), err
    with pytest.raises(ValueError, match="close matches: drift_brax"):   # Brax's names too, case aside
        envs.spec("Drift_Brx")
    with pytest.raises(ValueError, match="valid envs: .*tetris.*drift_brax"):
        envs.spec("nope")


def test_an_env_objects_programs_are_not_kept_and_a_registered_envs_code_is_in_the_key(tmp_path):
    from pgjax.runner import programs
    fn, args = (lambda x: x * 2.0), (jax.numpy.ones(3),)
    recipe = {"env": "drift", "method": "reinforce", "settings": {}, "env_code": "a" * 64}
    programs.compile_cached(fn, args, label="f", recipe=dict(recipe, env_code=None), directory=str(tmp_path / "o"))
    assert not (tmp_path / "o").exists()                         # an env object: nothing kept
    leaves, tree = jax.tree.flatten(args)
    keys = {programs.program_key("f", dict(recipe, env_code=c), leaves, tree) for c in ("a" * 64, "b" * 64)}
    assert len(keys) == 2                                        # the env's file changed: another program


def test_the_pages_bring_your_own_env_block_runs_as_it_says():
    from test_extending import page_code
    (block,) = page_code("## Bring your own env")
    try:
        with registry.scratch():
            ns = {}
            exec(compile(block, "docs/extending.md", "exec"), ns)   # the block's own asserts run here
            assert {"drift", "drift_brax", "Drift"} <= set(envs.ENVS)
            assert envs.ENVS["Drift"].backends == () and not envs.ENVS["Drift"].differentiable
            with pytest.raises(presets.ConfigError, match="apg needs differentiable dynamics"):
                presets.make_config("drift_brax", "apg")
            with pytest.raises(presets.ConfigError, match="backend is not used by reinforce on drift_brax"):
                presets.make_config("drift_brax", "reinforce", backend="mjx")
    finally:
        brax_envs._envs.pop("drift_brax", None)


def test_a_sweep_of_a_registered_env_measures_its_batching_rule_in_this_process(monkeypatch):
    """The isolated probe's child rebuilds the config by name and cannot see this process's rows."""
    from pgjax.cli import sweep as sweep_cli
    from pgjax.runner import sweep
    def isolated(cfg, batches, **kw):
        raise AssertionError("the isolated probe's child cannot see an env registered in this process")
    monkeypatch.setattr(sweep, "probe_costs_isolated", isolated)
    monkeypatch.setattr(sweep, "probe_costs", lambda cfg, batches, **kw: {b: 1.0 / b for b in batches})
    with registry.scratch():
        envs.register("drift", _row(env_plugin.Drift))
        plan = sweep.plan("drift", ["reinforce"], [{"lr": 1e-3}, {"lr": 3e-4}], 2, 0, None, num_envs=2,
                          episode_length=8, num_iterations=2, eval_every=1)
        assert set(sweep_cli._sweep_batches(plan, "auto", 1, "", say=lambda m: None).values()) == {4}
