"""Hostile command lines (issue 27, item 5): ``pgjax train``, ``sweep``, ``eval`` and ``diagnose`` fed
random argument lists built from their real flags (read off ``pgjax.cli.command.parser()``) and
hostile values exit 0 or 2, print no traceback (a refusal is one line), and write nothing outside
``--out`` (and the ``--cache`` / ``--html`` paths they were given). A command that gets past
validation is stopped at its first compiling entry point by a sentinel and counts as accepted (0).

Also: a run whose memory cannot fit is refused with an estimate before compiling (pgjax.runner.memory).
"""
from __future__ import annotations

import argparse
import contextlib
import functools
import io as stdio
import os
import re
import tempfile

import jax
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from pgjax.cli import main
from pgjax.cli.command import parser
from pgjax.registry import methods, presets
from pgjax.runner import io, memory, peers, runs
from pgjax.runner import sweep as runner_sweep
from pgjax.studies import diagnostics

COMMANDS = ("train", "sweep", "eval", "diagnose")
CHEAP_ENVS = ("tabular", "two_action", "lqr")   # no Brax env built per example: each costs seconds
PATH_FLAGS = {"out", "cache", "html", "config", "resume", "sweep_file", "run_dir"}
WRITES_TO = ("out", "cache", "html")             # where a command may write, by design
NUMBERS = ["", "0", "1", "2", "-1", "-7", "3.5", "1e308", "-1e308", "nan", "NaN", "inf", "-inf",
           "99999999999999999999", "-2147483649", "1048577", "0x10", "1_000"]
TEXTS = ["", " ", "ü", "\u202e", "名前", "\x00", "a" * 300, "--", "-", "=", "lr=", "lr=nan", "lr=0.1,1",
         "nope=1", "1,2", "0,0", "-1,64", "64,", "auto", "gae,gae", "gae,nope", "host:port", "h:99999", ":1"]


class Accepted(Exception):
    """Raised where a command would start compiling: the command line was accepted."""


def _flags(cmd: str) -> list:
    """``(option, takes_value, dest)`` of every flag of subcommand ``cmd`` (positionals: option None)."""
    sub = next(a for a in parser()._actions if isinstance(a, argparse._SubParsersAction)).choices[cmd]
    out = []
    for a in sub._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        if not a.option_strings:
            out.append((None, True, a.dest))
        else:
            for opt in a.option_strings:
                out.append((opt, a.nargs != 0, a.dest))
    return out


FLAGS = {c: _flags(c) for c in COMMANDS}


def _paths(root: str) -> list:
    """Hostile and ordinary paths, relative ones resolved against the cwd (``root``)."""
    return [os.path.join(root, "out"), "out", "rel/deeper", os.path.join(root, "afile"),
            os.path.join(root, "afile", "sub"), "/proc/pgjax-hostile/x", "/dev/null/x", "",
            os.path.join(root, "ünï", "cødé"), "a" * 300, os.path.join(root, "out", "config.json")]


@st.composite
def command_lines(draw, cmd: str):
    """``(argv, root-relative path tokens)``: argv's path values hold ``{root}`` to be filled in."""
    flags = FLAGS[cmd]
    argv = [cmd]
    if cmd == "eval":
        argv.append(draw(st.sampled_from([os.path.join("{root}", "run")] * 4 + _paths("{root}"))))
    elif draw(st.booleans()):   # often a valid core, so that the hostile flags meet later checks too
        argv += ["--env", draw(st.sampled_from(CHEAP_ENVS))]
        if cmd in ("train", "sweep"):
            argv += ["--iterations", "2", "--eval-every", "2"]
    if cmd in ("train", "sweep", "diagnose"):
        argv += ["--out", draw(st.sampled_from(_paths("{root}")))]
    for opt, takes, dest in draw(st.lists(st.sampled_from([f for f in flags if f[0]]), max_size=6)):
        argv.append(opt)
        if not takes:
            continue
        if dest in PATH_FLAGS:
            values = _paths("{root}")
        elif dest in ("env",):
            values = list(CHEAP_ENVS) + ["hopper"] + TEXTS
        elif dest in ("method", "methods"):
            values = list(methods.METHODS) + TEXTS
        else:
            values = NUMBERS + TEXTS
        argv.append(draw(st.sampled_from(values)))
    return argv


