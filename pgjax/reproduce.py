"""``pgjax reproduce``: one small named experiment per claim of the lecture, written to REPORT.md.

``CLAIMS`` is the table: each row names the lecture section and equation, states the claim in one
line, and runs (``run(fast) -> dict``) with pgjax's own functions (``pgjax.backprop``, ``pgjax.lqr``,
``pgjax.diagnostics`` over the method table, ``pgjax.natural``, ``pgjax.ddp``), returning the
reference value, the measured value with its uncertainty and a verdict: ``holds``, ``does not
hold`` or ``erratum`` (the lecture's statement is wrong as printed; the row says what is right).
``--fast`` uses fewer samples, never other code. Each row's command reproduces it alone.
"""
from __future__ import annotations

import functools
import math
import os
import time
from typing import Callable, Dict, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

HOLDS, FAILS, ERRATUM = "holds", "does not hold", "erratum"


class Claim(NamedTuple):
    """One row of the report: where in the lecture, what it says, and the experiment that checks it."""
    section: str
    equation: str
    claim: str
    run: Callable[[bool], dict]   # fast -> {"reference", "measured", "verdict"[, "figure", "note"]}


def _verdict(ok: bool) -> str:
    return HOLDS if ok else FAILS


# ---------------------------------------------------------------------------------------------
# §11.1–11.3: back-propagation, the LQR gradient, Riccati from gradients
# ---------------------------------------------------------------------------------------------

def backprop_modules(fast: bool) -> dict:
    """The module sweep of Eqs. 11.2.1–11.2.3 (``pgjax.backprop.mlp_loss_and_grad``) vs ``jax.grad``."""
    from pgjax import backprop
    from pgjax.networks import mlp_init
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


def lqr_open_loop_gradient(fast: bool) -> dict:
    """The adjoint (back-propagated) open-loop LQR gradient vs jax.grad and central differences."""
    from pgjax import lqr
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


def riccati_from_gradients(fast: bool) -> dict:
    """Gains from zeroing autodiff gradients of the cost-to-go equal the Riccati recursion; the
    recursion's fixed point is scipy's DARE solution."""
    import scipy.linalg as sla

    from pgjax import lqr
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
# §11.4–11.8: the estimators against the exact gradient (pgjax.diagnostics over the method table)
# ---------------------------------------------------------------------------------------------

def _rows(env, methods, ns, batches, **kw):
    from pgjax import diagnostics
    return {(diagnostics.label(r), r["N"]): r for r in diagnostics.diagnose(env, methods, ns, batches, **kw)}


MC = ("reinforce", "reward_to_go", "baseline", "time_baseline", "eligibility")


def unbiased_estimators(fast: bool) -> dict:
    """REINFORCE, reward-to-go, a learned-V baseline, the time baseline and Alg. 21 (×T) are
    unbiased for ∇J of the finite-horizon tabular MDP (γ = 1)."""
    M = 400 if fast else 2000
    rows = _rows("tabular", MC, (4,), M)
    z = {m: rows[m, 4]["bias_max_z"] for m in MC}
    bound = rows[MC[0], 4]["z_bound"]
    return dict(reference=f"exact ∇J (pgjax.exact, finite horizon T = 10); "
                          f"Bonferroni bound |z| < {bound:.2f} (α = 0.01)",
                measured="max |z| at N = 4, " + f"M = {M}: " + ", ".join(f"{m} {v:.2f}" for m, v in z.items()),
                verdict=_verdict(all(rows[m, 4]["unbiased"] for m in MC)))


def variance_ordering(fast: bool) -> dict:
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


def worked_example(fast: bool) -> dict:
    """§11.8's two-action example: at θ = 1 the gradient is ≈ −20.79."""
    from pgjax.envs import bandit_exact_gradient, make
    M = 2000 if fast else 20000
    r = _rows("two_action", ("reinforce",), (1,), M, policy_params=jnp.ones(1))["reinforce", 1]
    g = float(bandit_exact_gradient(make("two_action", episode_length=1).unwrapped, jnp.ones(1), 1, 1.0)[0])
    return dict(reference="the lecture's −20.79",
                measured=f"exact {g:.4f}; REINFORCE from {M} one-step episodes: bias |z| {r['bias_max_z']:.2f}, "
                         f"relative bias {r['bias_rel']:.3f} ± {math.sqrt(r['var_trace'] / M) / abs(g):.3f}",
                verdict=_verdict(abs(g + 20.79) < 0.01 and r["unbiased"]))


