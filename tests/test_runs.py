"""Run lifecycle, by fault injection: the non-finite guard, exact resume after a crash at a chunk
boundary or a SIGKILL at random moments, signals, output-directory safety, --seed-index, eval."""
import csv
import json
import os
import random
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from pgjax.runner import io
from pgjax.runner import runs
from pgjax.cli import main
from run_helpers import crash_run_after, tabular_argv

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))





def _final_params(run_dir):
    _, _, state, meta = runs.load_run(str(run_dir))
    return jax.tree.map(np.asarray, [g.params for g in state["groups"]]), meta


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "run"
    assert main(tabular_argv(out)) == 0
    return out


@pytest.mark.parametrize("k, every", [pytest.param(1, 1, marks=pytest.mark.long),   # (3, 2), rows past the
                                      pytest.param(3, 1, marks=pytest.mark.long), (3, 2)])   # checkpoint: make test
def test_resume_after_a_crash_is_identical_to_the_uninterrupted_run(reference, tmp_path, monkeypatch, k, every):
    """Crash after chunk k (with --checkpoint-every 2, chunk 3's rows are past the newest
    checkpoint and must be dropped and recomputed); resume; compare bytes and params."""
    out = tmp_path / "run"
    crash_run_after(monkeypatch, k, tabular_argv(out, extra=["--checkpoint-every", str(every)]))
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "running" and s["chunks_done"] == k
    assert main(["train", "--resume", str(out), "--quiet"]) == 0
    assert (out / "metrics.csv").read_bytes() == (reference / "metrics.csv").read_bytes()
    (pa, ma), (pb, mb) = _final_params(out), _final_params(reference)
    assert ma["chunks_done"] == mb["chunks_done"] == 4 and ma["evals"] == mb["evals"]
    assert jax.tree.all(jax.tree.map(np.array_equal, pa, pb))
    assert json.loads((out / "summary.json").read_text())["status"] == "finished"


def test_resume_keeps_the_recorded_settings_after_the_presets_moved(reference, tmp_path, monkeypatch, capsys):
    """A run begun under older presets resumes as its config.json recorded it: a preset changed since
    (tabular's lr and hidden) does not reach it, and a record from before a setting existed (no
    ``critic_hidden``) still resumes, the new setting taking the value the record implies (its
    ``hidden``, not the moved preset's). The result is the uninterrupted run's, byte for byte. A record
    lacking a setting no rule derives is refused: today's preset need not be what the run used."""
    from pgjax.registry import presets
    out = tmp_path / "run"
    crash_run_after(monkeypatch, 2, tabular_argv(out))
    rec = json.loads((out / "config.json").read_text())
    assert rec["settings"].pop("critic_hidden") == rec["settings"]["hidden"]
    (out / "config.json").write_text(json.dumps(rec))
    monkeypatch.setitem(presets.PRESETS, "tabular", dict(presets.PRESETS["tabular"], lr=0.5, hidden=(4,)))
    assert main(["train", "--resume", str(out), "--quiet"]) == 0
    assert (out / "metrics.csv").read_bytes() == (reference / "metrics.csv").read_bytes()
    (pa, _), (pb, _) = _final_params(out), _final_params(reference)
    assert jax.tree.all(jax.tree.map(np.array_equal, pa, pb))
    older = dict(rec, settings={k: v for k, v in rec["settings"].items() if k != "anneal_lr"})
    (out / "config.json").write_text(json.dumps(older))   # no rule derives anneal_lr: refused, not guessed
    (out / "summary.json").write_text(json.dumps(dict(json.loads((out / "summary.json").read_text()),
                                                      status="interrupted")))
    capsys.readouterr()
    assert main(["train", "--resume", str(out), "--quiet"]) == 2
    assert "predates the setting anneal_lr" in capsys.readouterr().err


def test_a_method_without_a_critic_is_not_refused_on_resume(tmp_path):
    """reinforce on a Brax env reads ``hidden`` but no ``critic_hidden``: its record has none, and the
    resume check must not invent one (it did, and refused every such run, in a first version)."""
    from pgjax.cli import parser
    from pgjax.cli.train import build
    from pgjax.registry import presets
    cfg = presets.make_config("inverted_pendulum", "reinforce")
    assert "hidden" in cfg.recipe["settings"] and "critic_hidden" not in cfg.recipe["settings"]
    (tmp_path / "config.json").write_text(json.dumps(dict(cfg.recipe, run={"seed": 0, "seeds": 1})))
    again, _ = build(parser().parse_args(["train", "--resume", str(tmp_path)]))
    assert again.recipe["settings"] == cfg.recipe["settings"]


