"""§11.3 on LQR: Riccati from autodiff, open-loop policy search, exact policy gradients.

Prints, for the two documented systems of ``pgjax.lecture.lqr`` (double integrator, random stable 3×2):
  1. max errors of ``riccati_via_grad`` vs the closed-form recursion vs scipy's DARE;
  2. gradient descent on open-loop controls (adjoint gradients): iterations to a 1e-6 relative
     gap to the Riccati cost, plain GD and Nesterov momentum, with the Hessian's condition number;
  3. iterations of exact gradient descent, natural gradient (adaptive and Fazel et al.'s constant
     step) and Gauss–Newton (= policy iteration) to ‖K − K*‖/‖K*‖ ≤ 1e-8;
  4. the model-based gradient (jax.grad through rollouts of u = K x, x0 ~ N(0, Σ0)) vs the exact
     finite- and infinite-horizon gradients;
and saves ``lqr_convergence.png`` to ``--out``. Runs in float64 (``jax.enable_x64``).

    python experiments/lqr_riccati.py [--fast] [--out experiments/out]
"""
from __future__ import annotations

import argparse
import os
import time

import common
import jax
import jax.numpy as jnp
import numpy as np
import optax
import scipy.linalg as sla

from pgjax.lecture import lqr


def _first_below(values, tol):
    hit = np.flatnonzero(np.asarray(values) <= tol)
    return int(hit[0]) if hit.size else -1


def riccati_errors(systems, horizon):
    rows, out = [], {}
    for s in systems:
        A, B, Q, R = (jnp.asarray(x) for x in (s.A, s.B, s.Q, s.R))
        K_g, V_g = lqr.riccati_via_grad(A, B, Q, R, horizon)
        K_c, V_c = lqr.riccati(A, B, Q, R, horizon)
        P_scipy = sla.solve_discrete_are(s.A, s.B, s.Q, s.R)
        K_inf, P_inf = lqr.infinite_horizon(A, B, Q, R)
        K_g, V_g, K_c, V_c, P_inf = (np.asarray(x) for x in (K_g, V_g, K_c, V_c, P_inf))
        e = {"K_grad_vs_closed": float(np.max(np.abs(K_g - K_c))),
             "V_grad_vs_closed": float(np.max(np.abs(V_g - V_c))),
             "V0_grad_vs_scipy_dare": float(np.max(np.abs(V_g[0] - P_scipy))),
             "P_infinite_vs_scipy_dare": float(np.max(np.abs(P_inf - P_scipy)))}
        out[s.name] = e
        rows.append([s.name] + [f"{v:.1e}" for v in e.values()])
    common.print_table(f"1. Riccati via autodiff (horizon {horizon}) — max abs errors",
                       ["system", "K grad-closed", "V grad-closed", "V_0 grad-scipy", "P_inf-scipy"], rows)
    return out


def open_loop(systems, horizon, steps, momentum=True):
    rows, out, curves = [], {}, {}
    for s in systems:
        A, B, Q, R = (jnp.asarray(x) for x in (s.A, s.B, s.Q, s.R))
        problem = lqr.LQRProblem(A, B, Q, R, horizon)
        x0 = np.ones(A.shape[0])
        _, V = lqr.riccati(A, B, Q, R, horizon)
        J_star = float(x0 @ np.asarray(V[0]) @ x0)
        x0 = jnp.asarray(x0)
        h = np.linalg.eigvalsh(np.asarray(lqr.open_loop_hessian(problem)))
        res = {"condition_number": float(h[-1] / h[0])}
        methods = [("gd", None)]
        if momentum:
            methods.append(("nesterov", optax.sgd(1.0 / h[-1], momentum=0.9, nesterov=True)))
        for name, opt in methods:
            _, costs = lqr.optimise_open_loop(problem, x0, steps, opt)
            gap = (np.asarray(costs) - J_star) / J_star
            res[name] = _first_below(gap, 1e-6)
            res[name + "_final_gap"] = float(gap[-1])
            curves[(s.name, name)] = np.maximum(gap, 1e-17)
        out[s.name] = res
        nesterov_gap = res.get("nesterov_final_gap")
        rows.append([s.name, f"{res['condition_number']:.3g}", res["gd"],
                     f"{res['gd_final_gap']:.1e}", res.get("nesterov", "-"),
                     "-" if nesterov_gap is None else f"{nesterov_gap:.1e}"])
    common.print_table(f"2. Open-loop gradient descent, T = {horizon}, x0 = 1, {steps} steps "
                       "(iterations to relative gap ≤ 1e-6; -1 = not reached)",
                       ["system", "cond(∇²J)", "GD iters", "GD final gap", "Nesterov iters",
                        "Nesterov final gap"], rows)
    return out, curves


