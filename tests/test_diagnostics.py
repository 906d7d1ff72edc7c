"""``pgjax.studies.diagnostics`` and ``HParams.discount_weighting`` against independent references: the
exact finite-horizon ∇J of the tabular MDP (``pgjax.lecture.exact``, itself checked by enumeration in
test_estimators.py), ``pgjax.core.estimators``' single-sequence γᵗ-weighted reward-to-go, numpy."""
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax.studies import diagnostics
from pgjax.registry import presets
from pgjax.core import estimators as est
from pgjax.cli import main
from pgjax.agents.objectives import log_probs
from pgjax.agents.rollout import reset, rollout


def test_summary_statistics_match_numpy_and_the_bonferroni_bound():
    rng = np.random.default_rng(0)
    exact = np.array([1.0, -2.0, 0.5])
    g = exact + rng.normal(size=(400, 3)) * np.array([1.0, 2.0, 0.5])
    s = diagnostics.summarise(g, exact)
    z = (g.mean(0) - exact) / (g.std(0, ddof=1) / 20.0)
    assert s["bias_max_z"] == pytest.approx(np.max(np.abs(z)))
    assert s["var_trace"] == pytest.approx(np.trace(np.cov(g.T)))
    cos = g @ exact / (np.linalg.norm(g, axis=1) * np.linalg.norm(exact))
    assert s["cosine"] == pytest.approx(cos.mean())
    from scipy.stats import norm, t
    assert diagnostics.z_bound(3, 400, 0.01) == pytest.approx(t.ppf(1 - 0.01 / 6, 399))
    assert diagnostics.z_bound(3, 10, 0.01) > norm.ppf(1 - 0.01 / 6) + 1.0   # t(9) has heavy tails
    assert s["unbiased"] == (np.max(np.abs(z)) < diagnostics.z_bound(3, 400))
    assert not diagnostics.summarise(g + 0.3, exact)["unbiased"]          # a shift of 0.3 ≫ 2/20
    assert s["components"] == 3 and s["batches"] == 400


@pytest.mark.parametrize("batches", [10, 20, 200])
def test_unbiased_samples_are_flagged_at_the_stated_rate_even_at_small_m(batches):
    """Calibration: with no bias, a row is flagged at rate α = 0.01 (exact under Normal samples: the
    statistic is Student's t(M − 1)). 3,000 rows; the two-sided binomial(3000, 0.01) interval at
    level 1e-4 is [11, 53]. The Normal quantile flagged ≈ 0.099 at M = 10 and 0.04 at M = 20:
    ≈ 300 and 120 rows here, far outside it."""
    from scipy.stats import binom
    rng = np.random.default_rng(batches)
    exact = np.array([1.0, -2.0, 0.5])
    trials = 3000
    flagged = sum(not diagnostics.summarise(exact + rng.normal(size=(batches, 3)), exact)["unbiased"]
                  for _ in range(trials))
    lo, hi = binom.ppf(0.5e-4, trials, 0.01), binom.ppf(1 - 0.5e-4, trials, 0.01)
    assert lo <= flagged <= hi, (batches, flagged, lo, hi)


def test_family_flags_correct_over_every_row_tested_together():
    """A row just past its own bound is flagged alone but not among 20 rows; a large bias is
    flagged either way (Bonferroni over P × rows)."""
    row = lambda z: dict(components=3, batches=100, bias_max_z=z)
    own, family = diagnostics.z_bound(3, 100), diagnostics.z_bound(60, 100)
    assert own < family
    mid = (own + family) / 2
    assert diagnostics.family_flags([row(mid)]) == [row(mid)]
    assert diagnostics.family_flags([row(mid)] + [row(0.0)] * 19) == []
    assert diagnostics.family_flags([row(family + 1)] + [row(0.0)] * 19) == [row(family + 1)]


def test_samples_for_cosine_interpolates_log_linearly():
    assert diagnostics.samples_for_cosine([1, 4, 16], [0.2, 0.5, 0.8], 0.65) == pytest.approx(8.0)
    assert diagnostics.samples_for_cosine([1, 4], [0.95, 0.99], 0.9) == 1.0
    assert np.isnan(diagnostics.samples_for_cosine([1, 4], [0.1, 0.2], 0.9))


def test_gamma_t_weighting_in_training_equals_the_estimator_across_episode_ends():
    """With discount_weighting = 1 the objective's gradient is −(1/(T·B)) Σ_b of the single-sequence
    γᵗ-weighted reward-to-go estimator, with t restarting at each episode end inside a sequence;
    at 0 it is the unweighted one, and the two differ."""
    gamma, T, B = 0.7, 12, 3
    grads = {}
    for w in (0.0, 1.0):
        cfg = presets.make_config("tabular", "reward_to_go", gamma=gamma, discount_weighting=w, num_envs=B,
                                  episode_length=5, num_iterations=1, eval_every=1)
        cfg = dataclasses.replace(cfg, num_steps=T)                    # 12 steps: episodes end inside
        theta0 = cfg.policy.init(jax.random.PRNGKey(0))
        params = {"policy": jax.random.normal(jax.random.PRNGKey(1), theta0.shape)}
        state = reset(cfg.env, jax.random.PRNGKey(2), B)
        _, traj = rollout(cfg.env, cfg.policy, params["policy"], state, jax.random.PRNGKey(3), T)
        assert float(traj.done.sum()) >= B * 2                      # two episode ends per sequence
        obj = cfg.objective
        extras = obj.prepare(cfg.policy, params, traj, cfg.hparams)
        grads[w] = jax.grad(lambda p: obj.loss(cfg.policy, p, traj, extras, cfg.hparams)[0])(params)["policy"]

        def reference(th):
            lp = log_probs(cfg.policy, {"policy": th}, traj)
            per = [est.reward_to_go_loss(lp[:, b], traj.reward[:, b], traj.done[:, b], gamma,
                                         step_weights=est.discount_weights(traj.time[:, b].astype(jnp.float32),
                                                                           gamma) if w else None)
                   for b in range(B)]
            return sum(per) / (T * B)
        np.testing.assert_allclose(grads[w], jax.grad(reference)(params["policy"]), rtol=2e-5, atol=1e-7)
    assert not np.allclose(grads[0.0], grads[1.0], rtol=1e-2)


