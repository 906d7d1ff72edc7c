"""Exact-gradient diagnostics of the method table's estimators: bias, variance and cosine vs N.

On an env whose row of the env table has an ``exact_gradient`` (the tabular MDP, LQR), every
method's policy-gradient estimate from a batch of N fresh episodes of length T is compared with
the exact ∇J of J = E Σ_{t<T} γᵗ r_t (§11.4) at the same params:

* the estimate is ĝ = −T·∇_θ loss of the method's own ``Objective`` (``prepare`` then ``loss``, as
  the training loop computes it; losses are means over T·B steps, so T·(−∇loss) is the lecture's
  Σ_t form), the entropy bonus off. Methods that rescale the estimate (PPO's advantage
  normalisation) or use a critic at its initial weights show that as bias: the diagnostics measure
  what the update receives, not what the estimator could be, and each row's ``rescaled_by`` names
  which of these it has on (advantage normalisation, a bootstrapped critic with the truncation at
  T, an action-value critic, ``reward_scale``);
* bias: per-component t = (mean ĝ − ∇J) / (sd ĝ / √M) over M independent batches, Student's t
  with M − 1 degrees of freedom under "no bias"; a row reports "unbiased" when max |t| stays below
  the two-sided Bonferroni bound at level ``alpha`` over its P components — "not rejected at α",
  not a proof of zero bias. ``family_flags`` corrects over every row flagged together (P × rows);
* variance: tr Cov ĝ (N·tr Cov is flat when the variance falls as 1/N);
* cosine: the mean over batches of cos(ĝ, ∇J), and the N at which it first reaches a target
  (log-linear interpolation on the N grid; NaN if never).

``diagnose(env, methods, ns, ...)`` returns the rows; ``pgjax diagnose`` writes them as CSV/JSON and
draws variance, cosine and bias against N (log-log). With γ < 1 each method that has per-step
weights is measured twice: the common form and the γᵗ-weighted one (``HParams.discount_weighting``;
the γᵗ weight of Thomas 2014 and Sutton & Barto's episodic REINFORCE).
"""
from __future__ import annotations

import math
from typing import Dict, List, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from scipy import stats as scipy_stats

from pgjax import envs
from pgjax.registry import methods
from pgjax.registry import presets
from pgjax.agents.rollout import reset, rollout
from pgjax.agents.train import make_stages

COLUMNS = ("method", "weighting", "N", "batches", "components", "rescaled_by", "bias_rel", "bias_max_z", "z_bound",
           "unbiased", "var_trace", "n_var_trace", "cosine", "cosine_se", "mse", "exact_norm", "n_for_cosine")


class DiagnosticsError(ValueError):
    """A bad request (one line; the CLI prints it and exits 2)."""


def z_bound(num_components: int, num_batches: int, alpha: float = 0.01) -> float:
    """Two-sided Bonferroni bound on max |t| over ``num_components`` t-statistics of ``num_batches``
    samples each, at family-wise level ``alpha``: Student's t quantile with ``num_batches − 1``
    degrees of freedom (the Normal quantile under-covers at small M: at M = 10 it flags ≈ 10× too
    often)."""
    if num_batches < 2:
        raise ValueError(f"z_bound: num_batches must be >= 2, got {num_batches}")
    return float(scipy_stats.t.ppf(1.0 - alpha / (2.0 * num_components), num_batches - 1))


def family_flags(rows: Sequence[dict], alpha: float = 0.01) -> List[dict]:
    """The rows whose bias is rejected when all ``rows`` are tested together: the Bonferroni bound
    over every component of every row (P × len(rows) tests) at family-wise level ``alpha``."""
    if not rows:
        return []
    tests = sum(int(r["components"]) for r in rows)
    return [r for r in rows if r["bias_max_z"] >= z_bound(tests, int(r["batches"]), alpha)]


def _config(env: str, method: str, n: int, horizon: int, gamma: float, weighting: float, overrides):
    keys = presets.applicable(env, method)
    s = dict(overrides, num_envs=n, episode_length=horizon, gamma=gamma, ent_coef=0.0,
             num_iterations=1, eval_every=1, eval_envs=1)
    if "num_steps" in keys:
        s["num_steps"] = horizon
    if "discount_weighting" in keys:
        s["discount_weighting"] = weighting
    if "num_epochs" in keys:
        s.update(num_epochs=1, num_minibatches=1)
    if "critic_epochs" in keys:
        s.update(critic_epochs=1, critic_minibatches=1)
    return presets.make_config(env, method, **{k: v for k, v in s.items() if k in keys})


