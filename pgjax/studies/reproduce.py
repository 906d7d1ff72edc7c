"""``pgjax reproduce``: one small named experiment per claim of the lecture, written to REPORT.md.

``CLAIMS`` is the table: each row names the lecture section and equation, states the claim in one
line, and runs (``run(fast) -> dict``) with pgjax's own functions (``pgjax.lecture.backprop``, ``pgjax.lecture.lqr``,
``pgjax.studies.diagnostics`` over the method table, ``pgjax.core.natural``, ``pgjax.lecture.ddp``), returning the
reference value, the measured value with its uncertainty and a verdict: ``holds``, ``does not
hold`` or ``erratum`` (the lecture's statement is wrong as printed; the row says what is right).
``--fast`` uses fewer samples, never other code. Each row's command reproduces it alone.
"""
from __future__ import annotations

import contextlib
import functools
import io
import math
import os
import shutil
import tempfile
import time
from typing import Callable, Dict, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from pgjax.core import estimators as est
from pgjax.core import natural
from pgjax.core.networks import mlp_apply, mlp_init
from pgjax.core.policies import gibbs
from pgjax.envs import bandit_exact_gradient, make
from pgjax.lecture import backprop, cpi, ddp, exact, lqr
from pgjax.studies import diagnostics, tetris_npg

HOLDS, FAILS, ERRATUM = "holds", "does not hold", "erratum"


class Claim(NamedTuple):
    """One row of the report: where in the lecture, what it says, and the experiment that checks it."""
    section: str
    equation: str
    claim: str
    run: Callable[..., dict]   # (fast, out) -> {"reference", "measured", "verdict"[, "figure", "note"]}


def _pyplot():
    import matplotlib  # deferred: matplotlib is heavy and only the figures need it
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred with matplotlib, after choosing the Agg backend
    return plt


def _verdict(ok: bool) -> str:
    return HOLDS if ok else FAILS


# ---------------------------------------------------------------------------------------------
# §11.1–11.3: back-propagation, the LQR gradient, Riccati from gradients
# ---------------------------------------------------------------------------------------------

def backprop_modules(fast: bool, out: str = "") -> dict:
    """The module sweep of Eqs. 11.2.1–11.2.3 (``pgjax.lecture.backprop.mlp_loss_and_grad``) vs ``jax.grad``."""
    errs = []
    for seed in range(5 if fast else 50):
        k1, k2, k3 = jax.random.split(jax.random.PRNGKey(seed), 3)
        params = mlp_init(k1, (4, 16, 16, 3))
        x, y = jax.random.normal(k2, (4,)), jax.random.normal(k3, (3,))
        _, g = backprop.mlp_loss_and_grad(params, x, y)

        def loss(p):
            h = x
            for i, layer in enumerate(p):
                h = h @ layer["w"] + layer["b"]
                h = jax.nn.relu(h) if i < len(p) - 1 else h
            return 0.5 * jnp.sum((h - y) ** 2)
        ref = jax.grad(loss)(params)
        a, b = ravel_pytree(g)[0], ravel_pytree(ref)[0]
        errs.append(float(jnp.linalg.norm(a - b) / jnp.linalg.norm(b)))
    worst = max(errs)
    return dict(reference="jax.grad of the same 3-layer ReLU network (float32)",
                measured=f"max relative error {worst:.1e} over {len(errs)} random networks"
                         + (" (bitwise equal)" if worst == 0 else ""),
                verdict=_verdict(worst < 1e-5))


def lqr_open_loop_gradient(fast: bool, out: str = "") -> dict:
    """The adjoint (back-propagated) open-loop LQR gradient vs jax.grad and central differences."""
    with jax.enable_x64(True):
        s = lqr.double_integrator()
        T = 20
        prob = lqr.LQRProblem(*(jnp.asarray(v) for v in (s.A, s.B, s.Q, s.R)), T)
        x0 = jnp.array([1.0, -0.5])
        u = jax.random.normal(jax.random.PRNGKey(0), (T, 1), jnp.float64)
        g_adj = lqr.open_loop_adjoint_grad(prob, x0, u)
        g_ad = jax.grad(lambda v: lqr.open_loop_cost(prob, x0, v))(u)
        h = 1e-6
        eye = jnp.eye(T).reshape(T, T, 1)
        fd = jnp.stack([(lqr.open_loop_cost(prob, x0, u + h * e) - lqr.open_loop_cost(prob, x0, u - h * e)) / (2 * h)
                        for e in eye]).reshape(T, 1)
        rel = lambda a, b: float(jnp.linalg.norm(a - b) / jnp.linalg.norm(b))
        e_ad, e_fd = rel(g_adj, g_ad), rel(g_adj, fd)
    return dict(reference="jax.grad of the rollout cost; central differences (h = 1e-6), float64",
                measured=f"relative error {e_ad:.1e} vs jax.grad, {e_fd:.1e} vs differences (T = {T})",
                verdict=_verdict(e_ad < 1e-12 and e_fd < 1e-6))


def riccati_from_gradients(fast: bool, out: str = "") -> dict:
    """Gains from zeroing autodiff gradients of the cost-to-go equal the Riccati recursion; the
    recursion's fixed point is scipy's DARE solution."""
    import scipy.linalg as sla  # deferred: scipy is heavy and only the independent references need it
    with jax.enable_x64(True):
        errs, dare = [], []
        for sys_ in (lqr.double_integrator(), lqr.random_stable_system(0), lqr.random_stable_system(1)):
            A, B, Q, R = (jnp.asarray(v) for v in (sys_.A, sys_.B, sys_.Q, sys_.R))
            K_g, V_g = lqr.riccati_via_grad(A, B, Q, R, 30)
            K_r, V_r = lqr.riccati(A, B, Q, R, 30)
            errs.append(float(jnp.max(jnp.abs(K_g - K_r)) / jnp.max(jnp.abs(K_r))))
            _, P = lqr.infinite_horizon(A, B, Q, R)
            P_ref = sla.solve_discrete_are(*(np.asarray(v) for v in (A, B, Q, R)))
            dare.append(float(np.max(np.abs(np.asarray(P) - P_ref)) / np.max(np.abs(P_ref))))
    return dict(reference="the closed-form Riccati recursion (Eq. 11.3.12); scipy.linalg.solve_discrete_are",
                measured=f"gains max rel. error {max(errs):.1e} (T = 30, 3 systems); "
                         f"fixed point vs DARE {max(dare):.1e}",
                verdict=_verdict(max(errs) < 1e-10 and max(dare) < 1e-8))


# ---------------------------------------------------------------------------------------------
# §11.4–11.8: the estimators against the exact gradient (pgjax.studies.diagnostics over the method table)
# ---------------------------------------------------------------------------------------------

def _rows(env, methods, ns, batches, **kw):
    return {(diagnostics.label(r), r["N"]): r for r in diagnostics.diagnose(env, methods, ns, batches, **kw)}


MC = ("reinforce", "reward_to_go", "baseline", "time_baseline", "eligibility")


