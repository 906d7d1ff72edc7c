"""``benchmarks/suites.py``: pgjax's PPO beside Brax's PPO (DM Control) and rejax's PPO (gymnax).

Cheap checks (make test): an unknown task is refused in one line naming the valid ones; the
summary of hand-made run files calls overlapping 95% intervals a tie and apart ones higher/lower,
times the peer's final and the CartPole-v1 level from the curves, and states each goal; a rerun
skips the runs whose JSON exists. The ``long`` test runs ``--fast`` end to end with both peer venvs.
"""
import json
import os
import subprocess
import sys

import pytest

from experiment_scripts import ROOT, load_benchmark

suites = load_benchmark("suites")


def test_an_unknown_task_is_refused_naming_the_valid_ones(capsys):
    with pytest.raises(SystemExit) as e:
        suites.parse_args(["--tasks", "CartPole-v1,Pong"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "unknown Pong" in err and "CartpoleBalance" in err and "SpaceInvaders-MinAtar" in err


def _run(task, side, seed, returns, wall_per_eval=10.0):
    curve = [{"env_steps": 1000 * i, "wall_s": 5.0 + wall_per_eval * i, "eval_return": r}
             for i, r in enumerate(returns)]
    return {"side": side, "env": task, "seed": seed, "curve": curve, "train_steps_per_s": 100.0}


def _summary(tmp_path, runs):
    for r in runs:
        (tmp_path / f"{r['env']}-{r['side']}-seed{r['seed']}.json").write_text(json.dumps(r))
    a = suites.parse_args(["--out", str(tmp_path), "--summary"])
    a.argv, a.skipped = [], {}
    return suites.summarise(a, {"cpu_model": "Fixture CPU"})


def test_the_summary_calls_a_tie_a_tie_and_times_the_levels(tmp_path):
    # CartPole-v1: both sides reach 500 on every seed -> the intervals coincide: a tie. pgjax's IQM
    # curve reaches the peer's final (500) at its third eval: wall 5 + 2 × 4 = 13 s; the peer's wall 35 s.
    cart = [_run("CartPole-v1", "pgjax_ppo", s, [10, 200, 500, 500], wall_per_eval=4.0) for s in range(5)]
    cart += [_run("CartPole-v1", "rejax_ppo", s, [10, 100, 300, 500]) for s in range(5)]
    # Acrobot-v1: pgjax's finals (−80 ± 1) are apart from rejax's (−200 ± 1): higher
    acro = [_run("Acrobot-v1", "pgjax_ppo", s, [-500, -80 - s]) for s in range(5)]
    acro += [_run("Acrobot-v1", "rejax_ppo", s, [-500, -200 + s]) for s in range(5)]
    # Breakout: IQM 14 beside 15, the intervals overlap: a tie, not "lower"
    brk = [_run("Breakout-MinAtar", "pgjax_ppo", s, [0, 10 + 2 * s]) for s in range(5)]
    brk += [_run("Breakout-MinAtar", "rejax_ppo", s, [0, 11 + 2 * s]) for s in range(5)]
    out = _summary(tmp_path, cart + acro + brk)
    c, r = out["tasks"]["CartPole-v1"], out["tasks"]["Acrobot-v1"]
    assert c["return_vs_peer"] == "tie" and r["return_vs_peer"] == "higher"
    b = out["tasks"]["Breakout-MinAtar"]
    assert b["sides"]["pgjax_ppo"]["final_iqm"][0] == 14.0 and b["return_vs_peer"] == "tie"
    assert c["peer_final_iqm"] == 500.0
    assert c["sides"]["pgjax_ppo"]["wall_to_peer_final_s"] == 13.0 and c["sides"]["rejax_ppo"]["wall_s"] == 35.0
    assert c["wall_ratio_to_peer_final"] == pytest.approx(13.0 / 35.0)
    assert c["sides"]["pgjax_ppo"]["wall_to_threshold_s"] == 13.0            # CartPole-v1 at 500
    # Acrobot-v1 at Gymnasium's −100: pgjax's IQM curve is there at its second eval (wall 15 s); rejax never
    assert r["sides"]["pgjax_ppo"]["threshold"] == -100.0 and r["sides"]["pgjax_ppo"]["wall_to_threshold_s"] == 15.0
    assert r["sides"]["rejax_ppo"]["wall_to_threshold_s"] is None
    assert b["sides"]["pgjax_ppo"]["threshold"] is None                       # MinAtar publishes no level
    assert out["goals"]["cartpole_500_under_60s"] == {"wall_s": 13.0, "level": 500.0, "limit_s": 60.0, "met": True}
    assert out["goals"]["return_ge_peer"]["met"] is None                   # 10 of the 13 tasks not run yet
    assert out["goals"]["incomplete"]["CheetahRun"] == "not run" and "CartPole-v1" not in out["goals"]["incomplete"]
    # the last 10% of env steps of a 4-eval curve (0..3000) is the final eval alone
    assert c["sides"]["rejax_ppo"]["last10_iqm"][0] == 500.0
    assert (tmp_path / "summary.json").exists()


def test_a_task_s_interval_does_not_move_when_another_task_s_files_are_set_aside(tmp_path):
    """Each (task, side) row's bootstrap seed comes from its names, not its place in the table:
    removing Acrobot-v1's files leaves Breakout-MinAtar's intervals exactly as they were."""
    acro = [_run("Acrobot-v1", side, s, [-500, -80 - 7 * s]) for s in range(5) for side in ("pgjax_ppo", "rejax_ppo")]
    brk = [_run("Breakout-MinAtar", "pgjax_ppo", s, [0, 10 + s * s]) for s in range(5)]
    brk += [_run("Breakout-MinAtar", "rejax_ppo", s, [0, 30 - 3 * s]) for s in range(5)]
    before = _summary(tmp_path, acro + brk)["tasks"]["Breakout-MinAtar"]["sides"]
    for path in tmp_path.glob("Acrobot-v1-*.json"):
        path.unlink()
    after = _summary(tmp_path, [])["tasks"]["Breakout-MinAtar"]["sides"]
    for side in ("pgjax_ppo", "rejax_ppo"):
        assert after[side]["final_iqm"] == before[side]["final_iqm"]
        assert before[side]["final_iqm"][1] < before[side]["final_iqm"][2]      # not a degenerate interval


def test_the_peer_s_final_is_its_own_row_s_point_and_each_row_is_bootstrapped_once(tmp_path, monkeypatch):
    """The level pgjax is timed to (the peer's final IQM) is the point of the peer's own row, and
    each (task, side) row draws its bootstrap once per statistic (final, last 10 %): 4 for 2 sides."""
    from pgjax.runner import stats
    calls = []
    real = stats.interval_estimates
    monkeypatch.setattr(stats, "interval_estimates", lambda *a, **k: calls.append(1) or real(*a, **k))
    runs = [_run("Acrobot-v1", "pgjax_ppo", s, [-500, -80 - 7 * s]) for s in range(5)]
    runs += [_run("Acrobot-v1", "rejax_ppo", s, [-500, -200 + s * s]) for s in range(5)]
    row = _summary(tmp_path, runs)["tasks"]["Acrobot-v1"]
    assert row["peer_final_iqm"] == row["sides"]["rejax_ppo"]["final_iqm"][0]
    assert len(calls) == 4


def test_the_every_task_goals_are_met_only_once_every_task_has_its_seeds(tmp_path):
    """All 13 tasks at 5 seeds a side, pgjax apart above the peer and at its final by the first
    eval: both every-task goals met. One seed set aside: not yet decided, and the page says which."""
    runs = [_run(t, side, s, [0, (200 if side == "pgjax_ppo" else 100) + s], wall_per_eval=100.0 if side ==
                 "pgjax_ppo" else 1000.0) for ts in suites.SUITES.values() for t in ts
            for side in ("pgjax_ppo", suites.PEER[suites.suite_of(t)]) for s in range(5)]
    g = _summary(tmp_path, runs)["goals"]
    assert g["incomplete"] == {} and g["return_ge_peer"]["met"] is True
    assert g["wall_to_peer_final_le_half"]["met"] is True
    (tmp_path / "HopperHop-brax_ppo-seed4.json").unlink()
    g = _summary(tmp_path, [])["goals"]
    assert g["incomplete"] == {"HopperHop": "4 of 5 seeds on a side"}
    assert g["return_ge_peer"]["met"] is None and g["wall_to_peer_final_le_half"]["met"] is None
    results = load_benchmark("results")
    (tmp_path / "root").mkdir()
    (tmp_path / "root" / "suites").symlink_to(tmp_path)
    page = "\n".join(results.suites(str(tmp_path / "root"))[1])
    assert "HopperHop (4 of 5 seeds on a side)" in page and "| not yet (tasks incomplete) |" in page


def test_a_lower_return_fails_the_goal(tmp_path):
    runs = [_run("CartPole-v1", "pgjax_ppo", s, [10, 100 + s]) for s in range(5)]
    runs += [_run("CartPole-v1", "rejax_ppo", s, [10, 500 - s]) for s in range(5)]
    out = _summary(tmp_path, runs)
    assert out["tasks"]["CartPole-v1"]["return_vs_peer"] == "lower"
    assert out["goals"]["return_ge_peer"]["met"] is False
    assert out["goals"]["wall_to_peer_final_le_half"]["per_task"] == {"CartPole-v1": None}
    assert out["goals"]["cartpole_500_under_60s"]["met"] is False


def test_a_rerun_skips_finished_runs(tmp_path, monkeypatch):
    done = [_run("CartPole-v1", side, 0, [10, 500]) for side in ("pgjax_ppo", "rejax_ppo")]
    for r in done:
        (tmp_path / f"CartPole-v1-{r['side']}-seed0.json").write_text(json.dumps(r))
    calls = []
    monkeypatch.setattr(suites, "missing_row", lambda task: "")
    monkeypatch.setattr(suites, "pgjax_config", lambda task, fast: (None, 1000))
    monkeypatch.setattr(suites, "run_pgjax", lambda a, t, s: calls.append(("pgjax", s)) or _run(t, "pgjax_ppo",
                                                                                               s, [1]))
    monkeypatch.setattr(suites, "run_rejax", lambda a, t, s, b: calls.append(("rejax", s)) or _run(t, "rejax_ppo",
                                                                                                  s, [1]))
    monkeypatch.setattr(suites.common, "hardware_record", lambda measure_speed: {})
    monkeypatch.setattr(suites.common, "hardware_line", lambda hw: "fixture hardware")
    assert suites.main(["--tasks", "CartPole-v1", "--seeds", "2", "--out", str(tmp_path)]) == 0
    assert calls == [("pgjax", 1), ("rejax", 1)]


@pytest.mark.long   # both peer venvs, cold compiles: about 5-6 minutes on 2 cores; the cheap siblings above
def test_fast_run_end_to_end(tmp_path):   # keep the summary's promises (ties, levels, resumption)
    for py in (suites.BRAX_PY, suites.REJAX_PY):
        if not os.path.exists(py):
            pytest.skip(f"no {py}: `bash benchmarks/setup_brax_venv.sh` and `bash benchmarks/setup_rejax_venv.sh`")
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "suites.py"), "--fast", "--seeds", "1",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["fast"] is True
    for task, row in summary["tasks"].items():
        assert set(row["sides"]) == {"pgjax_ppo", row["peer"]}, task
