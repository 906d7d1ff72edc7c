"""``benchmarks/protocol.py``: held-out seeds never meet tuning seeds, the choice is frozen, and the
statistics match independent references (hand enumeration, the Welch formula, ``statistics.stdev``)."""
import json
import math
import statistics

import numpy as np
import pytest

from experiment_scripts import load_benchmark

protocol = load_benchmark("protocol")


def _curve(last):
    return [{"env_steps": 1000 * i, "eval_return": r} for i, r in enumerate([0.0] * 9 + [last])]


def test_held_out_seeds_meet_no_tuning_or_earlier_seed():
    assert not set(protocol.HELDOUT_SEEDS) & (set(protocol.TUNING_SEEDS) | set(protocol.SEEN_BEFORE))
    with pytest.raises(ValueError, match=r"held-out seeds \[100\] were seen by tuning"):
        protocol.check_seeds((100,), (100, 1000))
    with pytest.raises(ValueError, match=r"\[1\] were seen"):
        protocol.check_seeds((100,), (1, 1000))
    with pytest.raises(ValueError, match="repeat"):
        protocol.check_seeds((100,), (1000, 1000))
    protocol.check_seeds((100,), (1000, 1001))


def test_a_held_out_run_is_refused_on_a_seed_a_tuning_run_recorded(tmp_path):
    (tmp_path / "tuning").mkdir()
    (tmp_path / "tuning" / "hopper-pgjax_ppo-config3-seed7.json").write_text(json.dumps({"seed": 7}))
    with pytest.raises(ValueError, match="seed 7 was seen by tuning"):
        protocol.refuse_seen_seed(str(tmp_path), 7)
    with pytest.raises(ValueError, match="seed 0 was seen"):
        protocol.refuse_seen_seed(str(tmp_path), 0)
    protocol.refuse_seen_seed(str(tmp_path), 1000)


def test_the_choice_is_the_best_tuning_run_and_a_nan_never_wins():
    runs = [{"config": 0, "settings": {"lr": 1}, "curve": _curve(10.0)},
            {"config": 1, "settings": {"lr": 2}, "curve": _curve(math.nan)},
            {"config": 2, "settings": {"lr": 3}, "curve": _curve(30.0)},
            {"config": 3, "settings": {"lr": 4}, "curve": _curve(30.0)}]
    assert protocol.choose(runs)["config"] == 2          # highest; the tie goes to the lower id
    assert protocol.choose(runs[:2])["config"] == 0


def test_a_frozen_choice_is_not_overwritten_and_moved_settings_are_refused(tmp_path):
    run = {"config": 2, "settings": {"lr": 3e-4, "gamma": 0.995}, "curve": _curve(5.0)}
    protocol.freeze(str(tmp_path), "hopper", "brax_ppo", run)
    protocol.freeze(str(tmp_path), "hopper", "brax_ppo", run)    # the same choice again: fine
    with pytest.raises(ValueError, match="already freezes config 2"):
        protocol.freeze(str(tmp_path), "hopper", "brax_ppo", {**run, "config": 4, "settings": {"lr": 1e-3}})
    assert protocol.frozen_settings(str(tmp_path), "hopper", "brax_ppo", run["settings"]) == run["settings"]
    with pytest.raises(ValueError, match="moved since they were frozen"):
        protocol.frozen_settings(str(tmp_path), "hopper", "brax_ppo", {"lr": 3e-4, "gamma": 0.97})
    with pytest.raises(ValueError, match="run the tuning phase first"):
        protocol.frozen_settings(str(tmp_path), "ant", "brax_ppo")


def test_side_statistics_use_the_sample_sd_and_an_iqm_interval_around_its_point():
    x, y = [1.0, 2.0, 4.0, 8.0, 16.0], [3.0, 3.5, 5.0, 9.0, 10.0]
    s = protocol.side_statistics(x, y)
    assert s["last10"]["mean"] == pytest.approx(statistics.mean(y))
    assert s["last10"]["sd"] == pytest.approx(statistics.stdev(y))
    assert s["final"]["sd"] == pytest.approx(statistics.stdev(x))        # n − 1, not the population SD
    assert s["final"]["sd"] != pytest.approx(statistics.pstdev(x))
    p, lo, hi = s["final"]["iqm"]
    assert lo <= p <= hi and p == pytest.approx(np.mean([2.0, 4.0, 8.0]))   # 25 % trimmed from each end


