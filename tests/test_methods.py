"""The method, env and presets tables: every (env, method) pair of `pgjax list` trains or is
refused with one line; overrides that a run would not use are refused; config.json rebuilds the
run byte for byte; the README's tables are the generated ones."""
import os
import re

import jax
import pytest

from pgjax import envs, methods, presets
from pgjax.cli import list_text, main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ALL_PAIRS = os.environ.get("PGJAX_ALL_PAIRS") == "1"  # every Brax pair too (slow: BUILD_NOTES)
OWN_ENVS = [n for n, e in envs.ENVS.items() if not e.backends]
TINY = dict(num_envs=2, num_iterations=1, eval_every=1, eval_envs=1)


def _tiny(env, method):
    s = dict(TINY)
    keys = presets.applicable(env, method)
    if "num_steps" in keys:
        s["num_steps"] = 4
    if "num_minibatches" in keys:
        s.update(num_epochs=1, num_minibatches=1)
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
    from pgjax.train import make_parts
    cfg = presets.make_config(env, method, **_tiny(env, method), **extra)
    init, run_chunk = make_parts(cfg)
    runner = jax.eval_shape(init, jax.random.PRNGKey(0), cfg.hparams)
    _, metrics = jax.eval_shape(run_chunk, runner, cfg.hparams)
    assert metrics["eval_return"].shape == (1,)


def test_every_method_trains_one_iteration_on_the_tabular_mdp(tmp_path):
    for m in methods.METHODS:
        if not methods.refusal(m, "tabular"):
            assert main(_argv("tabular", m, tmp_path / m)) == 0, m
            assert (tmp_path / m / "summary.json").exists()


@pytest.mark.parametrize("env", [e for e in OWN_ENVS if e != "tabular"] + ["inverted_pendulum"])
def test_every_method_traces_on_the_other_envs_and_one_trains(env, tmp_path):
    """Every accepted method traces its whole chunk program; gae (a critic method) compiles and
    trains one iteration through the CLI (compiling every pair costs minutes: PGJAX_ALL_PAIRS=1).
    The Brax env is traced with the spring backend (MJX traces ~5x slower here), apg with MJX,
    whose solver loop it must replace to differentiate."""
    brax = {"backend": "spring"} if envs.spec(env).backends else {}
    for m in methods.METHODS:
        if not methods.refusal(m, env):
            _trace(env, m, **({} if m == "apg" else brax))
    extra = ["--backend", "spring"] if brax else []
    assert main(_argv(env, "gae", tmp_path / "gae") + extra) == 0


@pytest.mark.parametrize("env", [n for n in envs.BRAX_ENVS if n != "inverted_pendulum"])
def test_every_brax_env_builds_a_config_for_every_method(env):
    """Every Brax env: each method is accepted; ppo's config is built (env + policy + loop)."""
    for m in methods.METHODS:
        assert methods.refusal(m, env) is None
        presets.resolve(env, m, **_tiny(env, m))
    cfg = presets.make_config(env, "ppo", **_tiny(env, "ppo"))
    assert cfg.policy.discrete is False and cfg.action_to_env is not None


@pytest.mark.skipif(not ALL_PAIRS, reason="PGJAX_ALL_PAIRS=1 trains every pair (slow)")
@pytest.mark.parametrize("env", list(envs.ENVS))
def test_every_pair_trains_one_iteration(env, tmp_path):
    for m in methods.METHODS:
        if not methods.refusal(m, env):
            assert main(_argv(env, m, tmp_path / m)) == 0, (env, m)


@pytest.mark.parametrize("overrides, expect", [
    (dict(clip_eps=0.3), "clip_eps is not used by reward_to_go"),
    (dict(num_steps=7), "num_steps is episode_length"),
    (dict(num_epochs=3), "num_epochs is not used"),
    (dict(backend="spring"), "backend is not used"),
    (dict(max_kl=0.5), "max_kl is not used"),
    (dict(lr=float("inf")), "lr must be finite"),
    (dict(lr=float("nan")), "lr must be finite"),
    (dict(num_envs=0), "num_envs must be a positive integer"),
    (dict(bogus=1), "unknown setting 'bogus'"),
    (dict(num_envs=10 ** 9), "num_envs must be at most"),
    (dict(hidden=(0,)), "hidden is not used"),  # Gibbs policy, no critic
    (dict(gamma=1.5), "gamma must be in [0, 1]"),
])
def test_overrides_that_do_not_apply_are_refused(overrides, expect):
    with pytest.raises(presets.ConfigError, match=re.escape(expect)):
        presets.make_config("tabular", "reward_to_go", **overrides)


def test_settings_record_only_what_the_run_reads():
    s = presets.make_config("two_action", "reinforce").recipe["settings"]
    assert "num_epochs" not in s and "num_steps" not in s and "clip_eps" not in s and "backend" not in s
    s = presets.make_config("inverted_pendulum", "ppo").recipe["settings"]
    assert s["backend"] == "mjx" and s["clip_eps"] == 0.2 and s["num_epochs"] == 4


def test_total_steps_rounds_up_to_whole_chunks():
    cfg = presets.make_config("tabular", "gae", total_steps=10_000)  # 64 envs × 10 steps × 20 per chunk
    assert cfg.num_iterations == 20
    with pytest.raises(presets.ConfigError, match="at most"):
        presets.make_config("tabular", "gae", total_steps=10 ** 23)


def test_config_json_rebuilds_the_run_byte_for_byte(tmp_path):
    base = ["--quiet", "--cache", ""]
    assert main(["train", "--env", "tabular", "--method", "ppo", "--seeds", "2", "--seed", "3",
                 "--iterations", "4", "--eval-every", "2", "--num-envs", "8", "--lr", "0.02",
                 "--out", str(tmp_path / "a")] + base) == 0
    assert main(["train", "--config", str(tmp_path / "a" / "config.json"),
                 "--out", str(tmp_path / "b")] + base) == 0
    a, b = ((tmp_path / d / "metrics.csv").read_bytes() for d in "ab")
    assert a == b and len(a) > 100
    assert main(["train", "--config", str(tmp_path / "a"), "--lr", "0.03",
                 "--out", str(tmp_path / "c")] + base) == 0
    assert (tmp_path / "c" / "metrics.csv").read_bytes() != a  # a flag given overrides the record


def _readme_block(name):
    text = open(os.path.join(ROOT, "README.md")).read()
    m = re.search(rf"<!-- {name}:begin -->\n(.*?)\n<!-- {name}:end -->", text, re.S)
    assert m, f"README.md has no generated {name} block"
    return m.group(1)


def test_readme_tables_are_the_generated_ones():
    """Regenerate with `python -m pgjax.docs` (writes the blocks between the markers)."""
    from pgjax import docs
    assert _readme_block("methods-table") == methods.markdown_table()
    assert _readme_block("envs-table") == docs.envs_table()
    assert _readme_block("presets-table") == presets.markdown_table()