def _tree(root: str) -> set:
    found = set()
    for d, dirs, files in os.walk(root):
        found.update(os.path.join(d, n) for n in dirs + files)
    return found


def _allowed(argv: list) -> list:
    """The absolute paths the command may write under: the values of its --out, --cache, --html."""
    names = {f"--{d}" for d in WRITES_TO}
    return [os.path.abspath(v) for k, v in zip(argv, argv[1:]) if k in names and v]


def _without_warnings(text: str) -> list:
    """stderr's lines less Python warnings (a ``file:line: XWarning: …`` line and its source line)."""
    out, skip = [], False
    for ln in text.splitlines():
        if re.search(r":\d+: \w*Warning: ", ln):
            skip = True
        elif skip and ln.startswith("  "):
            skip = False
        elif ln.strip():
            out.append(ln)
    return out


def _stop(*a, **k):
    raise Accepted


@functools.lru_cache(maxsize=None)
def _recorded_run() -> str:
    """The ``config.json`` that ``pgjax train`` writes for a small tabular run (training stopped)."""
    with tempfile.TemporaryDirectory() as d, pytest.MonkeyPatch.context() as mp:
        mp.setattr(runs, "run", _stop)
        with pytest.raises(Accepted), contextlib.redirect_stderr(stdio.StringIO()):
            main(["train", "--env", "tabular", "--iterations", "2", "--eval-every", "2", "--out", d, "--quiet"])
        with open(os.path.join(d, "config.json")) as f:
            return f.read()


def check(argv_template: list) -> None:
    """Run one command line in a fresh cwd and check the three promises."""
    with tempfile.TemporaryDirectory() as root, pytest.MonkeyPatch.context() as mp:
        root = os.path.realpath(root)
        open(os.path.join(root, "afile"), "w").close()
        argv = [a.replace("{root}", root) for a in argv_template]
        for obj, name in [(runs, "run"), (runs, "evaluate_run"), (runner_sweep, "execute"),
                          (diagnostics, "diagnose"), (peers, "rendezvous")]:
            mp.setattr(obj, name, _stop)
        mp.setattr("pgjax.cli.sweep._sweep_batches", _stop)   # its batch probes compile
        if argv[0] == "eval":   # a recorded run with a checkpoint (faked: eval stops before restoring it)
            os.makedirs(os.path.join(root, "run"))
            with open(os.path.join(root, "run", "config.json"), "w") as f:
                f.write(_recorded_run())
            mp.setattr(io, "latest_step", lambda d: 1 if os.path.isfile(os.path.join(d, "config.json")) else None)
        mp.chdir(root)
        before = _tree(root)
        err = stdio.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(stdio.StringIO()):
            try:
                code = main(argv)
            except SystemExit as e:   # argparse
                code = e.code
            except Accepted:
                code = 0
        text = err.getvalue()
        event(f"exit {code}")
        assert code in (0, 2), (argv, code, text)
        assert "Traceback" not in text, (argv, text)
        if code == 2:
            lines = _without_warnings(text)
            assert len(lines) == 1 and lines[0].startswith("pgjax"), (argv, text)
        allowed = _allowed(argv)
        inside = lambda p, a: p == a or p.startswith(a + os.sep)
        stray = sorted(p for p in _tree(root) - before   # an allowed path's new parent folders are its own
                       if not any(inside(p, a) or (os.path.isdir(p) and inside(a, p)) for a in allowed))
        assert not stray, (argv, stray)


