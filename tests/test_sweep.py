"""``pgjax sweep``: grids parsed and refused strictly, configs split into programs by shape, each
(config, seed) of a sweep equal to that run trained alone by ``pgjax train``, a diverged config
scored NaN while the others go on, an interrupted sweep resumed to the same bytes, the batching rule,
the bootstrap intervals against a direct numpy bootstrap, 2 simulated CPU devices and 2 localhost
processes (``jax.distributed``) against one. Tiny configs (bandit and tabular envs); the timings
live in ``benchmarks/sweep.py``."""
import csv
import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from pgjax import cli
from pgjax.registry import presets
from pgjax.runner import stats
from pgjax.runner import sweep

TINY = ["--num-envs", "8", "--num-iterations", "4", "--eval-every", "2", "--eval-envs", "2"]
BANDIT = ["--env", "two_action", "--method", "reinforce"] + TINY


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _sweep_metrics(out):
    """{(config, seed, iteration): row} over every run directory of a sweep."""
    rows = {}
    for d in sorted(os.listdir(os.path.join(out, "runs"))):
        for r in _rows(os.path.join(out, "runs", d, "metrics.csv")):
            rows[(int(r["config"]), int(r["seed"]), int(r["iteration"]))] = r
    return rows


def test_grids_are_typed_by_the_settings_table_and_bad_items_are_refused_in_one_line():
    axes = sweep.parse_grid(["lr=1e-3,3e-4", "hidden=64x64,32", "num_envs=8,16", "anneal_lr=true,false"])
    assert axes == {"lr": [1e-3, 3e-4], "hidden": [[64, 64], [32]], "num_envs": [8, 16],
                    "anneal_lr": [True, False]}
    for item, msg in [("lr", "expected NAME=V1,V2"), ("bogus=1", "unknown setting 'bogus'"),
                      ("lr=abc", "'abc' is not a float"), ("num_envs=1.5", "is not a int"),
                      ("lr=0.1,0.1", "repeated"), ("hidden=64y", "layer list")]:
        with pytest.raises(presets.ConfigError, match=msg):
            sweep.parse_grid([item])
    with pytest.raises(presets.ConfigError, match="given twice"):
        sweep.parse_grid(["lr=0.1", "lr=0.2"])


def test_configs_that_change_shapes_are_separate_programs_and_a_bad_point_is_named():
    pts = sweep.expand({"hidden": [[8], [16]], "lr": [0.1, 0.2], "gamma": [0.9, 0.99]})
    p = sweep.plan("tabular", ["gae", "ppo"], pts, seeds=3, num_envs=8)
    assert len(p.configs) == 16 and len(p.programs) == 4       # 2 methods × 2 network sizes
    for prog in p.programs:
        assert len(prog.configs) == 4                          # lr × gamma vmapped in one program
        assert len({tuple(p.configs[c].settings["hidden"]) for c in prog.configs}) == 1
    us = sweep.units(p, {g.index: 5 for g in p.programs})
    assert [(a, b) for k, a, b in us if k == 0] == [(0, 5), (5, 10), (10, 12)]   # 12 runs, last group short
    assert sweep.share(us, 1, 2) == us[1::2]
    axis = sweep.program_axis(p, p.programs[0], [(0, 5), (10, 12)])
    assert axis.labels["seed"] == [0, 1, 2, 0, 1, 1, 2] and axis.labels["config"][:4] == [0, 0, 0, 1]
    np.testing.assert_allclose(np.asarray(axis.hparams.lr)[:3], p.configs[0].settings["lr"])
    with pytest.raises(presets.ConfigError, match=r"gae at lr=-1.0: lr must be"):
        sweep.plan("tabular", ["gae"], [{"lr": -1.0}])
    with pytest.raises(presets.ConfigError, match="both swept and fixed"):
        sweep.plan("tabular", ["gae"], [{"lr": 0.1}], lr=0.2)
    with pytest.raises(presets.ConfigError, match="clip_eps is not used by reinforce"):
        sweep.plan("tabular", ["reinforce"], sweep.expand({"clip_eps": [0.1]}))