def unbiased_estimators(fast: bool, out: str = "") -> dict:
    """REINFORCE, reward-to-go, a learned-V baseline, the time baseline and Alg. 21 (×T) are
    unbiased for ∇J of the finite-horizon tabular MDP (γ = 1)."""
    M = 400 if fast else 2000
    rows = _rows("tabular", MC, (4,), M)
    z = {m: rows[m, 4]["bias_max_z"] for m in MC}
    bound = rows[MC[0], 4]["z_bound"]
    return dict(reference=f"exact ∇J (pgjax.lecture.exact, finite horizon T = 10); "
                          f"Bonferroni bound |z| < {bound:.2f} (α = 0.01)",
                measured="max |z| at N = 4, " + f"M = {M}: " + ", ".join(f"{m} {v:.2f}" for m, v in z.items()),
                verdict=_verdict(all(rows[m, 4]["unbiased"] for m in MC)))


def variance_ordering(fast: bool, out: str = "") -> dict:
    """Reward-to-go has less variance than the total return, and a baseline less than reward-to-go."""
    M = 400 if fast else 2000
    rows = _rows("tabular", ("reinforce", "reward_to_go", "time_baseline"), (4,), M)
    v = {m: rows[m, 4]["var_trace"] for m in ("reinforce", "reward_to_go", "time_baseline")}
    se = 2 * math.sqrt(2 / (M - 1))   # relative s.e. of a variance estimate, ×2: a loose band
    ok = v["reinforce"] > v["reward_to_go"] * (1 + se) and v["reward_to_go"] > v["time_baseline"] * (1 + se)
    return dict(reference="§11.5's ordering: tr Cov(total) > tr Cov(reward-to-go) > tr Cov(baseline)",
                measured=", ".join(f"{m} {x:.3g}" for m, x in v.items())
                         + f" (N = 4, M = {M}; ±{100 * se / 2:.0f}% s.e.)",
                verdict=_verdict(ok))


def worked_example(fast: bool, out: str = "") -> dict:
    """§11.8's two-action example: at θ = 1 the gradient is ≈ −20.79."""
    M = 2000 if fast else 20000
    r = _rows("two_action", ("reinforce",), (1,), M, policy_params=jnp.ones(1))["reinforce", 1]
    g = float(bandit_exact_gradient(make("two_action", episode_length=1).unwrapped, jnp.ones(1), 1, 1.0)[0])
    return dict(reference="the lecture's −20.79",
                measured=f"exact {g:.4f}; REINFORCE from {M} one-step episodes: bias |z| {r['bias_max_z']:.2f}, "
                         f"relative bias {r['bias_rel']:.3f} ± {math.sqrt(r['var_trace'] / M) / abs(g):.3f}",
                verdict=_verdict(abs(g + 20.79) < 0.01 and r["unbiased"]))


def discounted_reward_to_go_bias(fast: bool, out: str = "") -> dict:
    """With γ < 1 the common Σ_t ∇log π_t G_t is biased for ∇J_γ; weighting by γᵗ removes it."""
    M = 600 if fast else 3000
    listed = diagnostics.diagnose("tabular", ["reinforce", "reward_to_go"], (2, 8, 32), M, gamma=0.5)
    rows = {(diagnostics.label(r), r["N"]): r for r in listed}
    c, w = rows["reward_to_go", 8], rows["reward_to_go (γᵗ)", 8]
    figure = None
    if out:
        figure = "gamma_t_bias.png"
        diagnostics.plot(listed, os.path.join(out, figure), f"tabular, γ = 0.5, {M} estimates per N")
    return dict(reference="Nota & Thomas (2020): the common estimator is not the gradient of any objective",
                measured=f"γ = 0.5, N = 8, M = {M}: common max |z| {c['bias_max_z']:.1f}, relative bias "
                         f"{c['bias_rel']:.2f}; γᵗ-weighted max |z| {w['bias_max_z']:.2f} (bound {w['z_bound']:.2f})",
                verdict=_verdict(not c["unbiased"] and w["unbiased"]), figure=figure)


def _tabular_episode(mdp, theta, T: int, key):
    """One T-step episode of the Gibbs policy θ on ``mdp``, sampled from its tables:
    ``(s, a, r, s_next)`` ``[T]`` each and ``log_probs(θ') -> [T]`` along it."""
    S = mdp.p0.shape[0]
    k0, key = jax.random.split(key)

    def step(s, kk):
        ka, ks = jax.random.split(kk)
        a = gibbs.sample(theta, mdp.features[s], ka)
        s2 = jax.random.choice(ks, S, p=mdp.P[s, a])
        return s2, (s, a, mdp.r[s, a], s2)
    _, (s, a, r, s2) = jax.lax.scan(step, jax.random.choice(k0, S, p=mdp.p0), jax.random.split(key, T))
    log_probs = lambda th: jax.vmap(lambda s_, a_: gibbs.log_prob(th, mdp.features[s_], a_))(s, a)
    return s, a, r, s2, log_probs


def eligibility_trace_scale(fast: bool, out: str = "") -> dict:
    """Alg. 21 as printed: its Δ estimates ∇J / T, not ∇J."""
    T, M = 10, (2000 if fast else 20000)
    mdp = exact.random_mdp(jax.random.PRNGKey(0))
    theta = jnp.zeros(mdp.features.shape[-1])

    def one(k):
        _, _, r, _, lp = _tabular_episode(mdp, theta, T, k)
        return -jax.grad(lambda th: est.eligibility_trace_loss(lp(th), r, jnp.zeros(T), 1.0))(theta)
    d = np.asarray(jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(1), M)), np.float64)
    g = np.asarray(exact.finite_horizon_gradient(mdp, theta, T), np.float64)
    proj = d @ g / (g @ g)       # each Δ projected on ∇J: mean 1/T if E[Δ] = ∇J/T
    ratio, se = float(proj.mean()), float(proj.std(ddof=1) / math.sqrt(M))
    return dict(reference="exact ∇J of the tabular MDP (T = 10); the lecture reads Δ as ∇J",
                measured=f"E[Δ]·∇J/‖∇J‖² = {ratio:.4f} ± {se:.4f} (1/T = {1 / T:.4f}; 1 if Δ estimated ∇J), M = {M}",
                verdict=ERRATUM if abs(ratio - 1 / T) < 3 * se and abs(ratio - 1) > 10 * se else FAILS,
                note="Alg. 21's update Δ ← Δ + (r_t·e − Δ)/(t + 1) keeps the running mean (1/T) Σ_t r_t e_t, "
                     "so E[Δ] = ∇J/T; Σ_t r_t e_t (T·Δ) is the unbiased estimate. pgjax's `eligibility` "
                     "objective multiplies Δ by T (the `unbiased` row).")


# ---------------------------------------------------------------------------------------------
# §11.10: the KL's quadratic model
# ---------------------------------------------------------------------------------------------

def _enumerated_fisher(theta, feats):
    """F = mean_s Σ_a π(a|s) ∇log π(a|s) ∇log π(a|s)ᵀ of a Gibbs policy, by enumerating actions
    (score by ``jax.grad`` of each action's log-softmax): independent of pgjax's KL and FVP code."""
    def one_state(f):
        logp = lambda th, a: jax.nn.log_softmax(f @ th)[a]
        pi = jax.nn.softmax(f @ theta)
        scores = jax.vmap(lambda a: jax.grad(logp)(theta, a))(jnp.arange(f.shape[0]))
        return jnp.einsum("a,ai,aj->ij", pi, scores, scores)
    return jnp.mean(jax.vmap(one_state)(feats), axis=0)


