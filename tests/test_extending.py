"""docs/extending.md does what it says: its code blocks, run in a temporary registry, add a setting,
an env and a method that behave as the page states, and leave nothing behind."""
import math
import os
import re

import jax
import numpy as np
import pytest

from pgjax import envs, registry
from pgjax.agents.train import Bounds, make_train
from pgjax.cli import main
from pgjax.registry import methods, presets, settings

PAGE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "extending.md")
NEW = {"setting": "sigma", "env": "lqr_noisy", "method": "reward_to_go_sgd"}


def page_code(section: str = "## From research code") -> list:
    """The python blocks of the page's ``section`` (up to the next ``## `` heading)."""
    with open(PAGE) as f:
        text = f.read()
    text = text[text.index(section):]
    end = text.find("\n## ", 1)
    return re.findall(r"```python\n(.*?)```", text if end < 0 else text[:end], re.S)


def absent() -> bool:
    return (NEW["setting"] not in settings.SETTINGS and NEW["env"] not in envs.ENVS
            and NEW["env"] not in presets.PRESETS and NEW["method"] not in methods.METHODS)


def test_the_pages_example_adds_a_setting_an_env_and_a_method_in_a_scratch_registry(capsys):
    blocks = page_code()
    assert len(blocks) == 2, "the page's two python blocks: the registrations, then their first use"
    assert absent()
    with pytest.raises(presets.ConfigError, match="unknown setting 'sigma'"):
        presets.make_config("lqr", "reinforce", sigma=0.2)
    with registry.scratch():
        ns = {}
        for code in blocks:
            exec(compile(code, PAGE, "exec"), ns)   # the block's own asserts run here
        cfg = ns["cfg"]
        # the setting reaches the policy factory: log σ of the preset's 0.3, and of an override
        log_std = cfg.policy.init(jax.random.PRNGKey(0))["log_std"]
        np.testing.assert_allclose(np.asarray(log_std), math.log(0.3), rtol=1e-6)
        lqr = presets.make_config("lqr", "reinforce", sigma=0.2)
        np.testing.assert_allclose(np.asarray(lqr.policy.init(jax.random.PRNGKey(0))["log_std"]),
                                   math.log(0.2), rtol=1e-6)
        assert envs.make("lqr_noisy", wrap=False).noise_cov is not None
        # the refusals the page lists
        with pytest.raises(presets.ConfigError, match="sigma is not used by reinforce on tabular"):
            presets.make_config("tabular", "reinforce", sigma=0.2)
        with pytest.raises(presets.ConfigError, match="sigma must be > 0"):
            presets.make_config("lqr_noisy", "reward_to_go_sgd", sigma=0.0)
        with pytest.raises(presets.ConfigError, match="num_epochs is not used by reward_to_go_sgd"):
            presets.make_config("lqr_noisy", "reward_to_go_sgd", num_epochs=2)
        # the CLI derives from the tables when it runs
        assert main(["list"]) == 0
        out = capsys.readouterr().out
        assert "lqr_noisy" in out and "reward_to_go_sgd" in out
        assert main(["list", "--settings"]) == 0
        assert "| `sigma` | float | 0.5 |" in capsys.readouterr().out
        with pytest.raises(SystemExit) as e:
            main(["train", "--help"])
        assert e.value.code == 0 and "--sigma" in capsys.readouterr().out
        # and it trains like any built-in config
        _, metrics = jax.jit(make_train(cfg))(jax.random.PRNGKey(0))
        assert np.asarray(metrics["eval_return"]).shape == (2, cfg.eval_envs)
        assert np.isfinite(np.asarray(metrics["eval_return"])).all()
    assert absent()
    with pytest.raises(presets.ConfigError, match="unknown setting 'sigma'"):
        presets.make_config("lqr", "reinforce", sigma=0.2)


def test_scratch_restores_the_tables_in_place():
    tables = (envs.ENVS, methods.METHODS, settings.SETTINGS, presets.PRESETS)
    before = [dict(t) for t in tables]
    with pytest.raises(RuntimeError), registry.scratch():
        settings.register("extra", settings.Setting(int, "an extra integer", 3, Bounds(1, 9)))
        del methods.METHODS["apg"]
        raise RuntimeError
    assert [dict(t) for t in tables] == before
    assert settings.SETTINGS is registry.SETTINGS and presets.SETTINGS is settings.SETTINGS


@pytest.mark.parametrize("register, expect", [
    (lambda: settings.register("lr", settings.Setting(float, "taken")), "the name is taken"),
    (lambda: settings.register("no good", settings.Setting(float, "x")), "not an identifier"),
    (lambda: settings.register("x", settings.Setting(list, "x")), "type must be one of"),
    (lambda: settings.register("x", settings.Setting(float, "x", read="nobody")), "read must be one of"),
    (lambda: settings.register("x", settings.Setting(int, "x", 0, Bounds(1, 9))), "its default is refused"),
    (lambda: methods.register("ppo", methods.METHODS["ppo"]), "the name is taken"),
    (lambda: methods.register("x", methods.METHODS["ppo"]._replace(reads=frozenset({"nope"}))),
     "unknown setting"),
    (lambda: methods.register("x", methods.METHODS["ppo"]._replace(epochs_from=("lr",))), "epochs_from"),
    (lambda: methods.register("x", methods.METHODS["reinforce"]._replace(
        reads=methods.METHODS["reinforce"].reads | {"num_steps"})), "Monte Carlo"),
    (lambda: envs.register("lqr", envs.spec("lqr")), "the name is taken"),
    (lambda: envs.register("x", dict(envs.spec("lqr")._asdict())), "expected an EnvSpec"),
    (lambda: presets.register("lqr", {}), "it has one"),
    (lambda: presets.register("x", {"by_method": {"ppo": {"nope": 1}}}), "unknown setting"),
])
def test_register_refuses_a_taken_name_or_a_row_that_cannot_work(register, expect):
    with registry.scratch():
        with pytest.raises(ValueError, match=expect):
            register()
        assert "x" not in settings.SETTINGS and "x" not in methods.METHODS and "x" not in envs.ENVS