def test_each_run_of_a_sweep_equals_that_run_trained_alone_and_a_diverged_config_scores_nan(tmp_path, capsys):
    out = str(tmp_path / "sw")
    code = cli.main(["sweep", *BANDIT, "--grid", "lr=0.05,0.5,3e38", "--seeds", "2", "--batch", "4",
                     "--out", out, "--quiet", "--cache", ""])
    assert code == 0
    printed = capsys.readouterr().out
    assert "(2 diverged)" in printed
    rec = json.load(open(os.path.join(out, "sweep.json")))
    assert [c["point"] for c in rec["configs"]] == [{"lr": 0.05}, {"lr": 0.5}, {"lr": 3e38}]
    got = _sweep_metrics(out)
    alone = str(tmp_path / "alone")
    assert cli.main(["train", *BANDIT, "--lr", "0.5", "--seeds", "2", "--seed-index", "1", "--out", alone,
                     "--quiet", "--cache", ""]) == 0
    for r in _rows(os.path.join(alone, "metrics.csv")):            # config 1 = lr 0.5, seed 1
        s = got[(1, 1, int(r["iteration"]))]
        for k in ("loss", "grad_norm", "entropy", "eval_return"):
            if r[k]:
                np.testing.assert_allclose(float(s[k]), float(r[k]), rtol=1e-5, err_msg=k)
    table = {int(r["config"]): r for r in _rows(os.path.join(out, "sweep.csv"))}
    assert table[2]["finite_seeds"] == "0" and table[2]["final_iqm"] == "nan"
    assert all(got[(2, s, 4)]["eval_return"] == "nan" for s in (0, 1))        # never a number
    assert table[0]["finite_seeds"] == table[1]["finite_seeds"] == "2"
    assert float(table[1]["final_iqm_lo"]) <= float(table[1]["final_iqm"]) <= float(table[1]["final_iqm_hi"])
    assert sorted(os.listdir(os.path.join(out, "figures"))) == ["curves_reinforce.png", "final_vs_lr.png"]
    assert cli.main(["eval", os.path.join(out, "runs", "reinforce-p0")]) == 2      # one line, not a traceback
    assert "program directory of a pgjax sweep" in capsys.readouterr().err


def test_an_interrupted_sweep_resumes_to_the_same_bytes_and_a_rerun_skips_what_finished(tmp_path, capsys):
    args = ["--env", "tabular", "--method", "gae", "--num-envs", "8", "--num-iterations", "6", "--eval-every", "2",
            "--eval-envs", "2", "--grid", "lr=0.05,0.1", "--seeds", "2", "--batch", "2", "--quiet", "--cache", ""]
    ref = str(tmp_path / "ref")
    assert cli.main(["sweep", *args, "--out", ref]) == 0
    out = str(tmp_path / "cut")
    from pgjax.runner import runs
    real_run = runs.run

    def interrupt_after_first_chunk(cfg, opts, say, on_chunk=None, axis=None):
        return real_run(cfg, opts, say, on_chunk=lambda c: c == 1 and os.kill(os.getpid(), signal.SIGINT), axis=axis)
    runs.run = interrupt_after_first_chunk
    try:
        assert cli.main(["sweep", *args, "--out", out]) == 130
    finally:
        runs.run = real_run
    d = os.path.join(out, "runs", "gae-p0")
    assert json.load(open(os.path.join(d, "summary.json")))["status"] == "interrupted"
    assert not os.path.exists(os.path.join(out, "sweep.csv"))
    assert cli.main(["sweep", *args, "--out", out]) == 0
    assert open(os.path.join(d, "metrics.csv"), "rb").read() == \
        open(os.path.join(ref, "runs", "gae-p0", "metrics.csv"), "rb").read()
    capsys.readouterr()
    assert cli.main(["sweep", *args, "--out", out]) == 0
    assert "finished earlier, skipped" in capsys.readouterr().err
    other = [a if a != "lr=0.05,0.1" else "lr=0.05,0.2" for a in args]
    code = cli.main(["sweep", *other, "--out", out])
    assert code == 2
    err = capsys.readouterr().err
    assert "holds a different sweep (config 1's point: " in err and '0.1' in err and '0.2' in err, err