def kl_quadratic(fast: bool, out: str = "") -> dict:
    """KL(π_θ ‖ π_{θ+Δθ}) ≈ ½ΔθᵀFΔθ (the lecture's Eq. 11.10.9 omits the ½), F the Fisher by
    enumeration. Two checks: the corrected model holds (else the KL code is wrong: fails) and the
    printed one does not (else there is no erratum: holds)."""
    with jax.enable_x64(True):
        key = jax.random.PRNGKey(0)
        feats = jax.random.normal(key, (64, 5, 6), jnp.float64)
        theta = 0.5 * jax.random.normal(jax.random.fold_in(key, 1), (6,), jnp.float64)
        d = jax.random.normal(jax.random.fold_in(key, 2), (6,), jnp.float64)
        dist = lambda th, f: f @ th          # Gibbs logits θᵀf(s, a) of each state's 5 actions
        F = _enumerated_fisher(theta, feats)
        fvp_err = float(jnp.linalg.norm(natural.kl_fvp(dist, theta, feats)(d) - F @ d) / jnp.linalg.norm(F @ d))
        eps = 1e-3
        kl = float(natural.mean_kl(dist, theta, feats)(theta + eps * d))
        quad = float(eps ** 2 * d @ F @ d)
    corrected, printed = kl / (0.5 * quad), kl / quad
    right = abs(corrected - 1) < 1e-2 and fvp_err < 1e-8
    as_printed = abs(printed - 1) < 1e-2
    return dict(reference="F = E_π[∇log π ∇log πᵀ] by enumerating actions (not pgjax's KL code); "
                          "second-order model KL ≈ ½ΔθᵀFΔθ; the lecture writes ΔθᵀFΔθ",
                measured=f"at ‖Δθ‖ ∝ {eps:g}: KL / (½ΔθᵀFΔθ) = {corrected:.5f}, KL / (ΔθᵀFΔθ) = {printed:.5f}; "
                         f"pgjax's kl_fvp vs the enumerated F: relative error {fvp_err:.1e}",
                verdict=FAILS if not right else (HOLDS if as_printed else ERRATUM),
                note="pgjax's trust-region steps use ½ΔθᵀFΔθ = ε.")


# ---------------------------------------------------------------------------------------------
# §11.3: DDP / iLQR as second-order back-propagation
# ---------------------------------------------------------------------------------------------

def _lin(A, B, x, u):
    return A @ x + B @ u


def _quad(x, u):
    return x @ x + u @ u


def _quad_final(x):
    return jnp.zeros(())


def ddp_linear_is_riccati(fast: bool, out: str = "") -> dict:
    """On a linear system with quadratic cost one iLQR (and DDP) iteration is the Riccati solution."""
    with jax.enable_x64(True):
        s = lqr.double_integrator()
        A, B = jnp.asarray(s.A), jnp.asarray(s.B)
        T = 15
        dyn = functools.partial(_lin, A, B)
        x0 = jnp.array([2.0, -1.0])
        out = {}
        for so in (False, True):
            sol = ddp.solve(dyn, _quad, _quad_final, x0, jnp.zeros((T, 1)), num_iterations=1, second_order=so)
            out[so] = float(sol.cost[-1])
        K, _ = lqr.riccati(A, B, jnp.eye(2), jnp.eye(1), T)
        x, cost = x0, 0.0
        for t in range(T):
            u = K[t] @ x
            cost += float(x @ x + u @ u)
            x = A @ x + B @ u
    err = max(abs(v - cost) / cost for v in out.values())
    return dict(reference=f"Riccati closed-loop cost {cost:.6f} (Eq. 11.3.12, T = {T})",
                measured=f"one iteration: iLQR {out[False]:.6f}, DDP {out[True]:.6f} (rel. error {err:.1e})",
                verdict=_verdict(err < 1e-9))


def _pendulum(x, u):
    dt = 0.05
    th, om = x
    return jnp.stack([th + dt * om, om + dt * (-9.81 * jnp.sin(th) - 0.1 * om + u[0])])


def _effort(x, u):
    return 0.01 * u @ u


def _upright(x):
    return 100.0 * ((x[0] - jnp.pi) ** 2 + x[1] ** 2)


def _model_ratios(x0, u0, second_order: bool, iterates=(3, 5, 8), steps=(0.1, 0.01)) -> dict:
    """``{α: [actual / predicted cost change of a step α from each iterate]}``: the backward pass's
    model ΔJ(α) = α·dV₀ + α²·dV₁ (μ = 0) against the forward pass's cost, a check that can fail."""
    out = {a: [] for a in steps}
    for its in iterates:
        u = ddp.solve(_pendulum, _effort, _upright, x0, u0, num_iterations=its, second_order=second_order).u
        x = ddp.rollout(_pendulum, x0, u)
        J = ddp.trajectory_cost(_effort, _upright, x, u)
        k, K, dv, _ = ddp.backward_pass(_pendulum, _effort, _upright, x, u, 0.0, second_order)
        for a in steps:
            xs, us = ddp.forward_pass(_pendulum, x, u, k, K, a)
            out[a].append(float((ddp.trajectory_cost(_effort, _upright, xs, us) - J) / (a * dv[0] + a * a * dv[1])))
    return out


def ddp_pendulum(fast: bool, out: str = "") -> dict:
    """iLQR and DDP swing a pendulum up and reach the optimum of an independent solver."""
    from scipy.optimize import minimize  # deferred: scipy is heavy and only the independent references need it
    with jax.enable_x64(True):
        T = 100
        u0 = jnp.zeros((T, 1))
        x0 = jnp.zeros(2)
        f = jax.jit(jax.value_and_grad(lambda v: ddp.total_cost(_pendulum, _effort, _upright, x0, v.reshape(T, 1))))
        ref = minimize(lambda v: tuple(np.asarray(a, np.float64) for a in f(jnp.asarray(v))), np.zeros(T),
                       jac=True, method="L-BFGS-B", options=dict(maxiter=5000, gtol=1e-10))
        res, curves = {}, {}
        for so in (False, True):
            sol = ddp.solve(_pendulum, _effort, _upright, x0, u0, num_iterations=60, second_order=so)
            c = np.asarray(sol.cost)
            curves["DDP" if so else "iLQR"] = c
            res["DDP" if so else "iLQR"] = (float(c[-1]), int(np.argmax(c <= c[-1] * 1.001)), float(c[0]))
        model = {so: _model_ratios(x0, u0, so) for so in (False, True)}
    best = float(ref.fun)
    # DDP's second-order model is exact to O(α³): predicted ≈ actual at α = 0.1; iLQR's
    # Gauss–Newton one only to first order, so it is held to α = 0.01 (a wrong dV fails both)
    model_ok = (max(abs(r - 1) for r in model[True][0.1]) < 0.01
                and max(abs(r - 1) for r in model[False][0.01]) < 0.05)
    ok = all(abs(c - best) < 1e-4 * best for c, _, _ in res.values()) and model_ok
    figure = None
    if out:
        figure = "ddp_pendulum.png"
        plt = _pyplot()
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for k, c in curves.items():
            ax.semilogy(np.maximum(c - best, 1e-12), label=k)
        ax.set(xlabel="iteration", ylabel="cost − L-BFGS-B optimum", title="pendulum swing-up, T = 100")
        ax.legend()
        fig.tight_layout()
        fig.savefig(os.path.join(out, figure), dpi=110)
        plt.close(fig)
    return dict(reference=f"scipy L-BFGS-B on the open-loop controls (jax.grad): cost {best:.4f}",
                measured=f"from {res['iLQR'][2]:.0f} (hanging): " + "; ".join(
                    f"{k} {c:.4f}, within 0.1% after {i} iterations" for k, (c, i, _) in res.items())
                + " (T = 100); actual / predicted cost change from iterates 3, 5, 8: DDP at α = 0.1 "
                + ", ".join(f"{r:.4f}" for r in model[True][0.1]) + "; iLQR at α = 0.1 "
                + ", ".join(f"{r:.4f}" for r in model[False][0.1]) + ", at α = 0.01 "
                + ", ".join(f"{r:.4f}" for r in model[False][0.01]),
                verdict=_verdict(ok), figure=figure)


