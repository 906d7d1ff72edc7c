"""Erratum rows: slips in the lecture's printed statements, each with two checks."""
from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np

from pgjax.core import estimators as est
from pgjax.core.policies import gibbs
from pgjax.lecture import backprop, exact, lqr
from pgjax.studies.reproduce.common import FAILS, ERRATUM, _tabular_problem, _visits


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

