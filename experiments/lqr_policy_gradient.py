"""Likelihood-ratio policy gradients on LQR against the exact finite-horizon gradient (§11.4–11.5).

The env is ``pgjax.envs.make("lqr")`` (the double integrator of ``pgjax.lecture.lqr``, with small process
noise W) and the policy the linear Gaussian u = Kx + σε (``pgjax.core.policies.linear_gaussian_policy``),
params θ = {K [1, 2], log σ [1]}. The objective is the expected (γ-discounted) sum of the T rewards
of one episode from x0 ~ N(0, Σ0):

    J(θ) = −Σ_{t<T} γᵗ [tr((Q + KᵀRK) Σ_t) + tr(R diag σ²)],
    Σ_0 = Σ0,  Σ_{t+1} = (A + BK) Σ_t (A + BK)ᵀ + B diag σ² Bᵀ + W,

(the policy noise acts as extra process noise B diag σ² Bᵀ and adds a constant tr(R diag σ²)
per step): ``pgjax.lecture.lqr.gaussian_policy_return``, and ``pgjax.lecture.lqr.gaussian_policy_gradient``
(``jax.grad`` of it, float64) is the exact ∇J. The reference is checked
against ``pgjax.lecture.lqr.finite_horizon_policy_cost`` / ``finite_horizon_policy_gradient`` (a backward
Riccati-type recursion with the noise folded into W), central finite differences, a large Monte
Carlo of env returns and a large-sample pathwise (reparameterised) gradient.

Estimators (``pgjax.core.estimators`` surrogate losses, ĝ = −∇θ loss): REINFORCE with the total return
(Eq. 11.4.3), reward-to-go (Eq. 11.5.1), reward-to-go minus a time-dependent leave-one-out batch
baseline (Eq. 11.5.4, ``batch_mean_baseline``); for γ < 1 each term is weighted by γᵗ (unbiased for
J_γ, Nota & Thomas 2020) and the common unweighted variant is shown to stay biased. For each batch
size N: relative bias ‖E ĝ − ∇J‖/‖∇J‖ over R independent batches (episodic: fresh ``reset`` keys
per batch), the max per-parameter z-score of that bias, tr Cov ĝ, N·tr Cov (flat ⇔ variance ∝ 1/N)
and the mean squared error E‖ĝ − ∇J‖².

    python experiments/lqr_policy_gradient.py [--fast] [--out experiments/out] [--gamma 0.9]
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

from pgjax import envs
from pgjax.lecture import lqr
from pgjax.core import estimators as est
from pgjax.core.policies import linear_gaussian_policy
from pgjax.agents.rollout import reset, rollout

SIGMA = 0.5               # policy noise σ
NOISE = 0.01              # process noise W = NOISE · I
PARAM_NAMES = ("K[0,0]", "K[0,1]", "log_std")


# --------------------------------------------------------------------------------------------
# The exact objective and its gradient: pgjax.lecture.lqr.gaussian_policy_return / _gradient (float64)
# --------------------------------------------------------------------------------------------

def system():
    """The double integrator (numpy float64) with W = NOISE·I: ``(A, B, Q, R, sigma0, W, K0)``."""
    s = lqr.double_integrator()
    return s.A, s.B, s.Q, s.R, s.sigma0, NOISE * np.eye(2), s.K0


def _problem_and_theta0(horizon: int):
    """(LQRProblem with W, Σ0, θ0 = {K0, log σ}) as float64 jax arrays; call under enable_x64."""
    A, B, Q, R, S0, W, K0 = (jnp.asarray(x) for x in system())
    return (lqr.LQRProblem(A, B, Q, R, horizon, W=W), S0,
            {"K": K0, "log_std": jnp.log(jnp.full((1,), SIGMA))})


def exact_reference(horizon: int, gamma: float = 1.0):
    """(J, ∇J flat [3]) at θ0 = {K0, log σ}, in float64 (numpy outputs)."""
    with jax.enable_x64(True):
        prob, S0, params = _problem_and_theta0(horizon)
        J = lqr.gaussian_policy_return(prob, params, S0, gamma)
        g = ravel_pytree(lqr.gaussian_policy_gradient(prob, params, S0, gamma))[0]
        return float(J), np.asarray(g)


def reference_checks(horizon: int, mc_samples: int, key):
    """Checks of the exact reference: pgjax.lecture.lqr closed form, finite differences, Monte Carlo.

    Returns a dict of errors and z-scores (see ``main``'s printed table).
    """
    out = {}
    with jax.enable_x64(True):
        prob, S0, params = _problem_and_theta0(horizon)
        A, B, Q, R, W, K0 = prob.A, prob.B, prob.Q, prob.R, prob.W, params["K"]
        J = lqr.gaussian_policy_return(prob, params, S0)
        g = lqr.gaussian_policy_gradient(prob, params, S0)
        sig2 = jnp.exp(2 * params["log_std"])
        prob_noise = lqr.LQRProblem(A, B, Q, R, horizon, W=W + (B * sig2) @ B.T)
        J_lqr = -(lqr.finite_horizon_policy_cost(prob_noise, K0, S0) + horizon * jnp.sum(jnp.diag(R) * sig2))
        gK_lqr = -lqr.finite_horizon_policy_gradient(prob_noise, K0, S0)
        out["J_vs_pgjax.lqr_rel"] = float(abs(J - J_lqr) / abs(J_lqr))
        out["gradK_vs_pgjax.lqr_rel"] = float(jnp.linalg.norm(g["K"] - gK_lqr) / jnp.linalg.norm(gK_lqr))
        flat, unravel = ravel_pytree(params)
        f = lambda v: lqr.gaussian_policy_return(prob, unravel(v), S0)
        h = 1e-5
        fd = jnp.stack([(f(flat + h * e) - f(flat - h * e)) / (2 * h) for e in jnp.eye(flat.size)])
        gflat = ravel_pytree(g)[0]
        out["grad_vs_central_fd_rel"] = float(jnp.linalg.norm(fd - gflat) / jnp.linalg.norm(gflat))

        # pathwise (reparameterised) Monte Carlo gradient, float64, a plain simulation written here
        def one(v, k):
            p = unravel(v)
            k0, ke, kw = jax.random.split(k, 3)
            x = jnp.linalg.cholesky(S0) @ jax.random.normal(k0, (2,))
            eps = jax.random.normal(ke, (horizon, 1))
            w = jax.random.normal(kw, (horizon, 2)) * jnp.sqrt(NOISE)

            def step(x, ew):
                e, w_ = ew
                u = p["K"] @ x + jnp.exp(p["log_std"]) * e
                return A @ x + B @ u + w_, -(x @ Q @ x + u @ R @ u)
            return jnp.sum(jax.lax.scan(step, x, (eps, w))[1])

        keys = jax.random.split(jax.random.fold_in(key, 1), mc_samples)
        gs = jax.jit(jax.vmap(jax.grad(one), in_axes=(None, 0)))(flat, keys)
        z = (jnp.mean(gs, 0) - gflat) / (jnp.std(gs, 0, ddof=1) / np.sqrt(mc_samples))
        out["grad_vs_pathwise_mc_max|z|"] = float(jnp.max(jnp.abs(z)))
        J_exact = float(J)
    # Monte Carlo of the env's return (float32 env through the rollout)
    env, policy = _env_policy(horizon)
    p32 = policy.init(key)
    ret = jax.jit(lambda k: jnp.sum(_batch(env, policy, p32, k, mc_samples, horizon).reward, 0))(
        jax.random.fold_in(key, 2))
    ret = np.asarray(ret, np.float64)
    out["J_vs_env_mc_z"] = float((ret.mean() - J_exact) / (ret.std(ddof=1) / np.sqrt(mc_samples)))
    return out


# --------------------------------------------------------------------------------------------
# Likelihood-ratio estimates on the env
# --------------------------------------------------------------------------------------------

def _env_policy(horizon: int):
    A, B, Q, R, S0, W, K0 = system()
    env = envs.make("lqr", episode_length=horizon, A=A, B=B, Q=Q, R=R, sigma0=S0, noise_cov=W)
    return env, linear_gaussian_policy(jnp.asarray(K0, jnp.float32), SIGMA)


def _batch(env, policy, params, key, n: int, horizon: int):
    """N fresh episodes (new reset keys) of exactly T steps: a Trajectory ``[T, N]``."""
    k_reset, k_roll = jax.random.split(key)
    return rollout(env, policy, params, reset(env, k_reset, n), k_roll, horizon)[1]


def estimator_losses(gamma: float):
    """name -> ``loss(lp [T, N], traj) -> scalar`` (mean over sequences of the surrogate)."""
    per_seq = lambda fn, *xs: jnp.mean(jax.vmap(fn, in_axes=1)(*xs))

    def w_t(traj):
        return jax.vmap(lambda t: est.discount_weights(t, gamma), in_axes=1, out_axes=1)(traj.time)

    def reinforce(lp, tr):
        return per_seq(lambda lp_, r, d: est.reinforce_loss(lp_, r, d, gamma), lp, tr.reward, tr.done)

    def rtg(lp, tr):
        return per_seq(lambda lp_, r, d, w: est.reward_to_go_loss(lp_, r, d, gamma, w),
                       lp, tr.reward, tr.done, w_t(tr))

    def time_baseline(lp, tr):
        g = jax.vmap(lambda r, d: est.reward_to_go(r, gamma * (1.0 - d)), in_axes=1)(tr.reward, tr.done)
        b = est.batch_mean_baseline(g, leave_one_out=True).T  # [T, N]
        return per_seq(lambda lp_, r, d, b_, w: est.baseline_loss(lp_, r, d, b_, gamma, w),
                       lp, tr.reward, tr.done, b, w_t(tr))

    losses = {"reinforce": reinforce, "reward_to_go": rtg, "time_baseline": time_baseline}
    if gamma < 1.0:
        losses["rtg_unweighted(biased)"] = lambda lp, tr: per_seq(
            lambda lp_, r, d: est.reward_to_go_loss(lp_, r, d, gamma), lp, tr.reward, tr.done)
    return losses


def make_estimates(horizon: int, gamma: float):
    """``estimates(params, keys [R], n) -> {name: [R, 3]}``: ĝ of each estimator on R batches of N."""
    env, policy = _env_policy(horizon)
    losses = estimator_losses(gamma)

    def one_batch(params, key, n):
        traj = _batch(env, policy, params, key, n, horizon)

        def lp_of(p):
            return jax.vmap(jax.vmap(policy.log_prob, (None, 0, 0)), (None, 0, 0))(p, traj.obs, traj.action)

        return {name: -ravel_pytree(jax.grad(lambda p, fn=fn: fn(lp_of(p), traj))(params))[0]
                for name, fn in losses.items()}

    @functools.partial(jax.jit, static_argnums=2)
    def estimates(params, keys, n: int):
        return jax.lax.map(lambda k: one_batch(params, k, n), keys)

    return estimates, policy


def bias_variance(horizon: int, gamma: float, ns, reps: int, key, progress=True):
    """Rows ``(estimator, N, rel_bias, noise_floor, max|z|, trCov, N·trCov, MSE)`` and the exact ∇J."""
    _, g_exact = exact_reference(horizon, gamma)
    estimates, policy = make_estimates(horizon, gamma)
    params = policy.init(key)
    g_norm = np.linalg.norm(g_exact)
    rows = []
    for i, n in enumerate(ns):
        t0 = time.time()
        r = reps if n <= 1000 else max(50, reps * 1000 // n)  # bound the cost of huge batches
        out = estimates(params, jax.random.split(jax.random.fold_in(key, i), r), n)
        for name, gs in out.items():
            gs = np.asarray(gs, np.float64)
            mean = gs.mean(0)
            var = gs.var(0, ddof=1)
            tr_cov = float(var.sum())
            mse = float(np.mean(np.sum((gs - g_exact) ** 2, axis=1)))
            rows.append({"estimator": name, "N": n, "R": r,
                         "rel_bias": float(np.linalg.norm(mean - g_exact) / g_norm),
                         "noise_floor": float(np.sqrt(tr_cov / r) / g_norm),
                         "max_z": float(np.max(np.abs(mean - g_exact) / np.sqrt(var / r))),
                         "tr_cov": tr_cov, "n_tr_cov": n * tr_cov, "mse": mse, "rel_mse": mse / g_norm**2})
        if progress:
            print(f"  N={n:>6} ({r} batches): {time.time() - t0:.1f}s", flush=True)
    return rows, g_exact


def _print_rows(title, rows):
    common.print_table(title, ["estimator", "N", "batches", "rel bias", "noise floor", "max|z|",
                               "tr Cov", "N·tr Cov", "MSE", "MSE/‖∇J‖²"],
                       [[r["estimator"], r["N"], r["R"], f"{r['rel_bias']:.3f}", f"{r['noise_floor']:.3f}",
                         f"{r['max_z']:.1f}", f"{r['tr_cov']:.3g}", f"{r['n_tr_cov']:.3g}", f"{r['mse']:.3g}",
                         f"{r['rel_mse']:.3g}"] for r in rows])


def _plot(results, path):
    plt = common.pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for label, rows in results.items():
        names = sorted({r["estimator"] for r in rows}, key=[r["estimator"] for r in rows].index)
        for name in names:
            rs = [r for r in rows if r["estimator"] == name]
            n = [r["N"] for r in rs]
            tag = f"{name} ({label})"
            axes[0].loglog(n, [r["rel_bias"] for r in rs], "o-", label=tag)
            axes[1].loglog(n, [r["tr_cov"] for r in rs], "o-", label=tag)
            axes[2].loglog(n, [r["rel_mse"] for r in rs], "o-", label=tag)
        floor = [r for r in rows if r["estimator"] == "reward_to_go"]
        axes[0].loglog([r["N"] for r in floor], [r["noise_floor"] for r in floor], "k:", lw=1,
                       label=f"MC noise floor, reward_to_go ({label})")
    n = np.array(sorted({r["N"] for rows in results.values() for r in rows}), float)
    first = next(iter(results.values()))
    ref = next(r for r in first if r["estimator"] == "reinforce")
    axes[1].loglog(n, ref["n_tr_cov"] / n, "k--", lw=1, label="∝ 1/N")
    axes[0].set_title("relative bias ‖E ĝ − ∇J‖ / ‖∇J‖")
    axes[1].set_title("tr Cov ĝ")
    axes[2].set_title("MSE E‖ĝ − ∇J‖² / ‖∇J‖²")
    for ax in axes:
        ax.set_xlabel("trajectories per batch N")
        ax.grid(True, which="both", alpha=0.3)
    axes[1].legend(fontsize=7)
    fig.suptitle("Likelihood-ratio gradients on LQR (double integrator, u = Kx + σε) vs exact ∇J")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fast", action="store_true", help="a few seconds: T=10, N ≤ 1000, few batches")
    ap.add_argument("--out", default=os.path.join("experiments", "out"))
    ap.add_argument("--horizon", type=int, default=None)
    ap.add_argument("--gamma", type=float, default=None,
                    help="discount of the second table (<1; default 0.9, none with --fast)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", default=".jax_cache", help="persistent compilation cache ('' = none)")
    args = ap.parse_args(argv)
    common.use_compilation_cache(args.cache)
    horizon = args.horizon or (10 if args.fast else 20)
    ns = (10, 100) if args.fast else (10, 100, 1000, 10000)
    reps = 50 if args.fast else 400
    mc = 5000 if args.fast else 400000
    gamma2 = args.gamma if args.gamma is not None else (None if args.fast else 0.9)
    key = jax.random.PRNGKey(args.seed)
    os.makedirs(args.out, exist_ok=True)
    t0 = time.time()

    print(common.hardware_line(common.hardware_record(measure_speed=not args.fast)), flush=True)
    print(f"LQR double integrator, T={horizon}, σ={SIGMA}, W={NOISE}·I, x0 ~ N(0, I), "
          f"K0={system()[-1].tolist()}")
    checks = reference_checks(horizon, mc, key)
    common.print_table(f"Exact reference ∇J checks ({mc} Monte-Carlo samples)", ["check", "value"],
                       [[k, f"{v:.2e}" if "rel" in k else f"{v:+.2f}"] for k, v in checks.items()])
    J, g = exact_reference(horizon)
    print(f"  J(θ0) = {J:.4f}; ∇J = {dict(zip(PARAM_NAMES, np.round(g, 4).tolist()))}")

    results = {}
    print("\nγ = 1:")
    rows1, _ = bias_variance(horizon, 1.0, ns, reps, key)
    results["γ=1"] = rows1
    _print_rows(f"Likelihood-ratio estimators, γ = 1, T = {horizon} (ĝ vs exact ∇J)", rows1)
    if gamma2 is not None and gamma2 < 1.0:
        print(f"\nγ = {gamma2}:")
        rows2, _ = bias_variance(horizon, gamma2, ns, reps, jax.random.fold_in(key, 99))
        results[f"γ={gamma2}"] = rows2
        _print_rows(f"γ = {gamma2}: γᵗ-weighted estimators vs the unweighted discounted "
                    f"reward-to-go (ĝ vs exact ∇J_γ)", rows2)
    path = os.path.join(args.out, "lqr_pg_bias_variance.png")
    _plot(results, path)
    print(f"\nsaved {path}; total {time.time() - t0:.1f}s")
    return {"checks": checks, "rows": results, "exact_grad": g.tolist(), "J": J}


if __name__ == "__main__":
    main()