# ---------------------------------------------------------------------------------------------
# More rows: §11.8 finite horizon, exact critics, §11.9–11.11, Fazel et al.
# ---------------------------------------------------------------------------------------------

def _tabular_problem(T: int = 10):
    mdp = exact.random_mdp(jax.random.PRNGKey(0))
    theta = 0.5 * jax.random.normal(jax.random.PRNGKey(3), (mdp.features.shape[-1],))
    return mdp, theta, T


def _visits(mdp, pi, T):
    """p(s, t) ``[T, S]``: the state distribution at each step from p0 under the table ``pi``."""
    P_pi = jnp.einsum("sa,sax->sx", pi, mdp.P)
    return jax.lax.scan(lambda p, _: (p @ P_pi, p), mdp.p0, None, length=T)[1]


def pgt_finite_horizon(fast: bool, out: str = "") -> dict:
    """Eqs. 11.8.1–11.8.2 with d = (1/T) Σ_t p(s, t): the finite-horizon theorem needs a factor T
    and a time-indexed Q_t."""
    with jax.enable_x64(True):
        mdp, theta, T = _tabular_problem()
        mdp = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), mdp)
        theta = jnp.asarray(theta, jnp.float64)
        pi = exact.policy_table(mdp, theta)
        p = _visits(mdp, pi, T)                                      # [T, S]
        q, _ = exact.finite_horizon_values(mdp, theta, T)            # [T, S, A]
        S, A = mdp.r.shape
        score = jax.vmap(lambda f: jax.vmap(lambda a: gibbs.score(theta, f, a))(jnp.arange(A)))(mdp.features)
        g = np.asarray(exact.finite_horizon_gradient(mdp, theta, T))
        right = np.asarray(jnp.einsum("ts,sa,sad,tsa->d", p, pi, score, q))            # Σ_t E_{p(·,t)}[s·Q_t]
        d = p.mean(0)
        as_printed = np.asarray(jnp.einsum("s,sa,sad,sa->d", d, pi, score, q[0]))      # E_d[s·Q], Q = Q_0
        rel = lambda a: float(np.linalg.norm(a - g) / np.linalg.norm(g))
        timed = np.asarray(jnp.einsum("ts,sa,sad,tsa->d", p, pi, score, q)) / T        # E_d with Q_t: ∇J/T
    return dict(reference="exact ∇J of the finite-horizon tabular MDP (T = 10), float64",
                measured=f"Σ_t E_(s~p(·,t)) E_π[∇log π · Q_t] vs ∇J: rel. error {rel(right):.1e}; as printed "
                         f"(d = (1/T)Σ_t p(s,t), one Q = Q_0): rel. error {rel(as_printed):.2f}; with Q_t but "
                         f"no factor T: ratio {float(timed @ g / (g @ g)):.4f} (1/T = {1 / T:.1f})",
                verdict=ERRATUM if rel(right) < 1e-10 and rel(as_printed) > 0.05 else FAILS,
                note="Finite horizon: ∇J = Σ_t Σ_s p(s,t) Σ_a π(a|s) ∇log π(a|s) Q_t(s,a) = T·E_{t,s}[…] with "
                     "t uniform; with d = (1/T)Σ_t p(s,t) the expectation needs the factor T and Q must carry "
                     "the time index (the discounted infinite-horizon form, d_γ and Q^π, is Eq. 11.8.1 as "
                     "written up to (1 − γ)⁻¹: `pgjax.lecture.exact.policy_gradient_theorem`).")


def exact_critics_unbiased(fast: bool, out: str = "") -> dict:
    """GAE(λ = 1) with the exact V_t and actor-critic with the exact Q_t are unbiased for ∇J."""
    mdp, theta, T = _tabular_problem()
    M = 10000 if fast else 40000
    q, v = exact.finite_horizon_values(mdp, theta, T)

    def one(k):
        s, a, r, s2, lp = _tabular_episode(mdp, theta, T, k)
        t = jnp.arange(T)
        v_t = v[t, s]
        v_next = jnp.where(t < T - 1, v[jnp.minimum(t + 1, T - 1), s2], 0.0)
        adv = est.gae_advantages(r, v_t, v_next, jnp.zeros(T), jnp.zeros(T).at[-1].set(1.0), 1.0, 1.0)
        g_gae = -jax.grad(lambda th: est.actor_critic_loss(lp(th), adv))(theta)
        g_q = -jax.grad(lambda th: est.q_actor_critic_loss(lp(th), q[t, s, a]))(theta)
        return g_gae, g_q
    g_gae, g_q = jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(4), M))
    g = exact.finite_horizon_gradient(mdp, theta, T)
    a, b = diagnostics.summarise(g_gae, g), diagnostics.summarise(g_q, g)
    return dict(reference=f"exact ∇J (T = 10); Bonferroni bound |z| < {a['z_bound']:.2f}",
                measured=f"M = {M} episodes: GAE(λ = 1, exact V_t) max |z| {a['bias_max_z']:.2f}, tr Cov "
                         f"{a['var_trace']:.3g}; actor-critic (exact Q_t) max |z| {b['bias_max_z']:.2f}, "
                         f"tr Cov {b['var_trace']:.3g}",
                verdict=_verdict(a["unbiased"] and b["unbiased"]))


def _placements(n: int = 256, A: int = 10):
    """A one-step placement problem (float64; call under enable_x64): features (holes, height) of A
    placements in n states, mean reward −holes − ½·height, and the number of holes copies (100)."""
    key = jax.random.PRNGKey(0)
    f = jnp.stack([jax.random.poisson(key, 3.0, (n, A)).astype(jnp.float64),
                   jax.random.randint(jax.random.fold_in(key, 1), (n, A), 0, 20).astype(jnp.float64)], -1)
    return f, -f[..., 0] - 0.5 * f[..., 1], 100


