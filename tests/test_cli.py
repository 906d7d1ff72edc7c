"""End-to-end tests of the `pgjax` command line: help, bad input, artefacts, determinism, demo."""
import csv
import json
import time
import os
import subprocess
import sys

import numpy as np
import pytest

from pgjax.cli import main
from pgjax.runner import runs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.parametrize("argv", [["--help"], ["train", "--help"], ["demo", "--help"], ["list", "--help"]])
def test_help_works_for_every_subcommand(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 0
    assert "usage" in capsys.readouterr().out


@pytest.mark.parametrize("argv, expect", [
    (["train", "--env", "nope"], "valid envs"),
    (["train", "--env", "tabular", "--estimator", "nope"], "valid methods"),
    (["train", "--env", "tabular", "--method", "apg"], "apg needs continuous actions"),
    (["train", "--env", "tabular", "--lr", "inf"], "lr must be finite"),
    (["train", "--env", "tabular", "--gamma", "1.5"], "gamma must be in [0, 1]"),
    (["train", "--env", "tabular", "--lr", "-1"], "lr must be > 0"),
    (["train", "--env", "tabular", "--seeds", "0"], "--seeds"),
    (["train", "--env", "tabular", "--eval-every", "7", "--iterations", "10"], "eval_every"),
    (["train", "--env", "tabular", "--steps", "1000", "--iterations", "4"], "--steps or --iterations"),
])
def test_bad_input_fails_with_a_useful_message(argv, expect, capsys, tmp_path):
    assert main(argv + ["--out", str(tmp_path / "x"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert expect in err and "Traceback" not in err


@pytest.mark.parametrize("argv, expect", [
    (["train", "--env", "tabular", "--lr", "abc"], "argument --lr: invalid float value: 'abc'"),
    (["train", "--env", "tabular", "--hidden", "abc"], "expected comma-separated layer sizes"),
    (["sweep", "--env", "tabular", "--batch"], "argument --batch: expected one argument"),
])
def test_a_malformed_flag_value_is_one_line_not_the_usage_block(argv, expect, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and expect in err[0], err


@pytest.mark.parametrize("argv", [
    ["train", "--env", "tabular", "--iterations", "2", "--eval-every", "2", "--quiet", "--cache", "{bad}"],
    ["diagnose", "--methods", "gae", "--ns", "2", "--out", "{bad}"],
    ["reproduce", "--only", "riccati", "--out", "{bad}"],
])
def test_an_unwritable_out_or_cache_is_one_line_before_any_work(argv, capsys, tmp_path):
    (tmp_path / "file").write_text("x")
    bad = str(tmp_path / "file" / "sub")                 # under a file: cannot be created
    argv = [a.replace("{bad}", bad) for a in argv]
    if argv[0] == "train":
        argv += ["--out", str(tmp_path / "run")]
    t = time.perf_counter()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is not a writable directory" in err[0] and bad in err[0], err
    assert time.perf_counter() - t < 30


def test_steps_that_round_up_say_so(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(runs, "run", lambda *a, **k: (None, 0))   # the line is printed before training starts
    assert main(["train", "--env", "tabular", "--method", "reinforce", "--num-envs", "8", "--eval-every", "2",
                 "--steps", "100", "--out", str(tmp_path / "r"), "--cache", ""]) == 0
    err = capsys.readouterr().err
    assert "pgjax: --steps 100 runs 160 env steps per seed (whole chunks of eval_every × num_envs × " \
           "num_steps = 160)" in err, err


def test_bad_input_in_a_subprocess_has_no_traceback():
    r = subprocess.run([sys.executable, "-m", "pgjax", "train", "--env", "tabular", "--estimator", "bogus"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 2
    assert "valid methods: reinforce" in r.stderr and "Traceback" not in r.stderr


def _tiny(out, seed=0, extra=()):
    return main(["train", "--env", "tabular", "--estimator", "gae", "--seeds", "2", "--seed", str(seed),
                 "--iterations", "20", "--eval-every", "10", "--num-envs", "8", "--out", str(out),
                 "--quiet", "--cache", "", *extra])


def test_tiny_run_writes_all_artefacts(tmp_path):
    out = tmp_path / "run"
    assert _tiny(out) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["env"] == "tabular" and cfg["method"] == "gae" and "rerun" in cfg
    for name in ("jax", "jaxlib", "brax", "mujoco", "mujoco-mjx", "optax"):
        assert cfg["versions"][name]
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 20
    for col in ("seed", "iteration", "env_steps", "loss", "grad_norm", "entropy", "value_loss",
                "train_return", "eval_return"):
        assert col in rows[0]
    assert rows[9]["eval_return"] != "" and rows[0]["eval_return"] == ""
    s = json.loads((out / "summary.json").read_text())
    for k in ("eval_return_per_seed", "eval_return_mean", "eval_return_std", "best_eval_return_mean",
              "wall_s", "compile_s", "env_steps", "env_steps_per_s"):
        assert k in s
    assert len(s["eval_return_per_seed"]) == 2
    np.testing.assert_allclose(s["eval_return_mean"], np.mean(s["eval_return_per_seed"]), rtol=1e-6)
    png = (out / "learning_curve.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_same_command_same_seed_gives_identical_metrics(tmp_path):
    assert _tiny(tmp_path / "a", seed=4) == 0
    assert _tiny(tmp_path / "b", seed=4) == 0
    assert _tiny(tmp_path / "c", seed=5) == 0
    a, b, c = ((tmp_path / d / "metrics.csv").read_text() for d in "abc")
    assert a == b
    assert a != c


def test_seed_batches_match_all_seeds_vmapped(tmp_path):
    """--seed-batch 1 runs the 2 seeds one after another: the same runs, up to float32 rounding
    of batched vs unbatched kernels."""
    assert _tiny(tmp_path / "all", seed=4) == 0
    assert _tiny(tmp_path / "one", seed=4, extra=["--seed-batch", "1"]) == 0
    rows = {}
    for d in ("all", "one"):
        with open(tmp_path / d / "metrics.csv") as f:
            rows[d] = list(csv.DictReader(f))
    assert len(rows["all"]) == len(rows["one"]) == 40
    for ra, rb in zip(rows["all"], rows["one"]):
        assert ra["seed"] == rb["seed"] and ra["iteration"] == rb["iteration"]
        for col in ("loss", "train_return", "eval_return"):
            if ra[col] != "":
                np.testing.assert_allclose(float(rb[col]), float(ra[col]), rtol=1e-4, atol=1e-5)
    assert _tiny(tmp_path / "bad", extra=["--seed-batch", "3"]) == 2


@pytest.mark.long
def test_shortened_demo_learns_inverted_pendulum(tmp_path):
    """The demo's config on Brax inverted_pendulum (MJX), 2 seeds, about 2/5 of its steps.

    Threshold: mean final eval return ≥ 150 (an untrained policy balances for ~20–40 steps)."""
    out = tmp_path / "demo"
    assert main(["demo", "--seeds", "2", "--steps", "150000", "--out", str(out), "--quiet",
                 "--cache", ""]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["eval_return_mean"] >= 150, s


@pytest.mark.parametrize("code, teardown", [(130, False), (143, False), (0, True), (2, True)])
def test_the_command_skips_interpreter_teardown_only_after_a_signal(code, teardown):
    """After SIGINT / SIGTERM the ``pgjax`` command leaves with ``os._exit`` (no atexit, no teardown,
    which had crashed with SIGSEGV after a Ctrl-C during an XLA compile); other codes exit normally."""
    prog = ("import atexit, pgjax.cli.command as c; atexit.register(lambda: print('teardown ran', flush=True)); "
            f"print('said'); c.main = lambda: {code}; c.console()")   # unflushed: console() must flush it
    r = subprocess.run([sys.executable, "-c", prog], capture_output=True, text=True, timeout=120)
    assert r.returncode == code and "said" in r.stdout
    assert ("teardown ran" in r.stdout) is teardown