def discounted_reward_to_go_bias(fast: bool) -> dict:
    """With γ < 1 the common Σ_t ∇log π_t G_t is biased for ∇J_γ; weighting by γᵗ removes it."""
    M = 600 if fast else 3000
    rows = _rows("tabular", ("reward_to_go",), (8,), M, gamma=0.5)
    c, w = rows["reward_to_go", 8], rows["reward_to_go (γᵗ)", 8]
    return dict(reference="Nota & Thomas (2020): the common estimator is not the gradient of any objective",
                measured=f"γ = 0.5, N = 8, M = {M}: common max |z| {c['bias_max_z']:.1f}, relative bias "
                         f"{c['bias_rel']:.2f}; γᵗ-weighted max |z| {w['bias_max_z']:.2f} (bound {w['z_bound']:.2f})",
                verdict=_verdict(not c["unbiased"] and w["unbiased"]))


def eligibility_trace_scale(fast: bool) -> dict:
    """Alg. 21 as printed: its Δ estimates ∇J / T, not ∇J."""
    from pgjax import estimators as est
    from pgjax import exact
    from pgjax.policies import gibbs
    T, M = 10, (2000 if fast else 20000)
    mdp = exact.random_mdp(jax.random.PRNGKey(0))
    theta = jnp.zeros(mdp.features.shape[-1])
    S = mdp.p0.shape[0]

    def one(k):   # one episode of T steps from p0, sampled directly from the tables
        k0, k = jax.random.split(k)

        def step(s, kk):
            ka, ks = jax.random.split(kk)
            a = gibbs.sample(theta, mdp.features[s], ka)
            return jax.random.choice(ks, S, p=mdp.P[s, a]), (s, a, mdp.r[s, a])
        _, (s, a, r) = jax.lax.scan(step, jax.random.choice(k0, S, p=mdp.p0), jax.random.split(k, T))
        lp = lambda th: jax.vmap(lambda s_, a_: gibbs.log_prob(th, mdp.features[s_], a_))(s, a)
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

def kl_quadratic(fast: bool) -> dict:
    """KL(π_θ ‖ π_{θ+Δθ}) ≈ ½ΔθᵀFΔθ (the lecture's Eq. 11.10.9 omits the ½)."""
    from pgjax import natural
    key = jax.random.PRNGKey(0)
    feats = jax.random.normal(key, (64, 5, 6))
    theta = 0.5 * jax.random.normal(jax.random.fold_in(key, 1), (6,))
    d = jax.random.normal(jax.random.fold_in(key, 2), (6,))
    dist = lambda th, f: f @ th          # Gibbs logits θᵀf(s, a) of each state's 5 actions
    fvp = natural.kl_fvp(dist, theta, feats)
    ratios = []
    for eps in (1e-1, 1e-2):
        kl = natural.mean_kl(dist, theta, feats)(theta + eps * d)
        ratios.append(float(kl / (0.5 * eps ** 2 * d @ fvp(d))))
    return dict(reference="second-order expansion: KL ≈ ½ΔθᵀFΔθ (TRPO, App. C); the lecture writes ΔθᵀFΔθ",
                measured=f"KL / (½ΔθᵀFΔθ) = {ratios[0]:.4f} at ‖Δθ‖ ∝ 0.1, {ratios[1]:.5f} at 0.01",
                verdict=ERRATUM if abs(ratios[1] - 1) < 1e-2 and abs(ratios[1] - 1) < abs(ratios[0] - 1) else FAILS,
                note="With the lecture's ΔθᵀFΔθ the ratio would tend to ½; pgjax's trust-region steps use ½ΔθᵀFΔθ = ε.")


# ---------------------------------------------------------------------------------------------
# §11.3: DDP / iLQR as second-order back-propagation
# ---------------------------------------------------------------------------------------------

def _lin(A, B, x, u):
    return A @ x + B @ u


def _quad(x, u):
    return x @ x + u @ u


def _quad_final(x):
    return jnp.zeros(())