PROFILE = dict(deadline=None, database=None, derandomize=True,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _property(cmd: str, **profile):
    """``check`` as a hypothesis test over ``command_lines(cmd)`` (a fresh function per call: hypothesis
    decorates each once)."""
    def prop(argv):
        check(argv)
    return given(command_lines(cmd))(settings(**profile)(prop))


@pytest.mark.parametrize("cmd", COMMANDS)
def test_hostile_command_lines(cmd):
    """Fast profile: about 1-3 s per command with a warm cache."""
    _property(cmd, max_examples=25, **PROFILE)()


@pytest.mark.long
@pytest.mark.parametrize("cmd", COMMANDS)
def test_hostile_command_lines_long(cmd):
    """The same with 400 random examples per command (about 5-10 s each)."""
    _property(cmd, max_examples=400, **dict(PROFILE, derandomize=False))()


@example(["train", "--env", "tabular", "--out", "{root}/out", "--num-envs", "1048576", "--num-steps", "99999"])
@example(["train", "--env", "tabular", "--iterations", "2", "--eval-every", "2", "--out", ""])   # wrote runs/…
@example(["sweep", "--env", "tabular", "--iterations", "2", "--eval-every", "2", "--out", ""])
@given(st.just(["train", "--env", "tabular", "--out", "{root}/out"]))
@settings(max_examples=1, **PROFILE)
def test_found_command_lines(argv):
    check(argv)


def test_a_run_beyond_memory_is_refused_before_compiling(capsys, tmp_path,
                                                                                        monkeypatch):
    compiled = []
    monkeypatch.setattr(runs, "run", lambda *a, **k: compiled.append(1) or (None, 0))
    monkeypatch.setattr(memory, "physical_memory", lambda: 2**30)   # a 1 GiB machine
    # tabular: 4-byte obs and action, 5 scalars, a small state → ~36 bytes/step; 65,536 × 4,096 steps ≈ 9 GiB
    argv = ["train", "--env", "tabular", "--num-envs", "65536", "--num-steps", "4096", "--out", str(tmp_path / "r"),
            "--quiet"]
    assert main(argv) == 2 and not compiled
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs at least" in err[0] and "GiB" in err[0] and "1.0 GiB" in err[0], err
    assert main(argv[:3] + ["--num-envs", "8", "--num-steps", "16"] + argv[7:]) == 0 and compiled


def test_a_sweep_beyond_memory_is_refused_before_compiling_for_one_run_and_for_its_batch(capsys, tmp_path,
                                                                                          monkeypatch):
    monkeypatch.setattr(runner_sweep, "execute", _stop)
    monkeypatch.setattr(memory, "physical_memory", lambda: 2**30)   # a 1 GiB machine
    base = ["sweep", "--env", "tabular", "--method", "ppo", "--num-steps", "4096", "--seeds", "4", "--quiet",
            "--cache", ""]
    assert main(base + ["--num-envs", "65536", "--batch", "1", "--out", str(tmp_path / "a")]) == 2   # ≈ 9 GiB a run
    (err,) = capsys.readouterr().err.strip().splitlines()
    assert err.startswith("pgjax: error: ppo (program 0): this run needs at least") and "1 seed(s)" in err, err
    assert main(base + ["--num-envs", "256", "--batch", "4", "--out", str(tmp_path / "b")]) == 2   # ≈ 0.34 GiB × 4
    (err,) = capsys.readouterr().err.strip().splitlines()
    assert "4 seed(s)" in err and "lower num_envs, num_steps or --batch" in err, err
    with pytest.raises(Accepted):
        main(base + ["--num-envs", "256", "--batch", "1", "--out", str(tmp_path / "c")])


def test_a_policy_too_large_for_the_dense_empirical_fisher_is_one_line_before_compiling(capsys, tmp_path,
                                                                                          monkeypatch):
    """npg_empirical's P×P Fisher refuses P > 4,096 in its optax init, which ran inside the compile
    (a traceback); the method row's ``max_policy_params`` refuses it when the config is built."""
    monkeypatch.setattr(runs, "run", _stop)
    argv = ["train", "--env", "CartPole-v1", "--method", "npg_empirical", "--iterations", "2", "--eval-every", "2",
            "--out", str(tmp_path / "r"), "--quiet"]
    assert main(argv + ["--hidden", "128,128"]) == 2
    (err,) = capsys.readouterr().err.strip().splitlines()
    assert "at most 4,096; this policy on CartPole-v1 has 17,410" in err, err
    with pytest.raises(Accepted):
        main(argv + ["--hidden", "8"])


def test_the_memory_estimate_counts_the_rollout_and_env_states_of_every_vmapped_seed():
    cfg = presets.build("tabular", "gae", presets.resolve("tabular", "gae", None, num_envs=8, num_steps=16))
    one = memory.estimate_bytes(cfg, 1)
    state = jax.eval_shape(cfg.env.reset, jax.random.PRNGKey(0))
    obs = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(state.obs))
    assert one >= 8 * 16 * (2 * obs + 4 + 4 * memory.SCALARS)
    assert memory.estimate_bytes(cfg, 4) == 4 * one
    memory.check_fits(cfg, 4, available=4 * one)
    with pytest.raises(runs.RunError, match="needs at least"):
        memory.check_fits(cfg, 4, available=4 * one - 1)