def test_a_sweep_begun_before_a_preset_moved_finishes_with_the_settings_it_recorded(tmp_path, capsys,
                                                                                      monkeypatch, method="gae"):
    """Interrupted, then tabular's preset γ moves: rerunning the command continues the sweep with the
    γ its sweep.json recorded (the same bytes as never interrupted) and says so; a setting the
    command itself states differently is still refused. Refused in one line before session 13."""
    from pgjax.registry import presets
    from pgjax.runner import runs
    args = ["--env", "tabular", "--method", method, "--num-envs", "8", "--num-iterations", "6", "--eval-every",
            "2", "--eval-envs", "2", "--grid", "lr=0.05,0.1", "--seeds", "2", "--batch", "2", "--quiet", "--cache", ""]
    ref, out = str(tmp_path / "ref"), str(tmp_path / "cut")
    assert cli.main(["sweep", *args, "--out", ref]) == 0
    real_run = runs.run
    monkeypatch.setattr(runs, "run", lambda cfg, opts, say, on_chunk=None, axis=None: real_run(
        cfg, opts, say, on_chunk=lambda c: c == 1 and os.kill(os.getpid(), signal.SIGINT), axis=axis))
    assert cli.main(["sweep", *args, "--out", out]) == 130
    monkeypatch.setattr(runs, "run", real_run)
    capsys.readouterr()
    assert cli.main(["sweep", *args, "--out", out]) == 0           # nothing moved: continues as it is
    assert "preset moved" not in capsys.readouterr().err
    d = os.path.join("runs", f"{method}-p0")
    assert open(os.path.join(out, d, "metrics.csv"), "rb").read() == open(os.path.join(ref, d, "metrics.csv"),
                                                                          "rb").read()
    # again, with the preset moved between the interruption and the rerun
    out = str(tmp_path / "cut2")
    monkeypatch.setattr(runs, "run", lambda cfg, opts, say, on_chunk=None, axis=None: real_run(
        cfg, opts, say, on_chunk=lambda c: c == 1 and os.kill(os.getpid(), signal.SIGINT), axis=axis))
    assert cli.main(["sweep", *args, "--out", out]) == 130
    monkeypatch.setattr(runs, "run", real_run)
    gamma = presets.PRESETS["tabular"]["gamma"]
    monkeypatch.setitem(presets.PRESETS, "tabular", dict(presets.PRESETS["tabular"], gamma=0.5))
    capsys.readouterr()
    assert cli.main(["sweep", *args, "--out", out]) == 0
    err = capsys.readouterr().err
    assert f"a preset moved since this sweep began (config 0's gamma: {gamma} -> 0.5)" in err, err
    assert open(os.path.join(out, d, "metrics.csv"), "rb").read() == open(os.path.join(ref, d, "metrics.csv"),
                                                                          "rb").read()
    assert cli.main(["sweep", *args, "--gamma", "0.5", "--out", out]) == 2
    assert "holds a different sweep (config 0's gamma: " in capsys.readouterr().err


