"""Analytic (pathwise) policy gradients vs likelihood-ratio estimators on Brax inverted_pendulum.

At fixed initial parameters θ0 of a Gaussian MLP policy (a = μθ(s) + σθ ε, actions clipped to
[−1, 1]) it draws R independent batches (fresh resets) of B envs × T steps and records each
method's gradient estimate of its per-step loss:

* APG (``pgjax.agents.apg``): ``jax.grad`` through the differentiable simulator with the policy noise
  reparameterised, of a smooth reward r̃ = 1 − (θ_pole/0.2)² (the env's own reward is 1 while
  alive, so its pathwise gradient is exactly 0); also per horizon h ≤ T (the gradient of the
  first h steps: exploding or NaN gradients show up here; MJX is made differentiable with
  ``pgjax.agents.apg.make_env``, one Newton solver iteration);
* likelihood ratio: reward-to-go (Eq. 11.5.1) and GAE(γ, λ) with the (untrained) critic, through
  ``pgjax.agents.objectives`` on a ``pgjax.agents.rollout`` batch, with the env reward and with r̃.

For each: ‖E ĝ‖, tr Cov ĝ / ‖E ĝ‖² (per-parameter variance summed, normalised by the squared norm
of the mean, with ‖E ĝ‖² estimated without its 1/R noise bias) and the cosine of E ĝ with the
reward-to-go mean on r̃ (likelihood ratio is unbiased for the objective including terminations;
APG does not see how θ moves the termination time). Then short learning curves with
``pgjax.agents.train.make_train``: APG (``update=apg_update``, r̃, ``--truncation``), reward-to-go (episodic)
and GAE, all one gradient step per iteration, evaluated on the env's own return.

    python experiments/apg_vs_likelihood_ratio.py [--fast] [--backend mjx|spring] [--out experiments/out]

Compilation dominates on CPU (a gradient through MJX compiles for about a minute); a persistent
compilation cache (``--cache``, default ``.jax_cache``) makes reruns fast.
"""
from __future__ import annotations

import argparse
import functools
import os
import time

import common
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from pgjax.agents.apg import apg_rewards, apg_update, make_env
from pgjax.core.networks import value_init
from pgjax.agents.objectives import OBJECTIVES
from pgjax.core.policies import gaussian_mlp_policy
from pgjax.agents.rollout import clip_to_box, reset, rollout
from pgjax.agents.train import HParams, TrainConfig, make_train

POLE_LIMIT = 0.2  # |angle| at which inverted_pendulum terminates


def smooth_reward(obs, action, next_obs, env_reward):
    """r̃ = 1 − (θ/0.2)² of the next pole angle θ (obs[1]): 1 upright, 0 at the termination limit."""
    return 1.0 - jnp.square(next_obs[1] / POLE_LIMIT)


def _flat_rows(tree):
    """A pytree whose leaves have a leading axis [H] -> [H, P]."""
    return jax.vmap(lambda t: ravel_pytree(t)[0])(tree)


def gradient_samples(env, policy, params, hp, keys, num_envs, num_steps, horizons):
    """ĝ on ``len(keys)`` independent batches: {"apg/h=..": [R, P], "<estimator>/<reward>": [R, P]}."""
    def apg_one(key):
        def losses(pp):
            dr, _ = apg_rewards(env, policy, pp, key, num_envs, num_steps, hp.gamma,
                                action_to_env=clip_to_box, reward_fn=smooth_reward)
            return jnp.stack([-jnp.mean(dr[:h]) for h in horizons])
        return -_flat_rows(jax.jacrev(losses)(params["policy"]))  # ascent directions [H, P]

    def lr_one(key):
        k_reset, k_roll = jax.random.split(key)
        _, traj = rollout(env, policy, params["policy"], reset(env, k_reset, num_envs), k_roll,
                          num_steps, clip_to_box)
        smooth = jax.vmap(jax.vmap(smooth_reward))(traj.obs, traj.action, traj.next_obs, traj.reward)
        out = {}
        for name in ("reward_to_go", "gae"):
            obj = OBJECTIVES[name]
            for rname, tr in (("env reward", traj), ("smooth r̃", traj._replace(reward=smooth))):
                extras = obj.prepare(policy, params, tr, hp)
                g = jax.grad(lambda p: obj.loss(policy, p, tr, extras, hp)[0])(params)["policy"]
                out[f"{name} / {rname}"] = -ravel_pytree(g)[0]
        return out

    t0 = time.time()
    apg = np.asarray(jax.jit(lambda ks: jax.lax.map(apg_one, ks))(keys))
    print(f"  APG gradients ({len(keys)} batches, horizons {tuple(horizons)}): "
          f"{time.time() - t0:.1f}s (incl. compile)", flush=True)
    t0 = time.time()
    lr = jax.tree.map(np.asarray, jax.jit(lambda ks: jax.lax.map(lr_one, ks))(keys))
    print(f"  likelihood-ratio gradients: {time.time() - t0:.1f}s (incl. compile)", flush=True)
    out = {f"APG / smooth r̃, h={h}": apg[:, i] for i, h in enumerate(horizons)}
    out.update(lr)
    return out


