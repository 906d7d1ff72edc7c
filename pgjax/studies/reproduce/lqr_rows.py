"""Rows for §11.1–11.3 and Fazel et al.: back-propagation, the LQR gradient, Riccati, DDP and iLQR,
policy optimisation on LQR."""
from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from pgjax.core.networks import mlp_init
from pgjax.lecture import backprop, ddp, lqr
from pgjax.studies.reproduce.common import _pyplot, _verdict


def _g(x: float) -> str:
    """A constant as the text shows it: ``1e-8``, not ``1e-08``."""
    return f"{x:g}".replace("e-0", "e-")


def backprop_modules(fast: bool, out: str = "") -> dict:
    """The module sweep of Eqs. 11.2.1–11.2.3 (``pgjax.lecture.backprop.mlp_loss_and_grad``) vs ``jax.grad``."""
    errs, sizes = [], (4, 16, 16, 3)
    for seed in range(5 if fast else 50):
        k1, k2, k3 = jax.random.split(jax.random.PRNGKey(seed), 3)
        params = mlp_init(k1, sizes)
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
    return dict(reference=f"jax.grad of the same {len(sizes) - 1}-layer ReLU network ({a.dtype})",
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
    return dict(reference=f"jax.grad of the rollout cost; central differences (h = {_g(h)}), {g_adj.dtype}",
                measured=f"relative error {e_ad:.1e} vs jax.grad, {e_fd:.1e} vs differences (T = {T})",
                verdict=_verdict(e_ad < 1e-12 and e_fd < 1e-6))


def riccati_from_gradients(fast: bool, out: str = "") -> dict:
    """Gains from zeroing autodiff gradients of the cost-to-go equal the Riccati recursion; the
    recursion's fixed point is scipy's DARE solution."""
    import scipy.linalg as sla  # deferred: scipy is heavy and only the independent references need it
    with jax.enable_x64(True):
        errs, dare, T = [], [], 30
        systems = (lqr.double_integrator(), lqr.random_stable_system(0), lqr.random_stable_system(1))
        for sys_ in systems:
            A, B, Q, R = (jnp.asarray(v) for v in (sys_.A, sys_.B, sys_.Q, sys_.R))
            K_g, V_g = lqr.riccati_via_grad(A, B, Q, R, T)
            K_r, V_r = lqr.riccati(A, B, Q, R, T)
            errs.append(float(jnp.max(jnp.abs(K_g - K_r)) / jnp.max(jnp.abs(K_r))))
            _, P = lqr.infinite_horizon(A, B, Q, R)
            P_ref = sla.solve_discrete_are(*(np.asarray(v) for v in (A, B, Q, R)))
            dare.append(float(np.max(np.abs(np.asarray(P) - P_ref)) / np.max(np.abs(P_ref))))
    return dict(reference="the closed-form Riccati recursion (Eq. 11.3.12); scipy.linalg.solve_discrete_are",
                measured=f"gains max rel. error {max(errs):.1e} (T = {T}, {len(systems)} systems); "
                         f"fixed point vs DARE {max(dare):.1e}",
                verdict=_verdict(max(errs) < 1e-10 and max(dare) < 1e-8))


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


_ITERATES, _STEPS = (3, 5, 8), (0.1, 0.01)


def _model_ratios(x0, u0, second_order: bool, iterates=_ITERATES, steps=_STEPS) -> dict:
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
        T, near = 100, 1e-3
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
            res["DDP" if so else "iLQR"] = (float(c[-1]), int(np.argmax(c <= c[-1] * (1 + near))), float(c[0]))
        model = {so: _model_ratios(x0, u0, so) for so in (False, True)}
    best = float(ref.fun)
    # DDP's second-order model is exact to O(α³): predicted ≈ actual at α = 0.1; iLQR's
    # Gauss–Newton one only to first order, so it is held to α = 0.01 (a wrong dV fails both)
    big, small = _STEPS
    model_ok = (max(abs(r - 1) for r in model[True][big]) < 0.01
                and max(abs(r - 1) for r in model[False][small]) < 0.05)
    ok = all(abs(c - best) < 1e-4 * best for c, _, _ in res.values()) and model_ok
    figure = None
    if out:
        figure = "ddp_pendulum.png"
        plt = _pyplot()
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for k, c in curves.items():
            ax.semilogy(np.maximum(c - best, 1e-12), label=k)
        ax.set(xlabel="iteration", ylabel="cost − L-BFGS-B optimum", title=f"pendulum swing-up, T = {T}")
        ax.legend()
        fig.tight_layout()
        fig.savefig(os.path.join(out, figure), dpi=110)
        plt.close(fig)
    return dict(reference=f"scipy L-BFGS-B on the open-loop controls (jax.grad): cost {best:.4f}",
                measured=f"from {res['iLQR'][2]:.0f} (hanging): " + "; ".join(
                    f"{k} {c:.4f}, within {near:.1%} after {i} iterations" for k, (c, i, _) in res.items())
                + f" (T = {T}); actual / predicted cost change from iterates "
                + ", ".join(str(i) for i in _ITERATES) + f": DDP at α = {big:g} "
                + ", ".join(f"{r:.4f}" for r in model[True][big]) + f"; iLQR at α = {big:g} "
                + ", ".join(f"{r:.4f}" for r in model[False][big]) + f", at α = {small:g} "
                + ", ".join(f"{r:.4f}" for r in model[False][small]),
                verdict=_verdict(ok), figure=figure)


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
        it, tol = {}, 1e-8
        for name, direction, step, n in (
                ("gradient (η = 1/(2‖R + BᵀPB‖‖Σ_K‖))", lqr.policy_gradient, lqr.gradient_step_size, 2000),
                (f"natural (Fazel et al.'s η = {float(eta):.4f})", lqr.natural_policy_gradient, eta, 2000),
                ("natural (η = 1/(λmin + λmax))", lqr.natural_policy_gradient, lqr.natural_step_size, 2000),
                ("Gauss-Newton (η = ½)", lqr.gauss_newton_step, 1.0, 50)):
            _, errs = lqr.optimise_policy(direction, A, B, Q, R, K0, S0, step, n, K_star)
            it[name] = lqr.iterations_to_tolerance(np.asarray(errs), tol)
    gn = it["Gauss-Newton (η = ½)"]
    ok = all(v > 0 for v in it.values()) and all(gn < v for k, v in it.items() if not k.startswith("Gauss"))
    return dict(reference="K* of the DARE (pgjax.lecture.lqr.infinite_horizon, checked against scipy in `riccati`)",
                measured=f"iterations to ‖K − K*‖/‖K*‖ ≤ {_g(tol)} from K0 ({s.name}, m = {B.shape[1]}): "
                         + ", ".join(f"{k} {v}" for k, v in it.items()),
                verdict=_verdict(ok))