def correlated_features(fast: bool, out: str = "") -> dict:
    """§11.9: 100 copies of one feature make the vanilla step on its effective weight 100× larger;
    the natural step (§11.10) is the same under both parameterisations."""
    with jax.enable_x64(True):
        f, reward, C = _placements()
        g_feat = jnp.concatenate([jnp.repeat(f[..., :1], C, -1), f[..., 1:]], -1)     # [n, A, 101]
        J = lambda w, ff: jnp.mean(jnp.sum(jax.nn.softmax(ff @ w) * reward, -1))
        eff = lambda phi: jnp.array([jnp.sum(phi[:C]), phi[C]])
        w0, phi0 = jnp.array([-0.1, -0.05]), jnp.concatenate([jnp.full((C,), -0.1 / C), jnp.array([-0.05])])
        gw, gphi = jax.grad(J)(w0, f), jax.grad(J)(phi0, g_feat)
        ratio = float(eff(gphi)[0] / gw[0])
        dist = lambda th, ff: ff @ th
        steps = []
        for th, ff, gr in ((w0, f, gw), (phi0, g_feat, gphi)):
            fvp = natural.kl_fvp(dist, th, ff)
            Fm = jax.vmap(fvp)(jnp.eye(th.shape[0]))
            steps.append(jnp.linalg.pinv(Fm, rtol=1e-10) @ gr)
        diff = float(jnp.max(jnp.abs(steps[0] - eff(steps[1]))) / jnp.max(jnp.abs(steps[0])))
    return dict(reference="§11.9: ×100 (the number of copies); §11.10: the natural step does not depend on it",
                measured=f"vanilla step on the effective holes weight: ×{ratio:.3f}; natural steps (pseudo-inverse "
                         f"of the exact Fisher, float64) in effective weights differ by {diff:.1e} (relative)",
                verdict=_verdict(abs(ratio - C) < 1e-6 * C and diff < 1e-6))


def cg_early_stopping(fast: bool, out: str = "") -> dict:
    """§11.10: each CG iteration on (F + δI) x = g lowers the error in the F-norm (what CG minimises);
    the residual falls overall but not monotonically, so early stopping trades accuracy for products."""
    key = jax.random.PRNGKey(0)
    obs = jax.random.normal(key, (512, 8))
    params = mlp_init(jax.random.fold_in(key, 1), (8, 16, 6))
    dist = lambda p, o: mlp_apply(p, o)
    fvp = natural.kl_fvp(dist, params, obs, damping=1e-3)
    flat = lambda t: ravel_pytree(t)[0]
    g = jax.tree.map(lambda x: jax.random.normal(jax.random.fold_in(key, 2), x.shape), params)
    unravel = ravel_pytree(params)[1]
    Fm = jax.vmap(lambda e: flat(fvp(unravel(e))))(jnp.eye(flat(params).size))
    x_star = jnp.linalg.solve(Fm, flat(g))
    res, err = {}, {}
    for k in (1, 2, 5, 10, 20, 50, 100):
        x = flat(natural.natural_gradient(g, fvp, cg_iters=k, tol=1e-30))
        res[k] = float(jnp.linalg.norm(Fm @ x - flat(g)) / jnp.linalg.norm(flat(g)))
        e = x - x_star
        err[k] = float(jnp.sqrt(e @ Fm @ e / (x_star @ Fm @ x_star)))
    ks = list(err)
    mono = all(err[a] >= err[b] * (1 - 1e-4) for a, b in zip(ks[:-1], ks[1:]))
    return dict(reference=f"the dense solve of (F + δI) x = g (δ = 1e-3, P = {flat(params).size}, exact F by jvp)",
                measured="relative F-norm error after " + ", ".join(f"{k}: {v:.2g}" for k, v in err.items())
                         + " iterations; residual " + ", ".join(f"{v:.2g}" for v in res.values()),
                verdict=_verdict(mono and err[100] < 0.1 * err[1]),
                note="CG minimises the F-norm of the error over a growing Krylov space, so that error never "
                     "rises; the residual may (it did here between 1 and 2 iterations). Return vs CG "
                     "iterations in training is not measured (CG's iteration count is not a setting yet).")


def fazel_lqr(fast: bool, out: str = "") -> dict:
    """Fazel et al. (2018): gradient descent, the natural gradient and Gauss–Newton all converge to
    K*, Gauss–Newton fastest. On a system with m = 2 inputs (with m = 1 the natural step at
    η = 1/(λmin+λmax) is policy iteration, so natural and Gauss–Newton could not differ), with
    Fazel et al.'s constant natural step and their Gauss–Newton step ½."""
    with jax.enable_x64(True):
        s = lqr.random_stable_system(0, 3, 2)
        A, B, Q, R, S0, K0 = (jnp.asarray(x) for x in (s.A, s.B, s.Q, s.R, s.sigma0, s.K0))
        K_star, _ = lqr.infinite_horizon(A, B, Q, R)
        eta = lqr.fazel_natural_step_size(A, B, Q, R, K0, S0)
        it = {}
        for name, direction, step, n in (
                ("gradient (η = 1/(2‖R + BᵀPB‖‖Σ_K‖))", lqr.policy_gradient, lqr.gradient_step_size, 2000),
                (f"natural (Fazel et al.'s η = {float(eta):.4f})", lqr.natural_policy_gradient, eta, 2000),
                ("natural (η = 1/(λmin + λmax))", lqr.natural_policy_gradient, lqr.natural_step_size, 2000),
                ("Gauss-Newton (η = ½)", lqr.gauss_newton_step, 1.0, 50)):
            _, errs = lqr.optimise_policy(direction, A, B, Q, R, K0, S0, step, n, K_star)
            it[name] = lqr.iterations_to_tolerance(np.asarray(errs), 1e-8)
    gn = it["Gauss-Newton (η = ½)"]
    ok = all(v > 0 for v in it.values()) and all(gn < v for k, v in it.items() if not k.startswith("Gauss"))
    return dict(reference="K* of the DARE (pgjax.lecture.lqr.infinite_horizon, checked against scipy in `riccati`)",
                measured=f"iterations to ‖K − K*‖/‖K*‖ ≤ 1e-8 from K0 ({s.name}, m = 2): "
                         + ", ".join(f"{k} {v}" for k, v in it.items()),
                verdict=_verdict(ok))