def _norm_var(g):
    """tr Cov / ‖E ĝ‖² of samples ``[R, P]``, with ‖E ĝ‖² estimated as ‖mean‖² − tr Cov / R
    (unbiased); inf when the mean is not resolved above the noise."""
    r = len(g)
    if r < 2:
        return np.nan
    mean, tr_cov = g.mean(0), float(g.var(0, ddof=1).sum())
    signal = float(mean @ mean) - tr_cov / r
    return tr_cov / signal if signal > 0 else np.inf


def gradient_stats(samples, reference, groups):
    """Per method: ‖mean‖, tr Cov / ‖E ĝ‖² overall and per parameter group (``groups``: name ->
    boolean mask [P]), cosine with the reference mean, number of non-finite batches."""
    ref = samples[reference].mean(0)
    rows = {}
    for name, g in samples.items():
        finite = np.all(np.isfinite(g), axis=1)
        gf = g[finite].astype(np.float64)
        mean = gf.mean(0) if len(gf) else np.full(g.shape[1], np.nan)
        rows[name] = dict(
            nonfinite=int((~finite).sum()), batches=len(g), mean_norm=float(np.linalg.norm(mean)),
            max_norm=float(np.max(np.linalg.norm(gf, axis=1))) if len(gf) else np.nan,
            tr_cov=float(gf.var(0, ddof=1).sum()) if len(gf) > 1 else np.nan,
            norm_var=_norm_var(gf), **{f"norm_var[{k}]": _norm_var(gf[:, m]) for k, m in groups.items()},
            cos_ref=float(mean @ ref / (np.linalg.norm(mean) * np.linalg.norm(ref) + 1e-30)))
    return rows


def learning_curves(env, policy, hp, args, key):
    """{method: (eval_return [chunks], train_return [iterations], nonfinite [iterations])}."""
    common = dict(env=env, policy=policy, num_envs=args.num_envs, num_steps=args.num_steps,
                  num_iterations=args.iterations, eval_every=args.eval_every, eval_envs=8,
                  eval_steps=args.episode_length, action_to_env=clip_to_box, hparams=hp)
    apg = functools.partial(apg_update, reward_fn=smooth_reward,
                            truncation_length=args.truncation or None)
    configs = {
        "APG (r̃)": TrainConfig(objective=OBJECTIVES["reward_to_go"], episodic=True, update=apg,
                               **common),
        "reward_to_go": TrainConfig(objective=OBJECTIVES["reward_to_go"], episodic=True, **common),
        "gae": TrainConfig(objective=OBJECTIVES["gae"], episodic=False, **common),
    }
    out = {}
    for name, cfg in configs.items():
        t0 = time.time()
        _, m = jax.jit(make_train(cfg))(key)
        ev = np.asarray(m["eval_return"]).mean(-1)
        out[name] = dict(eval=ev, train=np.asarray(m["iter"]["train_return"]),
                         nonfinite=np.asarray(m["iter"].get("nonfinite_grad",
                                                            np.zeros(args.iterations))))
        print(f"  {name}: {time.time() - t0:.1f}s (incl. compile); eval return by chunk "
              f"{np.round(ev, 1).tolist()}", flush=True)
    return out