@pytest.mark.long   # two more processes; ≈ 16 s cold
def test_a_recorded_run_reruns_and_resumes_under_the_xla_flags_its_seeds_chose(reference, tmp_path, monkeypatch):
    """The scheduler flag for seed-vmapped programs follows the recorded seeds: a one-seed run's
    ``--config`` rerun and ``--resume`` stay without it (they had it, so XLA's persistent cache
    missed and the rerun compiled again; a resume also ran under other flags than its first part)."""
    from pgjax.runner import xla_cpu
    calls = []
    monkeypatch.setattr(xla_cpu, "enable_sweep_hang_workaround", lambda: calls.append(1) or True)
    one = tabular_argv(tmp_path / "one", iterations=2)
    one[one.index("--seeds") + 1] = "1"
    assert main(one) == 0 and calls == []
    assert main(["train", "--config", str(tmp_path / "one"), "--out", str(tmp_path / "again"), "--quiet"]) == 0
    assert calls == []
    assert main(["train", "--config", str(reference), "--out", str(tmp_path / "two"), "--quiet"]) == 0
    assert calls == [1]


def _check_files_complete(out):
    """Every artefact is complete or absent: JSON parses, every CSV row is whole, the newest
    checkpoint restores."""
    for name in ("config.json", "summary.json"):
        p = out / name
        if p.exists():
            json.loads(p.read_text())
    p = out / "metrics.csv"
    if p.exists() and p.stat().st_size:
        text = p.read_text()
        assert text.endswith("\n")
        rows = list(csv.reader(text.splitlines()))
        assert all(len(r) == len(rows[0]) for r in rows)
    if io.latest_step(str(out)) is not None:
        _final_params(out)
    return not (out / "summary.json").exists() or json.loads((out / "summary.json").read_text())["status"]


@pytest.mark.long
def test_sigkill_at_random_moments_leaves_complete_files_and_resume_finishes_identically(tmp_path):
    """A 20-chunk run killed up to 3 times at random moments (seeded), each time resumed; then finished.
    Its metrics.csv equals the uninterrupted run's byte for byte."""
    ref, out = tmp_path / "ref", tmp_path / "run"
    cmd = [sys.executable, "-m", "pgjax"]
    argv = lambda o: tabular_argv(o, iterations=40)
    t0 = time.perf_counter()
    assert subprocess.run(cmd + argv(ref), cwd=ROOT, capture_output=True, timeout=600).returncode == 0
    wall = time.perf_counter() - t0
    rng = random.Random(0)
    per_chunk = json.loads((ref / "summary.json").read_text())["run_s"] / 20
    landed = []   # chunks done when each kill landed (None: before the first chunk finished)
    summary = lambda: json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else None
    for attempt in range(3):
        resume = (out / "config.json").exists()
        p = subprocess.Popen(cmd + (["train", "--resume", str(out), "--quiet"] if resume else argv(out)),
                             cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if attempt == 0:   # anywhere: start-up, compilation or training, but before the end
            # A faster second start (compilation cache, less load) must not let the run finish
            # before the kill: stop waiting once a seeded number of chunks (< 20) is done.
            until, cap = time.time() + rng.uniform(0.1, 0.6) * wall, rng.randint(1, 8)
            while time.time() < until and (summary() or {}).get("chunks_done", 0) < cap \
                    and p.poll() is None:
                time.sleep(0.02)
        else:              # during training: after this process's first chunk, within a few chunks
            before = (summary() or {}).get("chunks_done", 0)
            deadline = time.time() + 300
            while (summary() or {}).get("chunks_done", 0) <= before and time.time() < deadline \
                    and p.poll() is None:
                time.sleep(0.02)
            time.sleep(rng.uniform(0.0, 1.5) * per_chunk)
        p.send_signal(signal.SIGKILL)
        p.wait()
        status = _check_files_complete(out)
        landed.append((summary() or {}).get("chunks_done"))
        if status == "finished":
            break
    assert any(k is not None and 0 < k < 20 for k in landed), landed  # a kill landed mid-run
    if _check_files_complete(out) != "finished":
        final = ["train", "--resume", str(out), "--quiet"] if (out / "config.json").exists() else argv(out)
        r = subprocess.run(cmd + final, cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
    assert (out / "metrics.csv").read_bytes() == (ref / "metrics.csv").read_bytes()
    print("chunks done at each kill:", landed)


def test_sigterm_stops_after_the_chunk_with_status_and_143(tmp_path):
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "pgjax"] + tabular_argv(out, iterations=400), cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while not (out / "summary.json").exists() and time.time() < deadline:
        time.sleep(0.2)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 143, err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and 1 <= s["chunks_done"] < 200
    assert "Traceback" not in err and "--resume" in err
    assert io.latest_step(str(out)) == s["chunks_done"]  # the chunk in flight was finished and saved


def test_sigint_during_compilation_exits_130_in_one_line(tmp_path):
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "pgjax"] + tabular_argv(out) + ["--cache", ""], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while not (out / "config.json").exists() and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 130, err
    assert "Traceback" not in err and len([ln for ln in err.splitlines() if ln.strip()]) == 1, err
    assert not (out / "summary.json").exists()