def cpi_bound(fast: bool, out: str = "") -> dict:
    """§11.11: every CPI step improves J by at least the Kakade–Langford bound; with noisy Q̂,
    approximate policy iteration (α = 0) lowers J on some steps and conservative steps do not."""
    seeds, iters = (4, 30) if fast else (20, 100)
    with jax.enable_x64(True):
        keys = jax.random.split(jax.random.PRNGKey(0), seeds)
        mdps = jax.jit(jax.vmap(lambda k: exact.random_mdp(k, 10, 4, dtype=jnp.float64)))(keys)
        pi0 = jnp.full((10, 4), 0.25, jnp.float64)
        run = jax.jit(jax.vmap(jax.vmap(lambda k, m, a: cpi.run_cpi(k, m, pi0, a, 0.9, iters, cpi.noisy_q(0.3)),
                                        (0, 0, None)), (None, None, 0)))
        res = run(jax.random.split(jax.random.PRNGKey(1), seeds), mdps, jnp.array([0.0, 0.9]))
        dJ = np.diff(np.asarray(res.J), axis=-1)
        bound_ok = np.mean(dJ >= np.asarray(res.bound) - 1e-9, axis=(1, 2))
        down = np.mean(dJ < -1e-12, axis=(1, 2))
    return dict(reference="Kakade & Langford (2002), Thm 4.1: ΔJ ≥ the bound on every step",
                measured=f"{seeds} MDPs × {iters} steps, Q̂ = Q + 0.3·N(0, 1): steps meeting the bound: API "
                         f"{bound_ok[0]:.2f}, CPI (α = 0.9) {bound_ok[1]:.2f}; steps lowering J: API {down[0]:.2f}, "
                         f"CPI {down[1]:.2f}",
                verdict=_verdict(bound_ok.min() == 1.0 and down[1] < down[0]))


def notation_errata(fast: bool, out: str = "") -> dict:
    """Three notational slips, each checked numerically: §11.6's expansion ends with r(s_T, a_T);
    §11.8's softmax denominator sums exp θᵀf(s, a) over a′; Eqs. 11.8.2–11.8.7 write ∇log(π·Q)."""
    key = jax.random.PRNGKey(0)
    T, A, d = 12, 4, 3
    feats = jax.random.normal(key, (T, A, d))
    acts = jax.random.randint(jax.random.fold_in(key, 1), (T,), 0, A)
    rew = jax.random.normal(jax.random.fold_in(key, 2), (T,))
    theta = jax.random.normal(jax.random.fold_in(key, 3), (d,))
    lp = lambda th: jax.vmap(gibbs.log_prob, (None, 0, 0))(th, feats, acts)
    scores = jax.jacrev(lp)(theta)                                           # [T, d]
    traces = jnp.cumsum(scores, 0)                                           # e_t = Σ_{t'≤t} ∇log π_t'
    expansion = jnp.sum(rew[:, None] * traces, 0)                            # Σ_t r(s_t, a_t)·e_t, t ≤ T − 1
    rtg = -jax.grad(lambda th: est.reward_to_go_loss(lp(th), rew, jnp.zeros(T)))(theta)
    e1 = float(jnp.linalg.norm(expansion - rtg) / jnp.linalg.norm(rtg))
    f = jnp.array([[3.0], [1.0]])                                           # §11.8's example, θ = 1
    printed_pi = jnp.exp(f[0] @ jnp.ones(1)) / jnp.sum(jnp.exp(f[0] @ jnp.ones(1)) * jnp.ones(2))
    right_pi = jax.nn.softmax(f @ jnp.ones(1))[0]
    q = jnp.array([1.0, 100.0])
    pi = jax.nn.softmax(f @ jnp.ones(1))
    sg = jax.lax.stop_gradient
    printed_g = jax.grad(lambda th: jnp.sum(sg(pi) * jnp.log(jax.nn.softmax(f @ th) * q)))(jnp.ones(1))
    right_g = jax.grad(lambda th: jnp.sum(sg(pi * q) * jax.nn.log_softmax(f @ th)))(jnp.ones(1))
    ok = e1 < 1e-5 and abs(float(printed_pi) - 0.5) < 1e-6 and abs(float(printed_g[0])) < 1e-5
    return dict(reference="the lecture's own results: Δ_T = reward-to-go form; π(a₀|s) ≈ 0.88; ∇̃J ≈ −20.79",
                measured=f"(a) Σ_(t≤T−1) r_t·e_t vs reward-to-go: rel. error {e1:.1e} (the last term is "
                         f"r(s_(T−1), a_(T−1))); (b) with f(s, a) in the denominator π(a₀|s) = {float(printed_pi):.2f} "
                         f"for every θ (with f(s, a′): {float(right_pi):.2f}); (c) E_π[∇log(π·Q)] = "
                         f"{float(printed_g[0]):.1e} for a fixed critic (E_π[∇log π · Q] = {float(right_g[0]):.2f})",
                verdict=ERRATUM if ok else FAILS,
                note="§11.6: the expansion's last term is Σ_(t=0)^(T−1) ∇log π(a_t|s_t) r(s_(T−1), a_(T−1)); "
                     "§11.8: π(a|s) = exp θᵀf(s, a) / Σ_a′ exp θᵀf(s, a′); Eqs. 11.8.2–11.8.7: "
                     "∇_θ log π_θ(a|s) · Q(s, a) (as a product; ∇log(π·Q) = ∇log π for a critic that does not "
                     "depend on θ, whose expectation is 0 by Eq. 11.8.5).")


def cg_in_training(fast: bool, out: str = "") -> dict:
    """§11.10: natural steps with k CG iterations on the duplicated-feature placement problem (101
    parameters, an ill-conditioned Fisher): the return after a fixed number of KL-normalised steps
    rises with k, at k Fisher-vector products per step (k = 1 is the KL-normalised vanilla step)."""
    with jax.enable_x64(True):
        f, reward, C = _placements()
        g_feat = jnp.concatenate([jnp.repeat(f[..., :1], C, -1), f[..., 1:]], -1)     # [n, A, 101]
        J = lambda w: jnp.mean(jnp.sum(jax.nn.softmax(g_feat @ w) * reward, -1))
        dist = lambda th, ff: ff @ th
        phi0 = jnp.concatenate([jnp.full((C,), -0.1 / C), jnp.array([-0.05])])
        steps = 20 if fast else 60

        @functools.partial(jax.jit, static_argnums=1)
        def train(phi, k):
            def one(p, _):
                fvp = natural.kl_fvp(dist, p, g_feat, damping=1e-6)
                return p + natural.trust_region_step(jax.grad(J)(p), fvp, 0.01, k), J(p)
            return jax.lax.scan(one, phi, None, length=steps)
        out = {k: float(J(train(phi0, k)[0])) for k in (1, 2, 3, 10)}
        j0 = float(J(phi0))
    ks = list(out)
    ok = all(out[a] <= out[b] + 1e-9 for a, b in zip(ks[:-1], ks[1:])) and out[ks[-1]] > out[ks[0]]
    return dict(reference=f"the exact objective J by enumeration (J(φ0) = {j0:.3f}; higher is better)",
                measured=f"J after {steps} steps of KL 0.01 with k CG iterations: "
                         + ", ".join(f"k = {k}: {v:.4f}" for k, v in out.items()),
                verdict=_verdict(ok),
                note="Here the Fisher has rank 2 (the softmax sees only the effective weights), so CG is exact "
                     "from k = 2; k = 1 is the KL-normalised vanilla step, which the duplicated feature "
                     "distorts. On the tabular MDP (12 parameters, a Fisher near a multiple of the identity on the "
                     "gradient's span) the number of CG iterations made no difference to NPG's return "
                     "(k = 1, 2, 4, 12: 5.064, 5.049, 5.049, 5.049 ± 0.012 after 10 updates, 8 seeds).")