def test_pairwise_matches_the_welch_formula_and_calls_overlap_a_tie():
    from scipy.stats import t as student_t
    a, b = [10.0, 12.0, 11.0, 13.0, 12.5], [9.0, 14.0, 8.0, 15.0, 10.0]
    va, vb, na, nb = statistics.variance(a), statistics.variance(b), len(a), len(b)
    tstat = (statistics.fmean(a) - statistics.fmean(b)) / math.sqrt(va / na + vb / nb)
    df = (va / na + vb / nb) ** 2 / ((va / na) ** 2 / (na - 1) + (vb / nb) ** 2 / (nb - 1))
    r = protocol.pairwise(a, b, (11.8, 11.0, 12.5), (10.0, 8.5, 14.0))
    assert r["welch_p"] == pytest.approx(2 * student_t.sf(abs(tstat), df), rel=1e-9)
    assert r["verdict"] == "tie" and 0 < r["mann_whitney_p"] <= 1
    assert protocol.pairwise(a, b, (20.0, 19.0, 21.0), (10.0, 8.5, 14.0))["verdict"] == "tie"   # p ≈ 0.7
    hi, lo = [20.0, 21.0, 19.5, 20.5, 21.5], [10.0, 11.0, 9.5, 10.5, 9.0]
    assert protocol.pairwise(hi, lo, (20.5, 19.8, 21.2), (10.0, 9.4, 10.8))["verdict"] == "ahead"
    assert protocol.pairwise(lo, hi, (10.0, 9.4, 10.8), (20.5, 19.8, 21.2))["verdict"] == "behind"


def test_probability_of_improvement_is_the_pair_count_averaged_over_envs():
    xs, ys = [[1.0, 3.0], [5.0, 5.0, 5.0]], [[2.0], [5.0, 4.0]]
    # env 0: pairs (1,2) lose, (3,2) win -> 1/2; env 1: 3 ties with 5 (½ each) and 3 wins over 4 -> 3/4
    p, lo, hi = protocol.probability_of_improvement(xs, ys, reps=500)
    assert p == pytest.approx((0.5 + 0.75) / 2) and lo <= p <= hi
    assert protocol.probability_of_improvement([[1.0]], [[0.0]], reps=50)[0] == 1.0
    assert protocol.probability_of_improvement([[0.0]], [[0.0]], reps=50)[0] == 0.5


def test_every_side_tunes_six_configs_that_keep_its_iteration_and_the_shared_eval_steps():
    """Equal tuning budget: the same six moves from each side's published settings; none changes an
    iteration's size, which divides the shared eval interval, so every side evaluates at the same
    env steps. Brax's hopper and walker2d start from Playground's γ 0.995, not its ant settings."""
    loco = load_benchmark("locomotion")
    size_keys = ("num_envs", "num_steps", "batch_size", "num_minibatches", "unroll_length")
    for env in loco.ENVS:
        for side in loco.SIDES:
            cs = loco.tuning_configs(side, env)
            assert len(cs) == loco.CONFIGS == 6 and cs[0][2] == loco.published(side, env)
            assert len({json.dumps(c, sort_keys=True) for _, _, c in cs}) == 6, (env, side)
            assert all({k: c.get(k) for k in size_keys} == {k: cs[0][2].get(k) for k in size_keys} for _, _, c in cs)
            if side.startswith("pgjax_"):
                s = loco.presets.resolve(env, side[len("pgjax_"):])
                per_iter = s["num_envs"] * s["num_steps"]
            elif side == "brax_ppo":
                b = loco.BRAX_PUBLISHED[env]
                per_iter = b["batch_size"] * b["num_minibatches"] * b["unroll_length"]
            else:
                per_iter = loco.REJAX_PUBLISHED[env]["num_envs"] * loco.REJAX_PUBLISHED[env]["num_steps"]
            assert loco.EVAL_INTERVAL % per_iter == 0, (env, side, per_iter)
    assert loco.published("brax_ppo", "hopper")["discounting"] == 0.995
    assert loco.published("brax_ppo", "walker2d")["discounting"] == 0.995