def rescaled_by(config) -> str:
    """What in this config's update is not the plain Monte Carlo estimate of ∇J and shows up as
    bias ("none" if nothing): advantage normalisation, a bootstrapped critic at its initial weights
    (its V_φ(s_T) at the truncation that ends each diagnostic episode included), an action-value
    critic, a ``reward_scale`` other than 1."""
    obj, hp = config.objective, config.hparams
    terms = []
    if obj.normalises:
        terms.append("advantage normalisation")
    if obj.uses_critic and not obj.needs_episodes and not obj.q_critic:
        terms.append("bootstrapped V_φ at initial weights, truncation at T included")
    if obj.q_critic:
        terms.append("Q_φ at initial weights")
    if float(hp.reward_scale) != 1.0:
        terms.append(f"reward_scale {float(hp.reward_scale):g}")
    return "; ".join(terms) or "none"


def gradient_estimates(config, params, key: jax.Array, num_batches: int) -> jax.Array:
    """``[num_batches, P]`` estimates ĝ = −T·∇_policy loss, each from ``config.num_envs`` fresh
    episodes of ``config.num_steps`` steps (flat policy params, ``ravel_pytree`` order)."""
    env, policy, obj, hp = config.env, config.policy, config.objective, config.hparams
    T, N = config.num_steps, config.num_envs

    def one(k):
        k_reset, k_roll = jax.random.split(k)
        state = reset(env, k_reset, N)
        _, traj = rollout(env, policy, params["policy"], state, k_roll, T, config.action_to_env)
        traj = traj._replace(reward=traj.reward * hp.reward_scale)
        extras = obj.prepare(policy, params, traj, hp)
        grads = jax.grad(lambda p: obj.loss(policy, p, traj, extras, hp)[0])(params)
        return -T * ravel_pytree(grads["policy"])[0]

    return jax.jit(jax.vmap(one))(jax.random.split(key, num_batches))


def summarise(estimates, exact_grad, alpha: float = 0.01) -> Dict[str, float]:
    """Bias, variance and cosine of ``estimates [M, P]`` against ``exact_grad [P]`` (numpy)."""
    g = np.asarray(estimates, np.float64)
    e = np.asarray(exact_grad, np.float64)
    M, P = g.shape
    mean, sd = g.mean(0), g.std(0, ddof=1)
    z = (mean - e) / np.maximum(sd / math.sqrt(M), 1e-300)
    z = np.where((sd == 0) & (mean == e), 0.0, z)
    cos = g @ e / np.maximum(np.linalg.norm(g, axis=1) * np.linalg.norm(e), 1e-300)
    bound = z_bound(P, M, alpha)
    return {"batches": M, "components": P, "bias_rel": float(np.linalg.norm(mean - e) / np.linalg.norm(e)),
            "bias_max_z": float(np.max(np.abs(z))), "z_bound": bound,
            "unbiased": bool(np.max(np.abs(z)) < bound),
            "var_trace": float(np.trace(np.atleast_2d(np.cov(g.T)))),
            "cosine": float(cos.mean()), "cosine_se": float(cos.std(ddof=1) / math.sqrt(M)),
            "mse": float(np.mean(np.sum((g - e) ** 2, 1))), "exact_norm": float(np.linalg.norm(e))}


def samples_for_cosine(ns: Sequence[int], cosines: Sequence[float], target: float) -> float:
    """The smallest N at which the mean cosine reaches ``target``, log-linearly interpolated on the
    grid ``ns`` (ascending); NaN if it never does (and ``ns[0]`` if it already does at ``ns[0]``)."""
    ns, cs = list(ns), list(cosines)
    for i, (n, c) in enumerate(zip(ns, cs)):
        if c >= target:
            if i == 0:
                return float(n)
            n0, c0 = ns[i - 1], cs[i - 1]
            f = (target - c0) / (c - c0)
            return float(math.exp(math.log(n0) + f * (math.log(n) - math.log(n0))))
    return float("nan")


def check_request(env: str, method_names: Sequence[str], ns: Sequence[int], num_batches: int,
                  horizon: Optional[int], gamma: float) -> None:
    """Raise ``DiagnosticsError`` (one line, naming the argument) for a request that cannot run."""
    try:
        spec = envs.spec(env)
    except ValueError as e:
        raise DiagnosticsError(f"--env: {e}") from None
    if spec.exact_gradient is None:
        have = ", ".join(n for n, s in envs.ENVS.items() if s.exact_gradient is not None)
        raise DiagnosticsError(f"--env {env} has no exact gradient; envs with one: {have}")
    if not method_names:
        raise DiagnosticsError("--methods names no method")
    for m in method_names:
        if m not in methods.METHODS:
            raise DiagnosticsError(f"--methods: unknown method {m!r}; valid: {', '.join(methods.METHODS)}")
        why = methods.refusal(m, env)
        if why:
            raise DiagnosticsError(f"--methods: {why}")
        if methods.method(m).not_diagnosed:
            raise DiagnosticsError(f"--methods: {m} {methods.method(m).not_diagnosed}")
    if not ns or any(int(n) != n or n < 1 for n in ns) or list(ns) != sorted(set(ns)):
        raise DiagnosticsError(f"--ns must be ascending distinct positive integers, got {list(ns)}")
    for m in method_names:
        if ns[0] < methods.method(m).min_envs:
            raise DiagnosticsError(f"--ns: {m} needs N >= {methods.method(m).min_envs} envs per batch "
                                   "(its row's min_envs)")
    if num_batches < 10:
        raise DiagnosticsError(f"--batches must be >= 10 (the z-scores need a sample), got {num_batches}")
    if horizon is not None and horizon < 1:
        raise DiagnosticsError(f"--horizon must be >= 1, got {horizon}")
    if not 0.0 <= gamma <= 1.0:
        raise DiagnosticsError(f"--gamma must be in [0, 1], got {gamma}")