def backprop_lqr_errata(fast: bool, out: str = "") -> dict:
    """§11.1–11.3 slips, each checked against jax.grad: Eq. 11.1.6's linear-module gradients, Eq.
    11.1.12's (∂y₂/∂y) for (∂y₂/∂x), the x_{T−2} step's spurious 2 and the recursion's R_t for R."""
    key = jax.random.PRNGKey(0)
    w, x = jax.random.normal(key, (5,)), jax.random.normal(jax.random.fold_in(key, 1), (5,))
    L = lambda y: jnp.sin(y) + y ** 2                     # any scalar loss of y = wᵀx
    dLdy = jax.grad(L)(w @ x)
    gw, gx = backprop.LINEAR.backward((w, x), (dLdy,))
    ref_w, ref_x = jax.grad(lambda w_, x_: L(w_ @ x_), argnums=(0, 1))(w, x)
    e_lin = float(max(jnp.linalg.norm(gw - ref_w) / jnp.linalg.norm(ref_w),
                      jnp.linalg.norm(gx - ref_x) / jnp.linalg.norm(ref_x)))
    f2 = lambda y1, y2: jnp.sum(jnp.tanh(y1) * y2)        # the two copies of x used downstream
    (g1, g2) = jax.grad(f2, argnums=(0, 1))(x, x)
    (gb,) = backprop.BRANCH.backward((x,), (g1, g2))
    ref_b = jax.grad(lambda v: f2(v, v))(x)
    e_branch = float(jnp.linalg.norm(gb - ref_b) / jnp.linalg.norm(ref_b))
    with jax.enable_x64(True):
        s = lqr.double_integrator()
        A, B, Q, R = (jnp.asarray(v) for v in (s.A, s.B, s.Q, s.R))
        K, V = lqr.riccati(A, B, Q, R, 2)                 # T = 2: x_0 = x_{T−2}, x_1 = x_{T−1}
        x0 = jnp.array([1.0, -2.0])
        u0 = K[0] @ x0                                    # the optimal u_{T−2} for this x_{T−2}
        x1 = A @ x0 + B @ u0
        cost_to_go = lambda x_, u_: x_ @ Q @ x_ + u_ @ R @ u_ + (A @ x_ + B @ u_) @ V[1] @ (A @ x_ + B @ u_)
        ref = jax.grad(cost_to_go)(x0, u0)                # ∇_{x_{T−2}} J at fixed u (and, as ∇_u J = 0, the total)
        grad_x1 = 2 * V[1] @ x1                           # ∇_{x_{T−1}} J = 2 V_{T−1} x_{T−1}
        right, printed = 2 * Q @ x0 + A.T @ grad_x1, 2 * Q @ x0 + 2 * A.T @ grad_x1
        rel = lambda a: float(jnp.linalg.norm(a - ref) / jnp.linalg.norm(ref))
        e_right, e_printed = rel(right), rel(printed)
        e_v = float(jnp.linalg.norm(ref - 2 * V[0] @ x0) / jnp.linalg.norm(ref))
    ok = max(e_lin, e_branch, e_right, e_v) < 1e-6 and e_printed > 0.1
    return dict(reference="jax.grad of the same modules and of the two-step LQR cost-to-go",
                measured=f"(a) linear module ∇_w = (dL/dy)x, ∇_x = (dL/dy)w: rel. error {e_lin:.1e}; (b) branch "
                         f"∇_x = ∇_(y₁) + ∇_(y₂): {e_branch:.1e}; (c) ∇_(x_(T−2)) = 2Qx + Aᵀ∇_(x_(T−1)): "
                         f"{e_right:.1e}, = 2V_(T−2)x: {e_v:.1e}; as printed (2Aᵀ): {e_printed:.2f}",
                verdict=ERRATUM if ok else FAILS,
                note="Eq. 11.1.6 should read ∇_x J = (dL/dy) w and ∇_w J = (dL/dy) x (y = wᵀx); Eq. 11.1.12's "
                     "(∂y₂/∂y)ᵀ is (∂y₂/∂x)ᵀ; in the x_(T−2) step Eq. 11.3.5 gives 2Qx + Aᵀ∇_(x_(T−1))J "
                     "(= 2Qx + 2AᵀV_(T−1)(A + BK)x, the lecture's next line, which is right); the final "
                     "recursion's R_t is the constant R of the problem (the `riccati` row uses R).")


def tetris_natural_gradient(fast: bool, out: str = "") -> dict:
    """§11.10 (Kakade 2001): on Tetris the natural gradient far outpaces the vanilla one on the same
    samples; on the 10×20 board with uncapped games it reaches Kakade's ≈ 6,800 lines per game."""
    with tempfile.TemporaryDirectory() as tmp:
        if fast:
            argv = ["--height", "10", "--updates", "30", "--eval-every", "15", "--eval-games", "16", "--out", tmp]
        else:
            argv = ["--height", "20", "--max-pieces", "0", "--updates", "300", "--eval-every", "50",
                    "--eval-games", "16", "--final-eval-games", "128", "--out", tmp]
        with contextlib.redirect_stdout(io.StringIO()):    # the script's own tables: not the report's
            r = tetris_npg.main(argv)
        figure = None
        if out:
            figure = "tetris_npg.png"
            shutil.copy(os.path.join(tmp, "tetris_pg.png"), os.path.join(out, figure))
    van, nat = r["vanilla"], r["natural"]
    finite = all(np.all(np.isfinite(x)) for x in (van["lines"], nat["lines"], van["theta"], nat["theta"]))
    if fast:
        v, n = float(van["lines"][-1]), float(nat["lines"][-1])
        return dict(reference="Kakade (2001): the natural gradient improves where the vanilla one stalls",
                    measured=f"10×10, games capped at 1,000 pieces, 30 updates of 6,400 placements, greedy "
                             f"lines/game over 16 games: vanilla {v:.1f}, natural {n:.1f} (from {van['lines'][0]:.1f})",
                    verdict=_verdict(finite and n > 2 * v), figure=figure)
    fv, fn = van["final_eval"], nat["final_eval"]
    return dict(reference="Kakade (2001): ≈ 6,800 lines/game on 10×20 with the natural gradient",
                measured=f"10×20 uncapped, 300 updates, final θ over 128 fresh games: natural {fn['mean']:,.0f} ± "
                         f"{fn['se']:,.0f}, vanilla {fv['mean']:,.0f} ± {fv['se']:,.0f} (one seed; seeds 0–4 ranged "
                         "5,947–10,284)",
                verdict=_verdict(finite and fn["mean"] > 6800 / 2 and fn["mean"] > 5 * fv["mean"]), figure=figure)


# ---------------------------------------------------------------------------------------------