def _plot(stats, horizons, curves, args, path):
    plt = common.pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.5))
    names = [n for n in stats if not n.startswith("APG") or n.endswith(f"h={horizons[-1]}")]
    y = np.arange(len(names))
    for j, (col, label) in enumerate((("norm_var", "all parameters"), ("norm_var[μ-net]", "μ-network"),
                                      ("norm_var[log σ]", "log σ"))):
        vals = np.array([stats[n][col] for n in names], float)
        vals = np.where(np.isfinite(vals), vals, np.nan)  # unresolved means are left out
        axes[0].barh(y + (j - 1) * 0.27, vals, height=0.27, label=label)
    axes[0].set_yticks(y, names, fontsize=8)
    axes[0].set_xscale("log")
    axes[0].legend(fontsize=8)
    axes[0].set_title(f"tr Cov ĝ / ‖E ĝ‖²  (B={args.num_envs}, T={args.num_steps})")
    hs = list(horizons)
    apg = [stats[f"APG / smooth r̃, h={h}"] for h in hs]
    axes[1].loglog(hs, [s["mean_norm"] for s in apg], "o-", label="‖E ĝ‖")
    axes[1].loglog(hs, [s["max_norm"] for s in apg], "s--", label="max ‖ĝ‖ over batches")
    axes[1].loglog(hs, [s["norm_var"] for s in apg], "^-", label="tr Cov / ‖E ĝ‖²")
    axes[1].set_xlabel("APG horizon h (steps differentiated through)")
    axes[1].set_title("APG gradient vs horizon")
    axes[1].legend(fontsize=8)
    for name, c in curves.items():
        x = np.arange(1, len(c["eval"]) + 1) * args.eval_every
        axes[2].plot(x, c["eval"], "o-", label=name)
    axes[2].set_xlabel("iteration")
    axes[2].set_ylabel(f"eval return (max {args.episode_length})")
    axes[2].set_title("learning curves (deterministic eval, env reward)")
    axes[2].legend(fontsize=8)
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"APG vs likelihood ratio, Brax inverted_pendulum ({args.backend})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fast", action="store_true", help="tiny sizes (compilation dominates)")
    ap.add_argument("--backend", default="mjx", choices=["mjx", "spring"])
    ap.add_argument("--out", default=os.path.join("experiments", "out"))
    ap.add_argument("--cache", default=".jax_cache", help="persistent compilation cache ('' = none)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--num-envs", type=int, default=None)
    ap.add_argument("--num-steps", type=int, default=None, help="T (= episode length)")
    ap.add_argument("--batches", type=int, default=None, help="R repeated batches at θ0")
    ap.add_argument("--iterations", type=int, default=None)
    ap.add_argument("--truncation", type=int, default=0, help="APG truncation length (0: none)")
    ap.add_argument("--lr", type=float, default=3e-3)
    args = ap.parse_args(argv)
    f = args.fast
    args.num_envs = args.num_envs or (8 if f else 32)
    args.num_steps = args.num_steps or (20 if f else 100)
    args.episode_length = args.num_steps
    args.batches = args.batches or (4 if f else 16)
    args.iterations = args.iterations or (4 if f else 60)
    args.eval_every = 2 if f else 10
    if args.iterations % args.eval_every:
        ap.error(f"--iterations must be a multiple of {args.eval_every}")
    T = args.num_steps
    horizons = sorted({max(1, T // 4), T} if f else {h for h in (10, 25, 50) if h < T} | {T})
    common.use_compilation_cache(args.cache)
    os.makedirs(args.out, exist_ok=True)
    t_start = time.time()
    print(common.hardware_line(common.hardware_record(measure_speed=not f)), flush=True)
    print(f"inverted_pendulum ({args.backend}), B={args.num_envs}, T={args.num_steps}, "
          f"R={args.batches}", flush=True)

    env = make_env("inverted_pendulum", args.episode_length, backend=args.backend)
    obs_size = jax.eval_shape(lambda k: env.reset(k).obs, jax.random.PRNGKey(0)).shape[0]
    policy = gaussian_mlp_policy(obs_size, 1, (32, 32), init_log_std=-0.5)
    hp = HParams(lr=args.lr, gamma=0.99, lam=0.95, max_grad_norm=1.0)
    key = jax.random.PRNGKey(args.seed)
    k_pol, k_val, k_grad, k_train = jax.random.split(key, 4)
    params = {"policy": policy.init(k_pol), "value": value_init(k_val, obs_size, (64, 64))}

    print("gradient estimates at θ0:", flush=True)
    samples = gradient_samples(env, policy, params, hp, jax.random.split(k_grad, args.batches),
                               args.num_envs, args.num_steps, horizons)
    ref = "reward_to_go / smooth r̃"
    is_std = ravel_pytree({"mean": jax.tree.map(jnp.zeros_like, params["policy"]["mean"]),
                           "log_std": jnp.ones_like(params["policy"]["log_std"])})[0] > 0
    stats = gradient_stats(samples, ref, {"μ-net": np.asarray(~is_std), "log σ": np.asarray(is_std)})
    common.print_table(f"Gradient estimates at θ0 over {args.batches} batches of {args.num_envs}×"
                       f"{args.num_steps} (v = tr Cov/‖E ĝ‖², overall and for the mean-network and log σ "
                       f"parameters; cos: with the mean of '{ref}'; APG with the env reward is exactly 0)",
                       ["method", "non-finite", "‖E ĝ‖", "max ‖ĝ‖", "tr Cov", "v", "v μ-net", "v log σ",
                        "cos"],
                       [[n, f"{s['nonfinite']}/{s['batches']}", f"{s['mean_norm']:.3g}", f"{s['max_norm']:.3g}",
                         f"{s['tr_cov']:.3g}", f"{s['norm_var']:.3g}", f"{s['norm_var[μ-net]']:.3g}",
                         f"{s['norm_var[log σ]']:.3g}", f"{s['cos_ref']:+.2f}"] for n, s in stats.items()])

    print("\nlearning curves:", flush=True)
    curves = learning_curves(env, policy, hp, args, k_train)
    common.print_table(f"Learning curves: eval return (deterministic policy, env reward, max "
                       f"{args.episode_length}) every {args.eval_every} iterations; lr {args.lr}, "
                       f"APG truncation {args.truncation or 'none'}",
                       ["method", *[f"it {(i + 1) * args.eval_every}"
                                    for i in range(args.iterations // args.eval_every)], "skipped updates"],
                       [[n, *[f"{v:.1f}" for v in c["eval"]], int(c["nonfinite"].sum())]
                        for n, c in curves.items()])

    path = os.path.join(args.out, "apg_vs_likelihood_ratio.png")
    _plot(stats, horizons, curves, args, path)
    print(f"\nsaved {path}; total {time.time() - t_start:.1f}s")
    return {"stats": stats, "curves": {k: {kk: vv.tolist() for kk, vv in v.items()}
                                       for k, v in curves.items()}, "horizons": horizons}


if __name__ == "__main__":
    main()