def test_a_diverged_run_is_reported_and_never_scores(tmp_path, capsys):
    """The issue's reproduction (lr 1e30; here on the tabular MDP, where NaN params gave a finite
    eval of 3.5): exit 3, status diverged, no score, no non-finite checkpoint, one-line message."""
    out = tmp_path / "run"
    rc = main(["train", "--env", "tabular", "--method", "ppo", "--lr", "1e30", "--num-envs", "8",
               "--iterations", "4", "--eval-every", "2", "--eval-envs", "2", "--out", str(out), "--quiet"])
    assert rc == runs.EXIT_DIVERGED
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "diverged" and s["message"].startswith("diverged: ")
    assert s["eval_return_mean"] is None and s["best_eval_return_mean"] is None
    assert io.latest_step(str(out)) is None  # it diverged in chunk 1: nothing finite to keep
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("pgjax:")]
    assert len(err) == 1 and "iteration" in err[0]


@pytest.mark.long   # a Brax compile; the tabular divergence test keeps the NaN guard in make test
def test_brax_evaluation_of_nan_params_scores_nan_not_the_maximum():
    """NaN physics never terminates a Brax episode: the eval must not report the episode length."""
    import jax.numpy as jnp

    from pgjax.registry import presets
    from pgjax.agents.rollout import evaluate
    cfg = presets.make_config("inverted_pendulum", "ppo", backend="spring", episode_length=50)
    params = jax.tree.map(lambda x: x * jnp.nan, cfg.policy.init(jax.random.PRNGKey(0)))
    ret = evaluate(cfg.env, cfg.policy, params, jax.random.PRNGKey(1), 2, 50, cfg.action_to_env)
    assert np.all(np.isnan(np.asarray(ret)))


def test_divergence_in_a_later_chunk_keeps_the_last_finite_checkpoint(tmp_path):
    """An optimiser that emits NaN updates from its 5th step on: chunks 1–2 (4 iterations) are
    finite and checkpointed, chunk 3 diverges and is not."""
    import dataclasses

    import jax.numpy as jnp
    import optax

    from pgjax.registry import presets
    from pgjax.agents.train import default_optimizer

    def nan_after_4(hp, total, anneal):
        def init(params):
            return jnp.zeros((), jnp.int32)

        def update(g, count, params=None):
            bad = jnp.where(count >= 4, jnp.nan, 1.0)
            return jax.tree.map(lambda x: x * bad, g), count + 1
        return optax.chain(default_optimizer(hp, total, anneal), optax.GradientTransformation(init, update))

    cfg = dataclasses.replace(presets.make_config("tabular", "gae", num_envs=8, num_iterations=8, eval_every=2),
                              optimizer=nan_after_4)
    opts = runs.RunOptions(out=str(tmp_path / "run"), quiet=True)
    runs.prepare_out_dir(opts)
    msgs = []
    s, code = runs.run(cfg, opts, say=msgs.append)
    assert code == runs.EXIT_DIVERGED and s["status"] == "diverged" and s["chunks_done"] == 3
    assert s["diverged_at_iteration"] in (5, 6) and "chunk 2" in msgs[-1]
    assert io.latest_step(opts.out) == 2
    assert s["eval_return_per_seed"][0] is None or np.isnan(s["eval_return_per_seed"][0])
    rows = list(csv.DictReader(open(tmp_path / "run" / "metrics.csv")))
    assert len(rows) == 6  # the diverged chunk's rows are kept (they show where it went wrong)