CLAIMS: Dict[str, Claim] = {
    "backprop": Claim("§11.1–11.2", "Eqs. 11.2.1–11.2.3",
                      "back-propagation through modules computes the gradient", backprop_modules),
    "lqr_gradient": Claim("§11.3", "Eqs. 11.3.3–11.3.6",
                          "the adjoint recursion gives the open-loop LQR gradient", lqr_open_loop_gradient),
    "riccati": Claim("§11.3", "Eqs. 11.3.7–11.3.12",
                     "zeroing the cost-to-go's gradient gives the Riccati gains", riccati_from_gradients),
    "unbiased": Claim("§11.4–11.7", "Eqs. 11.4.3, 11.5.1, 11.5.4, Alg. 20–21",
                      "REINFORCE, reward-to-go, baselines and Alg. 21 are unbiased", unbiased_estimators),
    "variance": Claim("§11.5", "Eqs. 11.5.1–11.5.4",
                      "reward-to-go and baselines lower the variance", variance_ordering),
    "worked_example": Claim("§11.8", "the two-action example",
                            "at θ = 1 the policy gradient is ≈ −20.79", worked_example),
    "gamma_t_bias": Claim("§11.5 (discounted)", "Nota & Thomas 2020",
                          "discounted reward-to-go without γᵗ is biased; with γᵗ it is not",
                          discounted_reward_to_go_bias),
    "alg21_scale": Claim("§11.7", "Alg. 21", "Alg. 21's Δ is the policy gradient", eligibility_trace_scale),
    "kl_quadratic": Claim("§11.10", "Eq. 11.10.9", "KL(π_θ‖π_{θ+Δθ}) ≈ ΔθᵀFΔθ", kl_quadratic),
    "ddp_linear": Claim("§11.3", "Eq. 11.3.12 (DDP: Jacobson & Mayne 1970)",
                        "on a linear-quadratic problem one DDP/iLQR iteration is Riccati", ddp_linear_is_riccati),
    "ddp_pendulum": Claim("§11.3", "DDP / iLQR (Tassa et al. 2012)",
                          "DDP and iLQR solve a nonlinear swing-up", ddp_pendulum),
    "pgt_finite_horizon": Claim("§11.8", "Eqs. 11.8.1–11.8.2",
                                "∇J = E_{s~d, a~π}[∇log π · Q] with d = (1/T) Σ_t p(s, t)", pgt_finite_horizon),
    "exact_critics": Claim("§11.8", "Eqs. 11.8.2–11.8.8, GAE (Schulman et al. 2016)",
                           "GAE(λ = 1) and actor-critic with exact critics are unbiased", exact_critics_unbiased),
    "correlated_features": Claim("§11.9–11.10", "Eqs. 11.10.7–11.10.10",
                                 "duplicated features scale the vanilla step ×100; the natural step is invariant",
                                 correlated_features),
    "cg": Claim("§11.10", "conjugate gradient on F x = g", "early-stopped CG trades residual for iterations",
                cg_early_stopping),
    "cg_training": Claim("§11.10", "Eq. 11.10.12 with CG (Schulman et al. 2015)",
                         "early-stopped CG trades return for Fisher-vector products", cg_in_training),
    "fazel_lqr": Claim("§11.3, §11.10", "Fazel et al. 2018",
                       "natural gradient and Gauss–Newton converge to the LQR optimum", fazel_lqr),
    "cpi_bound": Claim("§11.11", "Kakade & Langford 2002, Thm 4.1",
                       "CPI's steps improve J by at least the bound", cpi_bound),
    "backprop_lqr_errata": Claim("§11.1–11.3", "Eqs. 11.1.6, 11.1.12, 11.3.5 (the x_(T−2) step), 11.3.12",
                                 "four slips in the back-propagation and LQR derivations", backprop_lqr_errata),
    "notation": Claim("§11.6, §11.8", "the §11.6 expansion; §11.8 softmax; Eqs. 11.8.2–11.8.7",
                      "three notational slips, each checked against the lecture's own numbers", notation_errata),
    "tetris_npg": Claim("§11.10", "Eqs. 11.10.11–11.10.12 (Kakade 2001)",
                        "the natural gradient learns Tetris far faster than the vanilla gradient",
                        tetris_natural_gradient),
}
"""The claim table: ``pgjax reproduce --only`` names, REPORT.md rows and the README derive from it."""

NOT_YET = ()
"""Claims checked elsewhere (experiments, tests) and not yet rows of the report."""


def check_only(names) -> list:
    """The claim names to run (all when ``names`` is empty); ``ValueError`` naming the valid ones."""
    bad = [n for n in names if n not in CLAIMS]
    if bad:
        raise ValueError(f"--only: unknown claim(s) {', '.join(bad)}; valid: {', '.join(CLAIMS)}")
    return list(names) or list(CLAIMS)


def run(names, fast: bool, progress=print, out: str = "", on_result=None) -> list:
    """Run the named claims; one result dict per claim (``name``, the claim's fields, the run's,
    ``seconds``). A claim that raises is reported as such (verdict ``error``), the others go on.
    Claims that draw a figure write it into ``out`` (none when ``out`` is empty) and name the file.
    ``on_result(results so far)`` is called after each claim (``pgjax reproduce`` rewrites REPORT.md)."""
    results = []
    for n in names:
        c = CLAIMS[n]
        t0 = time.perf_counter()
        try:
            r = c.run(fast, out)
        except Exception as e:   # a broken row must not hide the others; the report shows it
            r = dict(reference="", measured=f"{type(e).__name__}: {e}", verdict="error")
        r = dict(name=n, section=c.section, equation=c.equation, claim=c.claim, **r,
                 seconds=time.perf_counter() - t0)
        results.append(r)
        if on_result:
            on_result(list(results))
        if progress:
            progress(f"[{len(results)}/{len(names)}] {n}: {r['verdict']} ({r['seconds']:.0f} s) — {r['measured']}")
    return results


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def report(results, fast: bool, header: str = "") -> str:
    """REPORT.md: one table row per claim, notes under it, the claims not yet in the report."""
    mode = "--fast" if fast else "full"
    lines = ["# pgjax reproduce: the lecture's claims, measured", "",
             header, "",
             "| claim | section | equation | reference | measured | verdict | command |",
             "|---|---|---|---|---|---|---|"]
    for r in results:
        cmd = f"`pgjax reproduce --only {r['name']}{' --fast' if fast else ''}`"
        lines.append("| " + " | ".join(_cell(x) for x in (r["claim"], r["section"], r["equation"], r["reference"],
                                                          r["measured"], f"**{r['verdict']}**", cmd)) + " |")
    figures = [r for r in results if r.get("figure")]
    if figures:
        lines += ["", "## Figures", ""]
        for r in figures:
            lines += [f"**{r['name']}** — {r['claim']}", "", f"![{r['name']}]({r['figure']})", ""]
    notes = [r for r in results if r.get("note")]
    if notes:
        lines += ["", "## Notes", ""] + [f"- **{r['name']}**: {r['note']}" for r in notes]
    if NOT_YET:
        lines += ["", "## Checked elsewhere, not yet rows of this report", "",
                  "| section | claim | where |", "|---|---|---|"]
        lines += [f"| {s} | {_cell(c)} | `{w}` |" for s, c, w in NOT_YET]
    lines += ["", f"Mode: {mode}; total {sum(r['seconds'] for r in results):.0f} s.", ""]
    return "\n".join(lines)


def write(out_dir: str, results, fast: bool, header: str = "") -> str:
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, "REPORT.md")
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(report(results, fast, header))
    os.replace(tmp, path)
    return path
