"""The method, env and presets tables: overrides that a run would not use are refused; config.json
rebuilds the run byte for byte (the pair enumeration is in test_method_pairs.py; that the README's
tables are the generated ones is in test_docs.py)."""
import re

import pytest

from pgjax.registry import presets
from pgjax.cli import main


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

