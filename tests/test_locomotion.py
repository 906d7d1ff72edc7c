"""Locomotion pieces: vmapped hyperparameter sweeps (``pgjax.runner.sweep``, used to tune the presets)
equal separate runs and score a diverged run as NaN; the tanh-squashed Gaussian (``squash="tanh"``)
keeps actions in the box and its density integrates and matches the CDF of tanh(u) (scipy
quadrature, an independent reference); the hopper preset, shrunk, trains, moves its parameters and
its observation statistics and stays finite. Learning results live in benchmarks/locomotion.py."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax import envs
from pgjax.registry import presets
from pgjax.runner import sweep
from pgjax.core.policies import gaussian, tanh_to_box
from pgjax.agents.train import HParams, make_stages, seed_keys

TINY = dict(num_envs=8, num_iterations=4, eval_every=2, eval_envs=2)


def test_grid_is_the_cartesian_product_and_the_run_axis_is_point_major():
    pts = sweep.expand({"lr": [0.1, 0.2], "gamma": [0.9, 0.95, 1.0]})
    assert len(pts) == 6 and pts[0] == {"lr": 0.1, "gamma": 0.9} and pts[1] == {"lr": 0.1, "gamma": 0.95}
    keys, hp = sweep.run_axis(HParams(), pts, num_seeds=2, seed=5)
    assert keys.shape == (12, 2) and hp.lr.shape == (12,)
    np.testing.assert_allclose(hp.gamma[:4], [0.9, 0.9, 0.95, 0.95])
    np.testing.assert_array_equal(keys[3], seed_keys(5, 2)[1])      # run 3 = point 1, seed 1
    np.testing.assert_allclose(hp.clip_eps, HParams().clip_eps)      # unswept leaves: the base
    with pytest.raises(ValueError, match="not an HParams field"):
        sweep.run_axis(HParams(), sweep.expand({"num_envs": [1, 2]}), num_seeds=1)
    with pytest.raises(ValueError, match="no values"):
        sweep.expand({"lr": []})


@pytest.mark.long   # test_sweep's each-run-equals-alone test keeps the promise in make test
def test_a_sweep_equals_each_run_alone_and_a_diverged_point_scores_nan():
    cfg = presets.make_config("two_action", "reinforce", **TINY)
    pts = [{"lr": 0.05}, {"lr": 0.5}, {"lr": 3e38}]
    keys, hp = sweep.run_axis(cfg.hparams, pts, num_seeds=2)
    res = sweep.run_sweep(cfg, keys, hp)
    assert res["eval_return"].shape == (3, 6) and list(res["env_steps"]) == [0, 16, 32]
    assert res["iter"]["loss"].shape == (4, 6)
    init, train_chunk, evaluate_runner = make_stages(cfg)
    for r in (0, 3):                                       # (lr 0.05, seed 0) and (lr 0.5, seed 1)
        h = jax.tree.map(lambda x: x[r], hp)
        runner = init(keys[r], h)
        for c in range(2):
            runner, _ = train_chunk(runner, h)
            np.testing.assert_allclose(res["eval_return"][c + 1, r], float(jnp.mean(evaluate_runner(runner))),
                                       rtol=1e-5)
    assert res["finite"].tolist() == [True, True, True, True, False, False]
    assert np.isnan(res["eval_return"][-1, 4:]).all() and np.isfinite(res["eval_return"][:, :4]).all()


def test_tanh_squashed_density_integrates_to_one_and_matches_the_cdf():
    scipy_integrate = pytest.importorskip("scipy.integrate")
    from scipy.stats import norm
    mu, ls = 0.7, np.log(0.8)
    dens = lambda a: float(jnp.exp(gaussian.tanh_gaussian_log_prob(jnp.array([mu]), jnp.array([ls]),
                                                                    jnp.array([a]))))
    total, _ = scipy_integrate.quad(dens, -1 + 1e-7, 1 - 1e-7, limit=200)
    assert abs(total - 1.0) < 1e-4
    for c in (-0.5, 0.3, 0.9):
        part, _ = scipy_integrate.quad(dens, -1 + 1e-7, c, limit=200)
        assert abs(part - norm.cdf((np.arctanh(c) - mu) / 0.8)) < 1e-4


def _one_layer_gaussian(mu, log_std):
    """A Gaussian policy whose mean is ``mu`` at obs [0] (one linear layer, zero weights)."""
    mu = jnp.asarray(mu, jnp.float32)
    return {"mean": [{"w": jnp.zeros((1, mu.size)), "b": mu}], "log_std": jnp.asarray(log_std, jnp.float32)}


def _squashed_entropy_quadrature(mu, sigma):
    """H[tanh(u)], u ~ N(mu, sigma²), as −∫ p log p over a in (−1, 1) with p(a) = N(atanh a)/(1 − a²)."""
    from scipy import integrate as scipy_integrate
    from scipy.stats import norm

    def integrand(a):
        logp = norm.logpdf(np.arctanh(a), mu, sigma) - np.log1p(-a * a)
        return -np.exp(logp) * logp
    return scipy_integrate.quad(integrand, -1 + 1e-12, 1 - 1e-12, limit=400, points=[np.tanh(mu)])[0]


def test_the_squashed_entropy_estimate_and_its_gradient_match_quadrature():
    """``gaussian.tanh_entropy`` at u ~ π: mean over 400k draws vs the entropy of tanh(u) by quadrature
    (per dimension, summed), and its mean gradient vs central differences of the quadrature, within
    5 standard errors; saturated means lower it (what the bonus penalises)."""
    mu, log_std = np.array([0.3, -1.5]), np.array([-0.4, 0.2])
    params = _one_layer_gaussian(mu, log_std)
    obs = jnp.zeros(1)
    u = mu + np.exp(log_std) * np.asarray(jax.random.normal(jax.random.PRNGKey(0), (400_000, 2)))
    u = jnp.asarray(u, jnp.float32)
    est = jax.vmap(lambda a: gaussian.tanh_entropy(params, obs, a))(u)
    ref = sum(_squashed_entropy_quadrature(m, np.exp(s)) for m, s in zip(mu, log_std))
    se = float(jnp.std(est)) / np.sqrt(u.shape[0])
    assert abs(float(jnp.mean(est)) - ref) < 5 * se, (float(jnp.mean(est)), ref, se)
    assert ref < float(gaussian.entropy(params, obs))             # the Jacobian term is negative
    grads = jax.vmap(jax.grad(lambda p, a: gaussian.tanh_entropy(p, obs, a)), in_axes=(None, 0))(params, u)
    h = 1e-4
    for i in range(2):
        for name, g in (("mean", grads["mean"][0]["b"][:, i]), ("log_std", grads["log_std"][:, i])):
            lo, hi = [np.array(mu), np.array(log_std)], [np.array(mu), np.array(log_std)]
            j = 0 if name == "mean" else 1
            lo[j][i] -= h
            hi[j][i] += h
            fd = (_squashed_entropy_quadrature(hi[0][i], np.exp(hi[1][i]))
                  - _squashed_entropy_quadrature(lo[0][i], np.exp(lo[1][i]))) / (2 * h)
            se = float(jnp.std(g)) / np.sqrt(u.shape[0])
            assert abs(float(jnp.mean(g)) - fd) < 5 * se + 1e-4, (name, i, float(jnp.mean(g)), fd, se)
    far = _one_layer_gaussian([4.0, 4.0], log_std)
    assert float(gaussian.tanh_entropy(far, obs, jnp.array([4.0, 4.0]))) < float(jnp.mean(est)) - 5.0


def test_a_tanh_squashed_policy_reports_the_squashed_entropy_through_the_normaliser_and_a_clipped_one_the_gaussian():
    from pgjax.core import normalize
    from pgjax.core.policies import entropy_estimate, gaussian_mlp_policy
    stats = normalize.update(normalize.init(jnp.zeros(3)), jnp.array([[0.0, 1.0, 2.0], [2.0, 3.0, 0.0]]))
    o, a = jnp.array([1.0, -2.0, 0.5]), jnp.array([2.5, -0.1])
    for squashed in (True, False):
        pol = gaussian_mlp_policy(3, 2, (8,), init_log_std=-0.5, bounded_mean=not squashed, tanh_squashed=squashed)
        p = pol.init(jax.random.PRNGKey(1))
        h = float(entropy_estimate(normalize.normalized_policy(pol, stats), p, o, a))
        on = normalize.normalize(stats, o)
        want = gaussian.tanh_entropy(p, on, a) if squashed else gaussian.entropy(p, on)
        assert h == pytest.approx(float(want), rel=1e-6)
        assert (h < float(gaussian.entropy(p, on))) == squashed


def _dots(fn, *args):
    """Matrix products in the jaxpr of ``fn(*args)``, nested jaxprs (vmap, pjit) included."""
    def count(jaxpr):
        n = 0
        for eq in jaxpr.eqns:
            n += eq.primitive.name == "dot_general"
            for v in eq.params.values():
                for sub in (v if isinstance(v, (list, tuple)) else [v]):
                    inner = getattr(sub, "jaxpr", sub)
                    if hasattr(inner, "eqns"):
                        n += count(inner)
        return n
    return count(jax.make_jaxpr(fn)(*args).jaxpr)


def test_the_training_loss_runs_the_policy_network_once_for_log_prob_and_entropy():
    """The fused ``log_prob_entropy`` equals the separate functions (values and gradients), and the
    loss's gradient has as many matrix products for a tanh-squashed or categorical policy (entropy
    from the network) as for a clipped Gaussian (entropy from log σ alone): one network pass."""
    from pgjax.agents import objectives
    from pgjax.core.policies import categorical, categorical_mlp_policy, gaussian_mlp_policy
    from pgjax.agents.rollout import Trajectory
    key = jax.random.PRNGKey(3)
    o, a = jax.random.normal(key, (5,)), jnp.array([0.7, -2.0])
    p = gaussian.init(key, 5, 2, (16, 16), -0.5)
    both = lambda q: sum(gaussian.log_prob_tanh_entropy(q, o, a))
    sep = lambda q: gaussian.log_prob(q, o, a) + gaussian.tanh_entropy(q, o, a)
    np.testing.assert_allclose(both(p), sep(p), rtol=1e-6)
    for g1, g2 in zip(jax.tree.leaves(jax.grad(both)(p)), jax.tree.leaves(jax.grad(sep)(p))):
        np.testing.assert_allclose(g1, g2, rtol=1e-5, atol=1e-7)
    pc = categorical.init(key, 5, 3, (16,))
    lp, h = categorical.log_prob_entropy(pc, o, 2)
    np.testing.assert_allclose([lp, h], [categorical.log_prob(pc, o, 2), categorical.entropy(pc, o)], rtol=1e-6)

    T, B = 4, 3
    def loss_grad_dots(pol, action):
        traj = Trajectory(obs=jnp.ones((T, B, 5)), action=action, reward=jnp.ones((T, B)),
                          log_prob=jnp.zeros((T, B)), terminated=jnp.zeros((T, B)), truncated=jnp.zeros((T, B)),
                          next_obs=jnp.ones((T, B, 5)), time=jnp.zeros((T, B), jnp.int32))
        params = {"policy": pol.init(key)}
        hp = HParams(ent_coef=0.01)
        f = lambda q: objectives._weighted(pol, q, traj, jnp.ones((T, B)), hp)[0]
        return _dots(jax.grad(f), params)
    cont = jnp.zeros((T, B, 2))
    clipped = loss_grad_dots(gaussian_mlp_policy(5, 2, (16, 16), bounded_mean=True), cont)
    assert clipped > 0
    assert loss_grad_dots(gaussian_mlp_policy(5, 2, (16, 16), tanh_squashed=True), cont) == clipped
    assert loss_grad_dots(categorical_mlp_policy(5, 3, (16, 16)), jnp.zeros((T, B), jnp.int32)) == clipped


@pytest.mark.long
def test_the_hopper_preset_shrunk_trains_and_stays_finite_with_tanh_squashed_actions():
    pytest.importorskip("brax")
    from pgjax.agents.train import make_train
    small = dict(num_envs=8, num_steps=16, num_iterations=3, eval_every=3, eval_envs=2, episode_length=50,
                 num_minibatches=4, num_epochs=2)
    cfg = presets.make_config("hopper", "ppo", **small)
    s = cfg.recipe["settings"]
    assert (s["backend"], s["normalize_obs"], s["squash"]) == ("spring", True, "tanh")
    assert cfg.action_to_env is tanh_to_box                    # u recorded, tanh(u) sent, tanh(μ) in eval
    assert cfg.policy.log_prob_entropy is not None             # the entropy bonus is the squashed policy's
    assert presets.resolve("hopper", "ppo")["squash"] == "tanh"   # the hopper preset squashes
    assert float(jnp.max(jnp.abs(presets.make_config("hopper", "ppo", squash="clip", **small).action_to_env(
        jnp.array([-3.0, 0.0, 2.0]))))) == 1.0
    params0 = cfg.policy.init(jax.random.PRNGKey(5))
    obs = cfg.env.reset(jax.random.PRNGKey(1)).obs
    np.testing.assert_allclose(cfg.action_to_env(cfg.policy.mode(params0, obs)),
                               np.tanh(cfg.policy.dist(params0, obs)[0]), rtol=1e-6)
    with pytest.raises(presets.ConfigError, match="squash must be one of clip, tanh"):
        presets.make_config("hopper", "ppo", squash="softsign")
    with pytest.raises(presets.ConfigError, match="squash is not used"):
        presets.make_config("tabular", "ppo", squash="tanh")
    assert "squash" not in presets.applicable("lqr", "ppo") and envs.SQUASHES == ("clip", "tanh")
    key = jax.random.PRNGKey(0)
    p0 = cfg.policy.init(jax.random.split(key, 4)[0])
    params, m = jax.jit(make_train(cfg))(key)
    moved = jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))), params["policy"], p0)
    assert max(jax.tree.leaves(moved)) > 1e-4
    assert float(m["obs_stats"].count) == 3 * 8 * 16
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves((params, m)))


def _run(side, seed, returns, wall_per_eval=10.0, steps_per_eval=1000):
    curve = [{"env_steps": i * steps_per_eval, "wall_s": 5.0 + i * wall_per_eval, "eval_return": r}
             for i, r in enumerate(returns)]
    return {"side": side, "env": "hopper", "seed": seed, "curve": curve, "train_steps_per_s": 100.0,
            "compile_s": 5.0}


@pytest.mark.long   # a benchmark's summary over trained runs, about 25 s cold
def test_the_locomotion_summary_scores_seeds_and_times_the_targets(tmp_path, monkeypatch):
    import json
    from experiment_scripts import load_benchmark
    loco = load_benchmark("locomotion")
    runs = [_run("brax_ppo", 0, [100, 300, 400]), _run("brax_ppo", 1, [100, 200, 600], wall_per_eval=20.0),
            _run("pgjax_ppo", 0, [400, 600, 1200]), _run("pgjax_ppo", 1, [600, 1000, 800]),
            _run("pgjax_ppo", 2, [500, None, None])]   # a diverged seed: NaN, never a score
    for r in runs:
        (tmp_path / f"hopper-{r['side']}-seed{r['seed']}.json").write_text(json.dumps(r))
    monkeypatch.setattr(loco, "FIGURES", str(tmp_path / "docs-figures"))   # a trial --out leaves docs/ alone
    out = loco.summarise(loco.parse_args(["--out", str(tmp_path), "--summary"]))["hopper"]
    b, p = out["brax_ppo"], out["pgjax_ppo"]
    assert b["final_mean"] == 500 and b["best_mean"] == 500 and b["finite_seeds"] == 2
    assert p["finite_seeds"] == 2 and p["final_mean"] == 1000 and p["best_mean"] == 1100  # finite seeds only
    # the mean curve over all three seeds is NaN once seed 2 diverged: Brax's final (500) is reached
    # at step 0 (mean 500), the goal level 1000 never
    assert p["steps_to_brax_final"] == 0 and p["steps_to_goal"] is None
    assert b["wall_s"] == 35.0 and p["wall_s"] == 25.0 and (tmp_path / "locomotion_hopper.png").exists()
    assert not (tmp_path / "docs-figures").exists()


def test_init_log_std_reaches_the_box_policy_and_old_recipes_default_to_zero():
    """The Brax rows' Gaussian policy starts at log σ = init_log_std; a config.json recorded before
    the setting existed rebuilds with the former σ = 1; non-finite values are refused."""
    import jax
    cfg = presets.make_config("hopper", "ppo", init_log_std=-1.0)
    p = cfg.policy.init(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.asarray(p["log_std"]), -1.0)
    old = dict(cfg.recipe, settings={k: v for k, v in cfg.recipe["settings"].items() if k != "init_log_std"})
    p_old = presets.config_from_recipe(old).policy.init(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.asarray(p_old["log_std"]), 0.0)
    with pytest.raises(presets.ConfigError, match="init_log_std must be finite"):
        presets.make_config("hopper", "ppo", init_log_std=float("inf"))


def test_critic_hidden_sizes_the_critics_alone_and_defaults_to_hidden_also_for_old_recipes():
    """``critic_hidden`` shapes V_φ (and Q_φ) and leaves the policy alone; unset, the critic takes
    ``hidden`` — also the recorded ``hidden`` of a config.json written before the setting existed;
    methods without a critic refuse it; bad sizes are refused."""
    import jax
    from pgjax.agents.train import make_stages
    shapes = lambda tree: [x.shape for x in jax.tree.leaves(tree)]
    small = dict(TINY, num_minibatches=4)
    cfg = presets.make_config("hopper", "ppo", hidden=[16], critic_hidden=[32, 8], **small)
    assert cfg.value_hidden == (32, 8) and cfg.recipe["settings"]["critic_hidden"] == [32, 8]
    init = make_stages(cfg)[0]
    params = jax.eval_shape(init, jax.random.PRNGKey(0), cfg.hparams).params
    assert (32,) in shapes(params["value"]) and (8,) in shapes(params["value"])
    assert (16,) in shapes(params["policy"]) and (32,) not in shapes(params["policy"])
    assert presets.make_config("hopper", "ppo", hidden=[16], **small).value_hidden == (16,)
    old = dict(cfg.recipe, settings={k: v for k, v in cfg.recipe["settings"].items() if k != "critic_hidden"})
    assert presets.config_from_recipe(old).value_hidden == (16,)
    q = presets.make_config("tabular", "q_actor_critic", critic_hidden=[12])
    assert (12,) in shapes(jax.eval_shape(make_stages(q)[0], jax.random.PRNGKey(0), q.hparams).params["q"])
    with pytest.raises(presets.ConfigError, match="critic_hidden is not used by reinforce"):
        presets.make_config("hopper", "reinforce", critic_hidden=[8])
    with pytest.raises(presets.ConfigError, match="critic_hidden must be a non-empty list"):
        presets.make_config("hopper", "ppo", critic_hidden=[0])


def test_critic_epochs_and_minibatches_shape_the_natural_methods_critic_fit_alone():
    """npg / trpo read ``critic_epochs`` × ``critic_minibatches`` (the critic's minibatch steps after
    the policy's one step, ``natural_updates.natural_update``), 1 × 1 by default — also for a recipe
    recorded before the settings existed, which rebuilds to the single combined step it ran; other
    methods refuse them; the minibatches must divide the envs."""
    from pgjax.agents import natural_updates
    for method in ("npg", "trpo"):
        cfg = presets.make_config("hopper", method, critic_epochs=3, critic_minibatches=4, **TINY)
        assert (cfg.num_epochs, cfg.num_minibatches) == (3, 4) and cfg.update is natural_updates.natural_update
        assert {"critic_epochs", "critic_minibatches"} <= set(presets.applicable("hopper", method))
        assert "num_epochs" not in presets.applicable("hopper", method)
    old = presets.make_config("tabular", "trpo")
    assert (old.num_epochs, old.num_minibatches) == (1, 1)
    recipe = dict(old.recipe, settings={k: v for k, v in old.recipe["settings"].items() if "critic_" not in k})
    assert (presets.config_from_recipe(recipe).num_epochs, presets.config_from_recipe(recipe).num_minibatches) == (1, 1)
    with pytest.raises(presets.ConfigError, match="critic_epochs is not used by ppo"):
        presets.make_config("hopper", "ppo", critic_epochs=2, **TINY)
    with pytest.raises(presets.ConfigError, match=r"critic_minibatches \(3\) must divide num_envs \(8\)"):
        presets.make_config("hopper", "trpo", critic_minibatches=3, **dict(TINY, num_envs=8))
    with pytest.raises(presets.ConfigError, match="critic_epochs must be"):
        presets.make_config("hopper", "trpo", critic_epochs=0, **TINY)


@pytest.mark.parametrize("argv", [["--env", "nosuch"], ["--set", "num_epochs"], ["--set", "num_epochs=0"],
                                  ["--reps", "0"]])
def test_profile_iteration_refuses_bad_input_in_one_line_before_compiling(argv, capsys, monkeypatch):
    import os
    from experiment_scripts import EXPERIMENTS, load_benchmark
    monkeypatch.syspath_prepend(os.path.join(os.path.dirname(EXPERIMENTS), "benchmarks"))  # its `import backends`
    prof = load_benchmark("profile_iteration")
    with pytest.raises(SystemExit) as e:
        prof.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "error: " in err[-1] and not any("Traceback" in line for line in err)


def test_an_env_s_own_method_tuning_adds_to_the_shared_row_instead_of_replacing_it():
    shared, gae_shared = presets.defaults("hopper", "trpo"), presets.defaults("hopper", "gae")
    cheetah, cheetah_gae = presets.defaults("halfcheetah", "trpo"), presets.defaults("halfcheetah", "gae")
    assert cheetah["max_kl"] == 0.1 and shared["max_kl"] == 0.02
    for k in ("num_steps", "num_iterations", "eval_every", "critic_epochs", "critic_minibatches", "lr"):
        assert cheetah[k] == shared[k], k                   # the rest of the shared trpo row stays
    assert cheetah_gae["num_minibatches"] == 16 and cheetah_gae["num_epochs"] == gae_shared["num_epochs"] == 1
    assert presets.defaults("halfcheetah", "ppo")["num_epochs"] == 4    # the env row, untouched for ppo
    ant = presets.defaults("ant", "trpo")
    assert ant["max_kl"] == 0.01 and ant["num_steps"] == shared["num_steps"] and ant["init_log_std"] == -1.0
    assert presets.defaults("walker2d", "trpo") == shared          # no own tuning: the shared row


def test_the_rejax_sides_eval_clips_its_continuous_action_to_the_box():
    """The rejax worker's deterministic action is clipped to the actor's action range as rejax's own
    ``act`` clips; unclipped, Brax's control cost (of the action as given) charged the rejax side
    for actions the physics never saw. A categorical policy (no range) keeps its mode."""
    from experiment_scripts import load_benchmark
    worker = load_benchmark("rejax_ppo_worker")

    class Dist:
        def __init__(self, mode):
            self._mode = np.asarray(mode)

        def mode(self):
            return self._mode

    gaussian = type("GaussianPolicy", (), {"action_range": (-1.0, 1.0)})()
    np.testing.assert_array_equal(worker.eval_action(gaussian, Dist([3.0, -5.0, 0.25])), [1.0, -1.0, 0.25])
    categorical = type("CategoricalPolicy", (), {})()
    assert int(worker.eval_action(categorical, Dist(4))) == 4