def test_the_compile_clock_counts_nested_spans_once_and_starts_cold():
    """``common.CompileClock``: a union of spans (a trace inside a trace counts once), and a compile
    after ``start`` is measured again (JAX's in-memory caches cleared: cold)."""
    import jax
    import jax.numpy as jnp
    common = load_benchmark("common")
    assert common.CompileClock.union_s([(0, 2), (1, 3), (5, 6), (5.5, 5.7)]) == 4.0
    assert common.CompileClock.union_s([]) == 0.0
    clock = common.CompileClock().start()
    inner = jax.jit(lambda x: x * 3.0)
    f = jax.jit(lambda x: jnp.sin(inner(x)).sum())
    f(jnp.ones(7)).block_until_ready()
    first = clock.record()
    assert first["programs"] >= 1 and 0 < first["backend_s"] <= first["total_s"]
    assert first["persistent_cache"] is None or isinstance(first["persistent_cache"], str)
    f(jnp.ones(7)).block_until_ready()
    assert clock.record()["programs"] == first["programs"]     # cached: nothing new
    clock.start()
    f(jnp.ones(7)).block_until_ready()
    assert clock.record()["programs"] >= 1                     # cold again after start


def _run(env, side, seed, finals, walls, steps=(0, 100, 200), **extra):
    return {"env": env, "side": side, "seed": seed, "train_steps_per_s": 1000.0, "wall_without_eval_s": walls[-1] / 2,
            "compile": {"total_s": 3.0}, "load_before": [0.1, 0.2, 0.3],
            "curve": [{"env_steps": s, "wall_s": w, "eval_return": r} for s, w, r in zip(steps, walls, finals)],
            **extra}


def _fair_fixture(tmp_path, brax_steps=(0, 100, 200)):
    loco = load_benchmark("locomotion")
    out = tmp_path / "fair"
    for seed in protocol.HELDOUT_SEEDS:
        k = seed % 10
        for side, finals, walls, steps in (("pgjax_ppo", (0, 90 + k, 100 + k), (1, 2, 4), (0, 100, 200)),
                                           ("brax_ppo", (0, 5, 10 + k), (5, 10, 20), brax_steps)):
            path = out / "heldout" / f"hopper-{side}-seed{seed}.json"
            loco.common.write_json_atomic(str(path), _run("hopper", side, seed, finals, walls, steps))
    for venv, sps in (("pgjax", 100.0), ("brax", 80.0)):
        loco.common.write_json_atomic(str(out / "controls" / f"physics-hopper-{venv}-round0.json"), {
            "env": "hopper", "venv": venv, "steps_per_s": sps, "load_before": [0.1], "hardware": {
                "versions": {"jax": "0.10.2" if venv == "pgjax" else "0.9.2"}}})
    for side, net, sps in (("pgjax_ppo", "default", 3000.0), ("brax_ppo", "default", 500.0),
                           ("brax_ppo", "matched", 1500.0)):
        loco.common.write_json_atomic(str(out / "controls" / f"throughput-hopper-{side}-{net}.json"), {
            "env": "hopper", "side": side, "network": net, "train_steps_per_s": sps, "compile": {"total_s": 2.0}})
    import argparse
    a = argparse.Namespace(out=str(out), argv=["--phase", "summary"], fast=True)
    f = dict(interval=100, tune=1, heldout=2, configs=6)
    return loco, loco.fair_summary(a, f)