def test_discount_weighting_is_checked_and_refused_where_unused():
    with pytest.raises(presets.ConfigError, match="discount_weighting must be in"):
        presets.make_config("tabular", "gae", discount_weighting=2.0)
    with pytest.raises(presets.ConfigError, match="discount_weighting is not used by reinforce"):
        presets.make_config("tabular", "reinforce", discount_weighting=1.0)


@pytest.mark.long   # 3 × 2 programs at M = 600; `pgjax reproduce --only gamma_t_bias` checks the same bias in make test
def test_diagnose_finds_the_bias_of_discounted_reward_to_go_and_none_in_reinforce_or_the_weighted_form():
    """γ = 0.5, 600 estimates per N (the Bonferroni bound at α = 0.01 over 12 components: 3.34):
    REINFORCE and γᵗ-weighted reward-to-go pass at N = 1 and 8, the common discounted reward-to-go
    fails (its bias is O(1) of ∇J here, so its z grows like √M); N·tr Cov is flat (variance ∝ 1/N,
    within 25%: the tr Cov estimate's own spread at M = 600 is a few %)."""
    rows = diagnostics.diagnose("tabular", ["reinforce", "reward_to_go"], ns=(1, 8), num_batches=600, gamma=0.5)
    by = {(diagnostics.label(r), r["N"]): r for r in rows}
    assert set(by) == {(m, n) for m in ("reinforce", "reward_to_go", "reward_to_go (γᵗ)") for n in (1, 8)}
    for n in (1, 8):
        assert by["reinforce", n]["unbiased"] and by["reward_to_go (γᵗ)", n]["unbiased"], by
        assert not by["reward_to_go", n]["unbiased"] and by["reward_to_go", n]["bias_rel"] > 0.3
    for m in ("reinforce", "reward_to_go", "reward_to_go (γᵗ)"):
        assert by[m, 8]["n_var_trace"] == pytest.approx(by[m, 1]["n_var_trace"], rel=0.25), m
        assert by[m, 8]["cosine"] > by[m, 1]["cosine"]
    assert by["reward_to_go (γᵗ)", 1]["var_trace"] < by["reinforce", 1]["var_trace"]


@pytest.mark.parametrize("argv, msg", [
    (["--env", "hopper"], "--env hopper has no exact gradient"),
    (["--methods", "reinforce,nope"], "unknown method 'nope'"),
    (["--ns", "8,2"], "--ns must be ascending"),
    (["--ns", "x"], "--ns must be comma-separated integers"),
    (["--batches", "3"], "--batches must be >= 10"),
    (["--gamma", "1.5"], "--gamma must be in [0, 1]"),
    (["--methods", "time_baseline", "--ns", "1,4"], "needs N >= 2"),
])
def test_bad_diagnose_input_is_one_line_and_exit_2(tmp_path, capsys, argv, msg):
    assert main(["diagnose", "--out", str(tmp_path / "d")] + argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0], err
    assert not (tmp_path / "d").exists()


def test_pgjax_diagnose_writes_rows_json_and_figure(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["diagnose", "--methods", "gae", "--ns", "4", "--batches", "20", "--out", str(out),
                 "--cache", ""]) == 0
    rec = json.loads((out / "diagnostics.json").read_text())
    assert [(r["method"], r["weighting"], r["N"]) for r in rec["rows"]] == [("gae", "common", 4)]
    assert all(np.isfinite(r["var_trace"]) and -1 <= r["cosine"] <= 1 for r in rec["rows"])
    assert (out / "diagnostics.png").stat().st_size > 10_000
    assert len((out / "diagnostics.csv").read_text().splitlines()) == 2
    assert "bias rejected at α = 0.01 over all" in capsys.readouterr().out


def test_each_row_names_what_rescales_its_update():
    cfg = lambda m, **kw: diagnostics._config("tabular", m, 4, 10, 1.0, 0.0, kw)
    assert diagnostics.rescaled_by(cfg("reward_to_go")) == "none"
    assert diagnostics.rescaled_by(cfg("baseline")) == "none"          # a baseline at any weights is unbiased
    gae = diagnostics.rescaled_by(cfg("gae"))
    assert "advantage normalisation" in gae and "truncation at T" in gae
    assert "advantage normalisation" not in diagnostics.rescaled_by(cfg("actor_critic"))
    assert diagnostics.rescaled_by(cfg("q_actor_critic")) == "Q_φ at initial weights"
    assert diagnostics.rescaled_by(cfg("reinforce", reward_scale=0.5)) == "reward_scale 0.5"