def diagnose(env: str, method_names: Sequence[str], ns: Sequence[int] = (1, 4, 16, 64, 256),
             num_batches: int = 200, horizon: Optional[int] = None, gamma: float = 1.0, seed: int = 0,
             cosine_target: float = 0.9, alpha: float = 0.01, overrides: Optional[dict] = None,
             policy_params=None, progress=None) -> List[dict]:
    """Rows (dicts of ``COLUMNS``) for every method × weighting × N.

    Params: each method's ``init`` at ``seed`` (the same policy params for every method of one env:
    the policy is built and initialised alike). With ``gamma < 1`` the methods that read
    ``discount_weighting`` get a second row set with it at 1 (the unbiased γᵗ-weighted form).
    ``overrides``: further preset settings (e.g. ``hidden`` of the critic); ``policy_params``
    replaces the initial policy params (e.g. §11.8's θ = 1 on ``two_action``).
    """
    check_request(env, method_names, ns, num_batches, horizon, gamma)
    horizon = horizon or int(presets.defaults(env, method_names[0])["episode_length"])
    overrides = dict(overrides or {})
    key = jax.random.PRNGKey(seed)
    k_init, k_est = jax.random.split(key)
    rows = []
    for m in method_names:
        weightings = [0.0] + ([1.0] if gamma < 1 and "discount_weighting" in presets.applicable(env, m) else [])
        for w in weightings:
            block, params = [], None
            for n in ns:
                cfg = _config(env, m, int(n), horizon, gamma, w, overrides)
                if params is None:   # the params and ∇J do not depend on N: once per method and weighting
                    params = jax.jit(make_stages(cfg)[0])(k_init, cfg.hparams).params
                    if policy_params is not None:
                        params = dict(params, policy=jax.tree.map(jnp.asarray, policy_params))
                    exact = ravel_pytree(envs.spec(env).exact_gradient(cfg.env.unwrapped, params["policy"],
                                                                       horizon, gamma))[0]
                g = gradient_estimates(cfg, params, jax.random.fold_in(k_est, int(n)), num_batches)
                row = dict(method=m, weighting="γᵗ" if w else "common", N=int(n), rescaled_by=rescaled_by(cfg),
                           **summarise(g, exact, alpha))
                row["n_var_trace"] = row["N"] * row["var_trace"]
                row["n_for_cosine"] = float("nan")   # known once the method's N grid is done
                row = {c: row[c] for c in COLUMNS}
                block.append(row)
                if progress:
                    progress(row)
            n_cos = samples_for_cosine([r["N"] for r in block], [r["cosine"] for r in block], cosine_target)
            for r in block:
                r["n_for_cosine"] = n_cos
            rows += block
    return rows


def label(row) -> str:
    """``method`` or ``method (γᵗ)``: one curve of the figure."""
    return row["method"] + (" (γᵗ)" if row["weighting"] == "γᵗ" else "")


def plot(rows, path: str, title: str = "") -> None:
    """Variance, cosine to ∇J and max |z| of the bias against N (log-log), one line per method."""
    import matplotlib  # deferred: matplotlib is heavy and only the figure needs it
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred with matplotlib, after choosing the Agg backend
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    curves: Dict[str, list] = {}
    for r in rows:
        curves.setdefault(label(r), []).append(r)
    for name, rs in curves.items():
        n = [r["N"] for r in rs]
        line, = axes[0].loglog(n, [r["var_trace"] for r in rs], "o-", ms=3, lw=1.2, label=name)
        axes[1].semilogx(n, [r["cosine"] for r in rs], "o-", ms=3, lw=1.2, color=line.get_color())
        axes[2].loglog(n, [max(r["bias_max_z"], 1e-2) for r in rs], "o-", ms=3, lw=1.2, color=line.get_color())
    bound = rows[0]["z_bound"]
    axes[2].axhline(bound, color="k", ls="--", lw=0.8, label=f"Bonferroni bound {bound:.2f}")
    axes[0].set(xlabel="episodes per estimate N", ylabel="tr Cov ĝ", title="variance")
    axes[1].set(xlabel="episodes per estimate N", ylabel="mean cos(ĝ, ∇J)", title="direction", ylim=(-0.05, 1.02))
    axes[2].set(xlabel="episodes per estimate N", ylabel="max |z| of the bias", title="bias")
    axes[0].legend(fontsize=7)
    axes[2].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