def test_the_fair_summary_states_each_goal_with_its_measured_value(tmp_path):
    """Synthetic held-out runs where pgjax is far ahead on one env: the verdict, the goals (IQM ≥ the
    best baseline's; "ahead" on one env, not two; wall to Brax's final IQM at 2 s of Brax's 20 s),
    the physics control's venv ratio and the matched-network throughput ratio (3000 / 1500)."""
    _, s = _fair_fixture(tmp_path)
    assert s["envs"]["hopper"]["pairs"]["pgjax_ppo vs brax_ppo"]["verdict"] == "ahead"
    assert s["envs"]["hopper"]["eval_steps_equal"] is True
    g = s["goals"]
    assert g["iqm_ge_best_every_env"] is True and g["ahead_on"] == ["hopper"] and g["ahead_on_two"] is False
    assert g["per_env"]["hopper"]["wall_ratio_to_best_final"] == pytest.approx(2 / 20)
    assert g["wall_ratio_met"] is True
    assert g["matched_throughput_ratio"] == {"hopper": pytest.approx(2.0)} and g["matched_throughput_met"]
    c = s["controls"]["hopper"]
    assert c["physics"]["brax"]["ratio_to_pgjax_venv"] == pytest.approx(0.8)
    assert c["pgjax_ppo_over_brax_default"] == pytest.approx(6.0)
    side = s["envs"]["hopper"]["sides"]["pgjax_ppo"]
    assert side["compile_total_s"] == 3.0 and side["wall_without_eval_s"] == 2.0
    # the page shows final and last-10 % alike (IQM, mean ± sample SD): set the last-10 % apart and read it back
    path = tmp_path / "fair" / "summary.json"
    summary = json.loads(path.read_text())
    summary["envs"]["hopper"]["sides"]["pgjax_ppo"]["last10"].update(mean=123.0, sd=4.0)
    path.write_text(json.dumps(summary))
    results = load_benchmark("results")
    (tmp_path / "root").mkdir()
    (tmp_path / "root" / "locomotion").symlink_to(tmp_path)
    lines = "\n".join(results._fair_locomotion(str(tmp_path / "root"))[1]).splitlines()
    head = next(line for line in lines if line.startswith("| side | held-out seeds"))
    row = next(line for line in lines if line.startswith("| pgjax_ppo | 5 |"))
    cells = dict(zip(head.split(" | "), row.split(" | ")))
    assert cells["last-10% mean ± sample SD"] == "123 ± 4" and cells["final mean ± sample SD"] != "123 ± 4"


def test_sides_evaluated_at_different_steps_are_flagged(tmp_path):
    _, s = _fair_fixture(tmp_path, brax_steps=(0, 120, 200))
    assert s["envs"]["hopper"]["eval_steps_equal"] is False


def test_a_side_s_interval_does_not_move_when_another_side_s_files_are_set_aside(tmp_path):
    """Each (env, side) row's bootstrap seed comes from its names, not its place in the table:
    setting Brax's held-out files aside (as rejax's were after its eval fix) leaves pgjax's interval
    exactly as it was."""
    loco, s = _fair_fixture(tmp_path)
    before = s["envs"]["hopper"]["sides"]["pgjax_ppo"]["final"]["iqm"]
    for path in (tmp_path / "fair" / "heldout").glob("hopper-brax_ppo-*.json"):
        path.unlink()
    import argparse
    after = loco.fair_summary(argparse.Namespace(out=str(tmp_path / "fair"), argv=[], fast=True),
                              dict(interval=100, tune=1, heldout=2, configs=6))
    assert after["envs"]["hopper"]["sides"]["pgjax_ppo"]["final"]["iqm"] == before


def test_an_env_missing_a_held_out_seed_on_a_side_is_interim_and_in_no_aggregate_or_goal(tmp_path):
    """Held-out seeds run over several sessions: until every side has every seed, the env's rows are
    shown but it enters neither the probability of improvement nor a goal, and the page says so."""
    loco, s = _fair_fixture(tmp_path)
    assert s["envs"]["hopper"]["complete"] is True and s["goals"]["interim"] == []
    assert s["probability_of_improvement"]["pgjax_ppo vs brax_ppo"]["envs"] == ["hopper"]
    (tmp_path / "fair" / "heldout" / "hopper-brax_ppo-seed1004.json").unlink()
    import argparse
    s = loco.fair_summary(argparse.Namespace(out=str(tmp_path / "fair"), argv=[], fast=True),
                          dict(interval=100, tune=1, heldout=2, configs=6))
    assert s["envs"]["hopper"]["complete"] is False
    assert s["envs"]["hopper"]["sides"]["brax_ppo"]["seeds_run"] == [1000, 1001, 1002, 1003]
    assert s["probability_of_improvement"] == {} and s["goals"]["per_env"] == {}
    assert s["goals"]["interim"] == ["hopper"] and s["goals"]["iqm_ge_best_every_env"] is None
    results = load_benchmark("results")
    (tmp_path / "root").mkdir()
    (tmp_path / "root" / "locomotion").symlink_to(tmp_path)   # the page reads ROOT/locomotion/fair/
    page = "\n".join(results._fair_locomotion(str(tmp_path / "root"))[1])
    assert "### hopper (interim" in page and "- **Interim envs, not counted:** hopper." in page