@pytest.mark.parametrize("make_bad, expect", [
    (lambda p: (p.write_text("x"), str(p))[1], "is a file"),
    (lambda p: (p.mkdir(), (p / "f").write_text("x"), str(p / "f" / "sub"))[2], "not writable"),
])
def test_bad_out_is_refused_before_compiling(tmp_path, capsys, make_bad, expect):
    target = make_bad(tmp_path / "o")
    t = time.perf_counter()
    assert main(tabular_argv(target)) == 2
    err = capsys.readouterr().err
    assert expect in err and "Traceback" not in err and time.perf_counter() - t < 30


def test_existing_run_is_refused_unless_overwrite_or_resume(reference, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(tabular_argv(out, iterations=4)) == 0
    before = (out / "metrics.csv").read_bytes()
    assert main(tabular_argv(out, iterations=2)) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert (out / "metrics.csv").read_bytes() == before and json.loads((out / "config.json").read_text())[
        "settings"]["num_iterations"] == 4  # untouched by the refused run
    assert main(tabular_argv(out, iterations=2, extra=["--overwrite"])) == 0
    assert json.loads((out / "summary.json").read_text())["chunks_done"] == 1
    assert main(["train", "--resume", str(out), "--quiet"]) == 2  # finished: nothing to do
    assert main(["train", "--resume", str(out), "--lr", "0.1"]) == 2


def test_seed_index_runs_exactly_that_seed(reference, tmp_path):
    out = tmp_path / "one"
    assert main(tabular_argv(out, extra=["--seed-index", "1"])) == 0
    rows = lambda p: list(csv.DictReader(open(p / "metrics.csv")))
    one, ref = rows(out), [r for r in rows(reference) if r["seed"] == "1"]
    assert len(one) == len(ref) == 8 and all(r["seed"] == "1" for r in one)
    for a, b in zip(one, ref):
        for col in ("loss", "train_return", "eval_return"):
            if b[col]:
                np.testing.assert_allclose(float(a[col]), float(b[col]), rtol=1e-4, atol=1e-5)
    assert main(tabular_argv(tmp_path / "bad", extra=["--seed-index", "2"])) == 2


def test_eval_and_tensorboard(reference, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    t = time.perf_counter()
    assert main(["eval", str(reference), "--html", str(tmp_path / "file" / "e.html")]) == 2   # before evaluating
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a writable directory" in err[0] and time.perf_counter() - t < 10, err
    assert main(["eval", str(reference), "--episodes", "4"]) == 0
    r = json.loads((reference / "eval.json").read_text())
    assert r["seeds"] == [0, 1] and r["finite"] and len(r["return_per_seed"]) == 2
    pytest.importorskip("tensorboardX")
    out = tmp_path / "tb"
    assert main(tabular_argv(out, iterations=4, extra=["--tensorboard"])) == 0
    assert any(f.startswith("events") for f in os.listdir(out / "tensorboard"))


def test_checkpoints_hold_zero_size_leaves(tmp_path):
    """MJX's pipeline state has zero-size arrays (``act``), which orbax refuses to store."""
    tree = {"empty": np.zeros((2, 0), np.float32), "x": np.arange(6.0).reshape(2, 3),
            "k": np.array([1, 2], np.uint32)}
    io.save_state(str(tmp_path), 3, tree, {"chunks_done": 3})
    like = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), tree)
    back, meta = io.restore_state(str(tmp_path), like)
    assert meta == {"chunks_done": 3} and io.latest_step(str(tmp_path)) == 3
    for k in tree:
        assert back[k].shape == tree[k].shape and back[k].dtype == tree[k].dtype
        np.testing.assert_array_equal(np.asarray(back[k]), tree[k])