def ddp_linear_is_riccati(fast: bool) -> dict:
    """On a linear system with quadratic cost one iLQR (and DDP) iteration is the Riccati solution."""
    from pgjax import ddp, lqr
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


def ddp_pendulum(fast: bool) -> dict:
    """iLQR and DDP swing a pendulum up and reach the optimum of an independent solver."""
    from scipy.optimize import minimize

    from pgjax import ddp
    with jax.enable_x64(True):
        T = 100
        u0 = jnp.zeros((T, 1))
        x0 = jnp.zeros(2)
        f = jax.jit(jax.value_and_grad(lambda v: ddp.total_cost(_pendulum, _effort, _upright, x0, v.reshape(T, 1))))
        ref = minimize(lambda v: tuple(np.asarray(a, np.float64) for a in f(jnp.asarray(v))), np.zeros(T),
                       jac=True, method="L-BFGS-B", options=dict(maxiter=5000, gtol=1e-10))
        res = {}
        for so in (False, True):
            sol = ddp.solve(_pendulum, _effort, _upright, x0, u0, num_iterations=60, second_order=so)
            c = np.asarray(sol.cost)
            res["DDP" if so else "iLQR"] = (float(c[-1]), int(np.argmax(c <= c[-1] * 1.001)),
                                            bool(np.all(np.diff(c) <= 1e-12)), float(c[0]))
    best = float(ref.fun)
    ok = all(abs(c - best) < 1e-4 * best and mono for c, _, mono, _ in res.values())
    return dict(reference=f"scipy L-BFGS-B on the open-loop controls (jax.grad): cost {best:.4f}",
                measured=f"from {res['iLQR'][3]:.0f} (hanging): " + "; ".join(
                    f"{k} {c:.4f}, monotone {mono}, within 0.1% after {i} iterations"
                    for k, (c, i, mono, _) in res.items()) + " (T = 100)",
                verdict=_verdict(ok))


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
}
"""The claim table: ``pgjax reproduce --only`` names, REPORT.md rows and the README derive from it."""

NOT_YET = (
    ("§11.9", "the 100× vanilla step under duplicated features; the natural step's invariance",
     "python experiments/correlated_features.py"),
    ("§11.10", "CG early stopping: residual and return vs CG iterations", "python benchmarks/fisher.py"),
    ("§11.10", "NPG vs vanilla on Tetris (Kakade's ≈ 6,800 lines)", "python experiments/tetris_policy_gradient.py"),
    ("§11.11", "CPI vs approximate policy iteration; the Kakade–Langford bound", "python experiments/cpi.py"),
    ("§11.3", "Fazel et al.'s natural gradient and Gauss–Newton on LQR", "python experiments/lqr_riccati.py"),
    ("§11.8", "GAE(λ = 1) and actor-critic with the exact critic are unbiased",
     "pytest tests/test_estimators.py -k unbiased"),
)
"""Claims checked elsewhere (experiments, tests, BUILD_NOTES) and not yet rows of the report."""


def check_only(names) -> list:
    """The claim names to run (all when ``names`` is empty); ``ValueError`` naming the valid ones."""
    bad = [n for n in names if n not in CLAIMS]
    if bad:
        raise ValueError(f"--only: unknown claim(s) {', '.join(bad)}; valid: {', '.join(CLAIMS)}")
    return list(names) or list(CLAIMS)


def run(names, fast: bool, progress=print) -> list:
    """Run the named claims; one result dict per claim (``name``, the claim's fields, the run's,
    ``seconds``). A claim that raises is reported as such (verdict ``error``), the others go on."""
    out = []
    for n in names:
        c = CLAIMS[n]
        t0 = time.perf_counter()
        try:
            r = c.run(fast)
        except Exception as e:   # a broken row must not hide the others; the report shows it
            r = dict(reference="", measured=f"{type(e).__name__}: {e}", verdict="error")
        r = dict(name=n, section=c.section, equation=c.equation, claim=c.claim, **r,
                 seconds=time.perf_counter() - t0)
        out.append(r)
        if progress:
            progress(f"[{len(out)}/{len(names)}] {n}: {r['verdict']} ({r['seconds']:.0f} s) — {r['measured']}")
    return out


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
    notes = [r for r in results if r.get("note")]
    if notes:
        lines += ["", "## Notes", ""] + [f"- **{r['name']}**: {r['note']}" for r in notes]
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