@pytest.mark.parametrize("argv, msg", [
    (["--grid", "lr=abc"], "'abc' is not a float"),
    (["--grid", "bogus=1"], "unknown setting 'bogus'"),
    (["--batch", "0"], "--batch must be a positive integer or auto"),
    (["--num-processes", "2", "--process-id", "2"], "--process-id must be in [0, --num-processes)"),
    (["--method", "reinforce,bogus"], "unknown method"),
    (["--sweep-file", "/nonexistent.json"], "cannot read it"),
])
def test_bad_sweep_input_is_one_line_and_exit_2_before_anything_compiles(tmp_path, capsys, argv, msg):
    base = ["sweep", "--env", "two_action", "--out", str(tmp_path / "o"), "--cache", ""]
    if "--method" not in argv:
        base += ["--method", "reinforce"]
    assert cli.main(base + argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pgjax: error:") and msg in err[0], err
    assert not os.path.exists(tmp_path / "o" / "runs")


def test_a_sweep_file_gives_a_list_of_points(tmp_path):
    spec = {"env": "two_action", "methods": ["reinforce"], "points": [{"lr": 0.05}, {"lr": 0.1, "gamma": 0.9}],
            "seeds": 2, "settings": {"num_envs": 8, "num_iterations": 2, "eval_every": 2, "eval_envs": 2},
            "batch": 4}
    path = tmp_path / "s.json"
    path.write_text(json.dumps(spec))
    out = str(tmp_path / "sw")
    assert cli.main(["sweep", "--sweep-file", str(path), "--out", out, "--quiet", "--cache", ""]) == 0
    rows = _rows(os.path.join(out, "sweep.csv"))
    assert [(r["lr"], r["gamma"]) for r in rows] == [("0.05", ""), ("0.1", "0.9")]
    (tmp_path / "bad.json").write_text(json.dumps(dict(spec, bogus=1)))
    with pytest.raises(presets.ConfigError, match="unknown key 'bogus'"):
        sweep.read_sweep_file(str(tmp_path / "bad.json"))


def test_the_batching_rule_never_picks_a_batch_slower_per_run_and_is_measured_once(tmp_path, monkeypatch):
    assert sweep.batch_from_costs({1: 1.0, 2: 0.6, 4: 0.5, 8: 0.51}) == 8     # within 5% of the best
    assert sweep.batch_from_costs({1: 1.0, 2: 1.2, 4: 1.5}) == 1              # costs rise with batch
    assert sweep.batch_from_costs({1: 1.0, 2: 1.03, 4: 0.99}) == 4            # flat: the largest
    calls = []
    monkeypatch.setattr(sweep, "probe_costs", lambda cfg, bs: calls.append(bs) or {b: 1.0 / b for b in bs})
    cfg = presets.make_config("two_action", "reinforce")
    path = str(tmp_path / "rule.json")
    assert sweep.choose_batch(cfg, 6, "k", path)[0] == 6
    assert sweep.choose_batch(cfg, 6, "k", path)[0] == 6 and calls == [[1, 4, 6]]     # measured once
    monkeypatch.undo()
    measured = sweep.probe_costs(cfg, [1, 2], repeats=1)       # one training iteration per call
    assert set(measured) == {1, 2} and all(v > 0 for v in measured.values())


def test_the_probe_runs_in_a_child_that_is_killed_when_it_hangs_and_the_sweep_then_goes_one_run_at_a_time(tmp_path):
    import sys
    import time
    cfg = presets.make_config("two_action", "reinforce")
    measured = sweep.probe_costs_isolated(cfg, [1, 2], timeout_s=120)
    assert set(measured) == {1, 2} and all(v > 0 for v in measured.values())
    t = time.perf_counter()
    with pytest.raises(sweep.ProbeHung, match="no result for batch 1 within 2 s"):
        sweep.probe_costs_isolated(cfg, [1, 2], timeout_s=2,
                                   command=[sys.executable, "-c", "import time; time.sleep(60)"])
    assert time.perf_counter() - t < 30                                    # killed, not waited for
    with pytest.raises(RuntimeError, match="probe failed .exit 3.*boom"):
        sweep.probe_costs_isolated(cfg, [1], timeout_s=60,
                                   command=[sys.executable, "-c", "import sys; sys.exit('boom') if 0 else "
                                            "(sys.stderr.write('boom'), sys.exit(3))"])
    late = ("import os, sys, time\nos.close(1)\nif os.fork() == 0:\n    time.sleep(0.5); "
            "sys.stderr.write('late boom'); os._exit(0)\nos._exit(3)")   # stderr ends after the exit
    with pytest.raises(RuntimeError, match="exit 3.*late boom"):
        sweep.probe_costs_isolated(cfg, [1], timeout_s=60, command=[sys.executable, "-c", late])
    path = str(tmp_path / "rule.json")
    said = []

    def hung(cfg, bs):
        raise sweep.ProbeHung("the probe hung")
    assert sweep.choose_batch(cfg, 6, "k", path, say=said.append, probe=hung)[0] == 1
    assert not (tmp_path / "rule.json").exists() and "batch 1" in said[-1]


def test_bootstrap_intervals_agree_with_a_direct_numpy_bootstrap():
    """The percentile intervals vs an independent numpy resampling of the seeds (another stream): the
    same statistic, so the endpoints agree within Monte Carlo error — with 20,000 resamples each, the
    2.5% quantile's standard error is ≈ 0.02 of the scores' spread here; tolerance 0.1 × std."""
    from scipy.stats import trim_mean
    x = np.random.default_rng(3).gamma(2.0, 50.0, size=10)
    est = stats.interval_estimates(x, reps=20000, seed=1)
    rng = np.random.default_rng(7)
    idx = rng.integers(0, x.size, size=(20000, x.size))
    boot = {"mean": x[idx].mean(1), "median": np.median(x[idx], 1), "iqm": trim_mean(x[idx], 0.25, axis=1)}
    point = {"mean": x.mean(), "median": np.median(x), "iqm": trim_mean(x, 0.25)}
    for k in stats.STATISTICS:
        p, lo, hi = est[k]
        assert p == pytest.approx(point[k], rel=1e-12)
        np.testing.assert_allclose([lo, hi], np.percentile(boot[k], [2.5, 97.5]), atol=0.1 * x.std())
    np.random.seed(0)
    first = stats.interval_estimates(x[:4], reps=2000, seed=5)
    np.random.seed(99)                                        # other draws before: the same intervals
    assert stats.interval_estimates(x[:4], reps=2000, seed=5) == first
    assert np.random.get_state()[1][0] == np.random.RandomState(99).get_state()[1][0]   # state restored
    assert stats.interval_estimates([np.nan, 2.0])["iqm"] == (2.0, 2.0, 2.0)
    assert all(np.isnan(v) for v in stats.interval_estimates([np.nan])["mean"])


def _env(**extra):
    e = dict(os.environ, JAX_PLATFORMS="cpu", **extra)
    e.pop("XLA_FLAGS", None)
    e.update(extra)
    return e


SUB = [sys.executable, "-m", "pgjax", "sweep", "--env", "tabular", "--method", "gae", "--num-envs", "8",
       "--num-iterations", "4", "--eval-every", "2", "--eval-envs", "2", "--grid", "lr=0.05,0.1,0.2",
       "--seeds", "2", "--batch", "2", "--quiet", "--cache", ""]


def _compare(a, b, exact=True, rows=6 * 4):
    ra, rb = _sweep_metrics(a), _sweep_metrics(b)
    assert ra.keys() == rb.keys() and len(ra) == rows
    for k in ra:
        for col in ("loss", "entropy", "eval_return"):
            if exact:
                assert ra[k][col] == rb[k][col], (k, col)
            elif ra[k][col]:
                np.testing.assert_allclose(float(ra[k][col]), float(rb[k][col]), rtol=1e-5)
    drop = lambda rows: [{c: v for c, v in r.items() if c != "wall_s"} for r in rows]
    sa, sb = drop(_rows(os.path.join(a, "sweep.csv"))), drop(_rows(os.path.join(b, "sweep.csv")))
    if exact:
        assert sa == sb
    return sa, sb


@pytest.mark.long
def test_two_cpu_devices_and_two_localhost_processes_agree_with_one_process_on_one_device(tmp_path):
    """One reference sweep; the same sweep on 2 simulated CPU devices (each group's run axis
    split: equal to rtol 1e-5) and as 2 processes sharing OUT (``pgjax.runner.peers``; merged
    results identical: every metrics row and ``sweep.csv`` less its wall time)."""
    one, dev2, two = str(tmp_path / "one"), str(tmp_path / "dev2"), str(tmp_path / "two")
    subprocess.run(SUB + ["--out", one], env=_env(), check=True, capture_output=True, timeout=300)
    procs = [subprocess.Popen(SUB + ["--out", two, "--num-processes", "2",
                                     "--process-id", str(i)], env=_env(), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outs]
    assert sorted(os.listdir(os.path.join(two, "runs"))) == ["gae-p0-proc0of2", "gae-p0-proc1of2"]
    assert "3 configs" in outs[0][0] and "configs" not in outs[1][0]   # process 0 merges and reports
    _compare(one, two, exact=True)
    r = subprocess.run(SUB + ["--out", dev2], env=_env(XLA_FLAGS="--xla_force_host_platform_device_count=2"),
                       check=True, capture_output=True, text=True, timeout=300)
    assert "2 local device(s)" in r.stderr
    _compare(one, dev2, exact=False)


def test_several_cpu_devices_with_brax_physics_are_refused_in_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pgjax", "sweep", "--env", "inverted_pendulum", "--seeds", "2",
                        "--out", str(tmp_path / "o"), "--cache", ""], capture_output=True, text=True, timeout=300,
                       env=_env(XLA_FLAGS="--xla_force_host_platform_device_count=2"))
    err = [ln for ln in r.stderr.splitlines() if ln.startswith("pgjax")]
    assert r.returncode == 2 and len(err) == 1 and "deadlocks on Brax physics" in err[0], r.stderr[-2000:]


