"""§11.11: conservative policy iteration vs approximate policy iteration with noisy Q estimates.

On random tabular MDPs (``pgjax.lecture.exact.random_mdp``), runs ``pgjax.lecture.cpi.run_cpi`` with
Q̂ = Q_π + q_noise·N(0, I) (``pgjax.lecture.cpi.noisy_q``) for several α (lecture convention: weight on the
old policy; α = 0 is approximate policy iteration) and prints, per α, J(π_k)/J* at a few iterations (mean over seeds),
the fraction of iterations where J decreased, and the fraction of steps whose measured improvement
was ≥ the Kakade–Langford Theorem 4.1 bound (which must be 1.0). Also one row with Monte-Carlo Q̂ (not in --fast).
Saves ``cpi.png`` and ``cpi.json`` (the table's numbers) to ``--out``. Float64 via ``jax.enable_x64``.
Tetris is not covered.

    python experiments/cpi.py [--fast] [--out experiments/out]
"""
from __future__ import annotations

import argparse
import json
import os
import time

import common
import jax
import jax.numpy as jnp
import numpy as np

from pgjax.lecture import cpi
from pgjax.lecture.exact import random_mdp



def _optimal_return(mdp, gamma, iters=2000):
    P, r, p0 = map(np.asarray, (mdp.P, mdp.r, mdp.p0))
    v = np.zeros(r.shape[0])
    for _ in range(iters):
        v = (r + gamma * P @ v).max(1)
    return p0 @ v


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fast", action="store_true")
    ap.add_argument("--out", default="experiments/out")
    ap.add_argument("--states", type=int, default=20)
    ap.add_argument("--actions", type=int, default=4)
    ap.add_argument("--gamma", type=float, default=0.9)
    ap.add_argument("--q-noise", type=float, default=0.3)
    ap.add_argument("--iters", type=int, default=100)
    ap.add_argument("--seeds", type=int, default=20)
    args = ap.parse_args(argv)
    if args.fast:
        args.iters, args.seeds, args.states = 10, 2, 5
    alphas = [0.0, 0.5, 0.8, 0.9, 0.95]
    os.makedirs(args.out, exist_ok=True)
    hw = common.hardware_record(measure_speed=not args.fast)
    print(common.hardware_line(hw), flush=True)
    t0 = time.time()

    with jax.enable_x64(True):
        keys = jax.random.split(jax.random.PRNGKey(0), args.seeds)
        stacked = jax.jit(jax.vmap(lambda k: random_mdp(k, args.states, args.actions, dtype=jnp.float64)))(keys)
        mdps = [jax.tree.map(lambda x, i=i: x[i], stacked) for i in range(args.seeds)]
        pi0 = jnp.full((args.states, args.actions), 1.0 / args.actions, jnp.float64)
        j_star = np.array([_optimal_return(m, args.gamma) for m in mdps])

        def one(key, mdp, alpha):
            return cpi.run_cpi(key, mdp, pi0, alpha, args.gamma, args.iters, cpi.noisy_q(args.q_noise))

        run = jax.jit(jax.vmap(jax.vmap(one, (0, 0, None)), (None, None, 0)))
        res = run(jax.random.split(jax.random.PRNGKey(1), args.seeds), stacked, jnp.array(alphas))
        J = np.asarray(res.J) / j_star[None, :, None]             # [alpha, seed, iter+1]
        dJ = np.diff(np.asarray(res.J), axis=-1)
        bound_ok = np.mean(dJ >= np.asarray(res.bound) - 1e-9, axis=(1, 2))
        jax.block_until_ready(res.J)
        print(f"noise runs done in {time.time() - t0:.1f}s "
              f"(S={args.states}, A={args.actions}, gamma={args.gamma}, q_noise={args.q_noise}, "
              f"{args.seeds} seeds)")

        mc_alpha, mc_iters = 0.8, 30
    if not args.fast:  # the Monte-Carlo row compiles a nested scan: skipped in --fast
        with jax.enable_x64(True):
            mc = jax.jit(jax.vmap(lambda k, m: cpi.run_cpi(k, m, pi0, mc_alpha, args.gamma, mc_iters,
                                                           cpi.monte_carlo_q(4, 30))))
            res_mc = mc(jax.random.split(jax.random.PRNGKey(2), args.seeds), stacked)
            J_mc = np.asarray(res_mc.J) / j_star[:, None]
            dJ_mc = np.diff(np.asarray(res_mc.J), axis=-1)

    cols = sorted({0, 1, 2, 5, args.iters // 4, args.iters // 2, args.iters})
    rows, record = [], []
    for i, a in enumerate(alphas):
        m = J[i].mean(0)
        tail = J[i][:, args.iters // 2:].std(1).mean()
        record.append(dict(alpha=a, J_over_J_star=[float(m[c]) for c in cols],
                           frac_dJ_negative=float(np.mean(dJ[i] < -1e-12)), std_J_second_half=float(tail),
                           frac_dJ_above_bound=float(bound_ok[i])))
        rows.append([f"{a:.2f}", *(f"{m[c]:.4f}" for c in cols), f"{np.mean(dJ[i] < -1e-12):.2f}",
                     f"{tail:.4f}", f"{bound_ok[i]:.2f}"])
    common.print_table(f"J(pi_k)/J* (mean over seeds), noisy Q (q_noise={args.q_noise}); "
                       "alpha = weight on old policy",
                       ["alpha", *(f"k={c}" for c in cols), "frac dJ<0", "std J 2nd half", "dJ>=KL bound"], rows)
    if not args.fast:
        common.print_table(f"Monte-Carlo Q (4 rollouts x 30 steps per (s,a)), alpha={mc_alpha}",
                           ["iters", "J0/J*", "J_final/J*", "frac dJ<0", "dJ>=KL bound"],
                           [[mc_iters, f"{J_mc[:, 0].mean():.4f}", f"{J_mc[:, -1].mean():.4f}",
                             f"{np.mean(dJ_mc < -1e-12):.2f}",
                             f"{np.mean(dJ_mc >= np.asarray(res_mc.bound) - 1e-9):.2f}"]])

    monte_carlo = None if args.fast else dict(
        alpha=mc_alpha, iters=mc_iters, J0_over_J_star=float(J_mc[:, 0].mean()),
        J_final_over_J_star=float(J_mc[:, -1].mean()), frac_dJ_negative=float(np.mean(dJ_mc < -1e-12)),
        frac_dJ_above_bound=float(np.mean(dJ_mc >= np.asarray(res_mc.bound) - 1e-9)))
    with open(os.path.join(args.out, "cpi.json"), "w") as f:
        json.dump({**common.provenance(__file__, argv), "args": vars(args), "seeds": args.seeds,
                   "columns": cols, "rows": record, "monte_carlo": monte_carlo, "hardware": hw}, f, indent=1)

    plt = common.pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for i, a in enumerate(alphas):
        ax[0].plot(J[i].mean(0), label=f"alpha={a}")
        ax[1].plot(J[i][0], label=f"alpha={a}")
    ax[0].set(xlabel="iteration", ylabel="J / J*", title="mean over seeds")
    ax[1].set(xlabel="iteration", ylabel="J / J*", title="seed 0")
    ax[0].legend()
    fig.suptitle(f"CPI vs API (alpha=0), noisy Q, q_noise={args.q_noise}")
    fig.tight_layout()
    path = os.path.join(args.out, "cpi.png")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"\nsaved {path}; total {time.time() - t0:.1f}s")
    return {"J": J, "bound_ok": bound_ok}


if __name__ == "__main__":
    main()