def test_the_sides_run_interleaved_and_held_out_runs_follow_the_frozen_choice(tmp_path, monkeypatch):
    """The fair protocol's order: inside each tuning config, and inside each held-out seed, every
    side runs once before the next starts (their timings meet the same load); held-out runs use
    the frozen settings. ``_run_one`` is stubbed: no training."""
    loco = load_benchmark("locomotion")
    calls = []

    def fake_run(a, env, side, seed, settings, budget, interval, path, config=None):
        calls.append((side, seed, config))
        ret = 10.0 + (config or 0) if side != "brax_ppo" else 5.0
        loco.common.write_json_atomic(path, {
            "env": env, "side": side, "seed": seed, "tuning_config": config, "tuned_settings": settings,
            "preset_hash": loco._preset_hash(side, env), "settings": settings,
            "curve": [{"env_steps": s, "wall_s": 1.0 + s, "eval_return": ret} for s in (0, interval, budget)]})

    monkeypatch.setattr(loco, "_run_one", fake_run)
    sides = "pgjax_ppo,brax_ppo"
    out = str(tmp_path / "fair")
    assert loco.main(["--fast", "--envs", "hopper", "--sides", sides, "--out", out, "--phase", "tune"]) == 0
    assert calls == [("pgjax_ppo", 100, 0), ("brax_ppo", 100, 0), ("pgjax_ppo", 100, 1), ("brax_ppo", 100, 1)]
    calls.clear()
    assert loco.main(["--fast", "--envs", "hopper", "--sides", sides, "--out", out, "--phase", "heldout"]) == 0
    assert calls == [("pgjax_ppo", 1000, None), ("brax_ppo", 1000, None), ("pgjax_ppo", 1001, None),
                     ("brax_ppo", 1001, None)]
    frozen = protocol.frozen_settings(out, "hopper", "pgjax_ppo")
    assert frozen == loco.tuning_configs("pgjax_ppo", "hopper", 2)[1][2]      # config 1 scored higher
    with open(tmp_path / "fair" / "heldout" / "hopper-pgjax_ppo-seed1000.json") as f:
        assert json.load(f)["tuned_settings"] == frozen


def test_the_experiments_helpers_re_export_every_benchmark_helper():
    """``experiments/common.py`` is what a benchmark's ``import common`` gets when a test loads it:
    a helper it does not re-export fails only on that path (``CompileClock`` and ``loadavg`` once did)."""
    import inspect
    from experiment_scripts import ROOT, load_module
    bench = load_module("bench_common_direct", f"{ROOT}/benchmarks/common.py")
    exp = load_module("exp_common_direct", f"{ROOT}/experiments/common.py")
    public = {n for n, v in vars(bench).items() if not n.startswith("_")
              and (inspect.isfunction(v) or inspect.isclass(v)) and v.__module__ == bench.__name__}
    aliases = {"hardware_record", "hardware_line", "machine_speed", "loadavg"}   # pgjax.runner.machine's
    missing = sorted(n for n in public | aliases if not hasattr(exp, n))
    assert missing == []


@pytest.mark.parametrize("sig,code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_whose_raise_was_lost_still_stops_the_benchmark_in_one_line(sig, code):
    """A Ctrl-C during an in-process XLA compile can be raised inside a callback that swallows it
    (three went unheeded in ant's controls: seen). Here the raise is swallowed on purpose; the
    recorded signal must still stop the benchmark at the pgjax run's first chunk, exit 130/143 and
    say so in one line, and the script must not go on."""
    import subprocess
    import sys
    from experiment_scripts import ROOT
    script = f"""
import os, signal, sys
sys.path.insert(0, "benchmarks")
import common
from pgjax.agents.train import seed_keys
from pgjax.registry import presets

def main():
    try:
        os.kill(os.getpid(), signal.{sig})   # the raise lands here and is swallowed
    except BaseException:
        pass
    cfg = presets.make_config("tabular", "ppo", num_envs=4, num_iterations=4, eval_every=2, eval_envs=2)
    common.pgjax_run(cfg, seed_keys(0, 1))
    print("went on", flush=True)
    return 0

common.run_resumable(main, "test")
"""
    p = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=300)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == code, p.stderr
    assert "went on" not in p.stdout
    assert len(lines) == 1 and f"interrupted by {sig}" in lines[0], p.stderr