def test_sweep_difference_names_what_moved_between_two_records():
    """A rerun into a sweep directory is refused with the first difference named: a resolved
    setting (a preset changed), a point, the seeds, the config count; identical records: None."""
    conf = lambda lr, point=None: dict(id=0, method="ppo", point=point or {}, settings={"lr": lr, "gamma": 0.99},
                                       program=0)
    rec = lambda **k: dict(dict(env="ant", methods=["ppo"], seeds=2, seed=0, configs=[conf(0.001)],
                                batch={"0": 2}, num_processes=1), **k)
    assert sweep.sweep_difference(rec(), rec()) is None
    assert sweep.sweep_difference(rec(), rec(configs=[conf(0.0003)])) == "config 0's lr: 0.001 -> 0.0003"
    assert sweep.sweep_difference(rec(), rec(configs=[conf(0.001, {"lr": 0.1})])) == \
        'config 0\'s point: {} -> {"lr": 0.1}'
    assert sweep.sweep_difference(rec(), rec(seeds=3)) == "seeds: 2 -> 3"
    assert sweep.sweep_difference(rec(), rec(configs=[conf(0.001)] * 2)) == "1 configs -> 2"
    assert sweep.sweep_difference(rec(), rec(batch={"0": 1})) == 'batch: {"0": 2} -> {"0": 1}'