def policy_optimisation(systems, gd_iters, ng_iters, fazel=True):
    rows, out, curves = [], {}, {}
    for s in systems:
        A, B, Q, R, S0, K0 = (jnp.asarray(x) for x in s[1:])
        K_star, _ = lqr.infinite_horizon(A, B, Q, R)
        eta_f = lqr.fazel_natural_step_size(A, B, Q, R, K0, S0)
        res = {}
        methods = [("natural", lqr.natural_policy_gradient, lqr.natural_step_size, ng_iters),
                   ("gauss_newton", lqr.gauss_newton_step, 1.0, ng_iters)]
        if gd_iters:
            methods.insert(0, ("gradient", lqr.policy_gradient, lqr.gradient_step_size, gd_iters))
        if fazel:
            methods.insert(-1, ("natural_fazel_step", lqr.natural_policy_gradient, eta_f, 300))
        for name, direction, step, iters in methods:
            t = time.perf_counter()
            _, errs = lqr.optimise_policy(direction, A, B, Q, R, K0, S0, step, iters, K_star)
            errs = np.asarray(errs)
            res[name] = lqr.iterations_to_tolerance(errs, 1e-8)
            curves[(s.name, name)] = np.maximum(errs, 1e-17)
            print(f"  [{s.name}] {name}: {res[name]} iterations ({time.perf_counter() - t:.1f} s "
                  "incl. compile)", flush=True)
        out[s.name] = res
        rows.append([s.name, f"{float(lqr.policy_cost(A, B, Q, R, K0, S0)):.4g}",
                     f"{float(lqr.policy_cost(A, B, Q, R, K_star, S0)):.4g}", res.get("gradient", "-"),
                     res["natural"], res.get("natural_fazel_step", "-"), f"{float(eta_f):.3g}",
                     res["gauss_newton"]])
    common.print_table("3. Exact policy optimisation from K0 "
                       "(iterations to ‖K−K*‖/‖K*‖ ≤ 1e-8; -1 = not reached)",
                       ["system", "C(K0)", "C(K*)", "GD", "NG", "NG Fazel η", "Fazel η", "GN (=PI)"], rows)
    return out, curves


def model_based(systems, sample_counts, horizon):
    rows, out = [], {}
    for s in systems:
        A, B, Q, R, S0, K0 = (jnp.asarray(x) for x in s[1:])
        K_star, _ = lqr.infinite_horizon(A, B, Q, R)
        K = 0.5 * (K0 + K_star)
        problem = lqr.LQRProblem(A, B, Q, R, horizon)
        exact_T = lqr.finite_horizon_policy_gradient(problem, K, S0)
        exact_inf = lqr.policy_gradient(A, B, Q, R, K, S0)
        bias = float(jnp.linalg.norm(exact_T - exact_inf) / jnp.linalg.norm(exact_inf))
        for n in sample_counts:
            mean, se = lqr.rollout_policy_gradient(problem, K, S0, jax.random.PRNGKey(0), n)
            rel_T = float(jnp.linalg.norm(mean - exact_T) / jnp.linalg.norm(exact_T))
            z = float(jnp.max(jnp.abs(mean - exact_T) / se))
            out[(s.name, n)] = {"rel_err_vs_finite": rel_T, "max_z": z,
                                "finite_vs_infinite": bias}
            rows.append([s.name, n, f"{rel_T:.2e}", f"{z:.2f}", f"{bias:.1e}"])
    common.print_table(f"4. Model-based gradient: mean of jax.grad through {horizon}-step rollouts, "
                       "K = (K0+K*)/2",
                       ["system", "samples", "‖ĝ−∇C_T‖/‖∇C_T‖", "max |z|", "‖∇C_T−∇C‖/‖∇C‖"], rows)
    return out


def plot(ol_curves, pg_curves, path):
    plt = common.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    styles = {"gd": "-", "gradient": "-", "nesterov": "--", "natural": "--",
              "natural_fazel_step": ":", "gauss_newton": "-."}
    for (name, method), c in ol_curves.items():
        axes[0].semilogy(c, styles[method], label=f"{name}: {method}")
    axes[0].set(title="Open-loop GD on u (adjoint gradients)", xlabel="iteration",
                ylabel="(J − J*) / J*", xscale="symlog")
    for (name, method), c in pg_curves.items():
        axes[1].semilogy(c, styles[method], label=f"{name}: {method}")
    axes[1].set(title="Exact policy optimisation of u = Kx", xlabel="iteration",
                ylabel="‖K − K*‖ / ‖K*‖", xscale="symlog")
    for ax in axes:
        ax.axhline(1e-8 if ax is axes[1] else 1e-6, color="k", lw=0.5, ls=":")
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--fast", action="store_true", help="short runs (a few seconds)")
    parser.add_argument("--out", default=os.path.join("experiments", "out"))
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    print(common.hardware_line(common.hardware_record(measure_speed=not args.fast)), flush=True)
    systems = (lqr.double_integrator(), lqr.random_stable_system())
    t0 = time.perf_counter()
    with jax.enable_x64(True):
        results = {"riccati": riccati_errors(systems, horizon=200)}
        # --fast: fewer systems/methods/steps, with the shapes and arguments the tests use, so that a
        # test run reuses their compiled programs
        results["open_loop"], ol_curves = open_loop(systems[1:] if args.fast else systems, 20,
                                                    steps=1000 if args.fast else 20000,
                                                    momentum=not args.fast)
        results["iterations"], pg_curves = policy_optimisation(
            systems, gd_iters=None if args.fast else 3000, ng_iters=60, fazel=not args.fast)
        if not args.fast:
            results["model_based"] = model_based(systems, (256, 4096, 65536), horizon=100)
    path = os.path.join(args.out, "lqr_convergence.png")
    plot(ol_curves, pg_curves, path)
    print(f"\nsaved {path}  ({time.perf_counter() - t0:.1f} s)")
    return results


if __name__ == "__main__":
    main()