def test_a_sweep_of_a_method_without_a_critic_is_the_same_sweep_when_recorded_and_rebuilt():
    """reinforce on a Brax env reads ``hidden`` but no ``critic_hidden``: completing its record must
    not add one (a first version did; the rerun then called it a moved preset and raised)."""
    p = sweep.plan("inverted_pendulum", ["reinforce"], [{"lr": 1e-3}, {"lr": 3e-3}], seeds=2)
    rec = sweep.plan_record(p, ["lr"], {0: 2})
    old = json.loads(json.dumps(rec))                     # as read back from sweep.json
    assert "critic_hidden" not in old["configs"][0]["settings"]
    assert sweep.sweep_difference(sweep.resolved_again(old), rec) is None
    assert sweep.plan_from_record(old) == p


def test_a_sweep_recorded_before_a_setting_existed_still_continues():
    """``resolved_again`` fills a setting added since the record (``critic_hidden``: the recorded
    ``hidden``), so the record matches today's plan; a setting that really moved is still named."""
    from pgjax.registry import presets
    from pgjax.registry.presets import _jsonable
    now = _jsonable(presets.resolve("hopper", "ppo", hidden=[32]))
    before = {k: v for k, v in now.items() if k != "critic_hidden"}
    rec = lambda settings: dict(env="hopper", methods=["ppo"], seeds=1, seed=0, batch={"0": 1}, num_processes=1,
                                configs=[dict(id=0, method="ppo", point={}, settings=settings, program=0)])
    assert sweep.sweep_difference(rec(before), rec(now)) == "config 0's critic_hidden: null -> [32]"
    assert sweep.sweep_difference(sweep.resolved_again(rec(before)), rec(now)) is None
    moved = dict(before, lr=before["lr"] * 2)
    assert "config 0's lr: " in sweep.sweep_difference(sweep.resolved_again(rec(moved)), rec(now))
    unruled = {k: v for k, v in now.items() if k != "anneal_lr"}     # no rule derives it: not guessed
    assert sweep.sweep_difference(sweep.resolved_again(rec(unruled)), rec(now)) == \
        "config 0's anneal_lr: null -> " + json.dumps(now["anneal_lr"])
    assert not sweep.only_unstated_moved(sweep.resolved_again(rec(unruled)), rec(now), stated=["hidden"])
    assert sweep.only_unstated_moved(sweep.resolved_again(rec(moved)), rec(now), stated=["hidden"])
    assert not sweep.only_unstated_moved(sweep.resolved_again(rec(moved)), rec(now), stated=["hidden", "lr"])
