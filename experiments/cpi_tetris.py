"""Conservative policy iteration vs approximate policy iteration on 10×10 Tetris (§11.11).

Policy: ``pgjax.lecture.cpi.greedy_mixture_policy`` — the per-state mixture π_k = c₀·π₀ + Σ_j c_j·greedy(w_j)
over placements, with π₀ the Gibbs policy over scaled Bertsekas features at θ0 (−1 per hole and per
row of max height, in raw units) and greedy(w) = argmax_a wᵀ D f(s, a) (D: ``tetris.bertsekas_scale``).

Each iteration k, for every α in ``--alphas`` (vmapped: one program runs all of them):
  1. play ``--games`` fresh games of π_k for ``--steps`` placements (auto-reset after game over);
  2. Monte-Carlo targets G_t = Σ_{t'≥t} γ^{t'−t} r_t' cut at game over; samples with fewer than
     ``--margin`` placements left in the segment are dropped (their missing tail is ≤ γ^margin of
     the value), the rest regressed by ridge least squares: Q̂(s, a) = wᵀ D f(s, a)
     (``pgjax.lecture.cpi.fit_linear_q``; the Bertsekas features are afterstate features, so this is a
     linear afterstate value fit);
  3. π_{k+1} = α·π_k + (1−α)·greedy(w) (``pgjax.lecture.cpi.add_greedy_component``). α = 0 is approximate
     policy iteration (API).
J(π_k) = E[Σ_t γᵗ r_t] from an empty board is estimated from the same games (G at every game
start); lines per game are measured on ``--eval-games`` separate games of the stochastic mixture
(``pgjax.agents.rollout.evaluate_episodes``), cut at ``--max-pieces`` placements (reported).

Kakade & Langford's bound needs the exact advantage and ε = max_s |A(s)|, which Tetris does not
give, so here the comparison is empirical: does J (the objective CPI provably improves for small
1−α) rise steadily, and how often does it fall?

    python experiments/cpi_tetris.py [--fast] [--iters 30] [--alphas 0,0.5,0.8,0.9]
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import time

import common
import jax
import jax.numpy as jnp
import numpy as np

from pgjax import envs
from pgjax.lecture import cpi
from pgjax.core import estimators as est
from pgjax.envs import tetris
from pgjax.core.policies import gibbs_policy
from pgjax.agents.rollout import evaluate_episodes, reset, rollout


UNCAPPED = 10_000_000


def cpi_iteration(env, policy, scale, args, mix, alpha, key):
    """One CPI/API step for one α: rollouts of π_k, linear Q̂ fit, mixture update; returns (π_{k+1}, stats)."""
    k_reset, k_roll = jax.random.split(key)
    state = reset(env, k_reset, args.games)
    _, traj = rollout(env, policy, mix, state, k_roll, args.steps)
    T = args.steps
    g = jax.vmap(lambda r, term: est.reward_to_go(r, args.gamma * (1.0 - term)), in_axes=1, out_axes=1)(
        traj.reward, traj.terminated)                                        # [T, B]
    keep = jnp.broadcast_to((jnp.arange(T) < T - args.margin)[:, None], g.shape).astype(jnp.float32)
    phi = jnp.take_along_axis(traj.obs["features"], traj.action[..., None, None], axis=2)[:, :, 0] * scale
    w = cpi.fit_linear_q(phi.reshape(-1, phi.shape[-1]), g.reshape(-1), keep.reshape(-1), args.ridge)
    starts = (traj.time == 0) * keep
    J = jnp.sum(g * starts) / jnp.maximum(jnp.sum(starts), 1.0)
    return cpi.add_greedy_component(mix, w, alpha), dict(J=J)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--fast", action="store_true", help="tiny run (seconds), for tests")
    p.add_argument("--width", type=int, default=10)
    p.add_argument("--height", type=int, default=10)
    p.add_argument("--iters", type=int, default=None, help="CPI iterations (default 30)")
    p.add_argument("--alphas", default="0,0.5,0.8,0.9", help="weights on the old policy, comma-separated")
    p.add_argument("--games", type=int, default=None, help="games per iteration (default 32)")
    p.add_argument("--steps", type=int, default=None, help="placements per game per iteration (default 600)")
    p.add_argument("--margin", type=int, default=None, help="placements dropped at the segment end (default 100)")
    p.add_argument("--gamma", type=float, default=0.95)
    p.add_argument("--ridge", type=float, default=1e-3)
    p.add_argument("--eval-games", type=int, default=None, help="default 32")
    p.add_argument("--eval-every", type=int, default=None, help="default 5")
    p.add_argument("--max-pieces", type=int, default=None, help="eval game cut (default 5000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=os.path.join("experiments", "out"))
    a = p.parse_args(argv)
    fast = a.fast
    a.iters = a.iters or (4 if fast else 30)
    a.games = a.games or (8 if fast else 32)
    a.steps = a.steps or (60 if fast else 600)
    a.margin = a.margin if a.margin is not None else (20 if fast else 100)
    a.eval_games = a.eval_games or (4 if fast else 32)
    a.eval_every = a.eval_every or (2 if fast else 5)
    a.max_pieces = a.max_pieces or (200 if fast else 5000)
    alphas = np.array([float(x) for x in a.alphas.split(",")], np.float32)
    if np.any((alphas < 0) | (alphas > 1)):
        raise SystemExit(f"--alphas must lie in [0, 1], got {a.alphas}")
    if not 0 < a.margin < a.steps:
        raise SystemExit(f"--margin must be in (0, --steps), got {a.margin} with --steps {a.steps}")

    hw = common.hardware_record(measure_speed=not fast)
    print(common.hardware_line(hw), flush=True)
    print(f"Tetris {a.width}x{a.height}, Bertsekas features; α ∈ {list(alphas)}; {a.iters} iterations of "
          f"{a.games} games × {a.steps} placements; γ = {a.gamma}; eval: stochastic mixture, "
          f"{a.eval_games} games cut at {a.max_pieces} pieces", flush=True)
    env = envs.make("tetris", episode_length=UNCAPPED, width=a.width, height=a.height, feature_set="bertsekas")
    d = tetris.num_features("bertsekas", a.width)
    scale = jnp.asarray(tetris.bertsekas_scale(a.width, a.height))
    policy = cpi.greedy_mixture_policy(gibbs_policy(d, feature_scale=scale), feature_scale=scale)
    theta0 = jnp.asarray(tetris.bertsekas_theta(a.width, holes=-10.0, max_height=-10.0))
    mix0 = cpi.greedy_mixture_init(theta0, d, a.iters)
    mixes = jax.tree.map(lambda x: jnp.broadcast_to(x, (len(alphas),) + x.shape), mix0)

    step = jax.jit(jax.vmap(functools.partial(cpi_iteration, env, policy, scale, a), in_axes=(0, 0, None)))
    lines_fn = jax.jit(jax.vmap(lambda m, k: evaluate_episodes(
        env, policy, m, k, a.eval_games, a.max_pieces, chunk=min(a.max_pieces, 500), deterministic=False),
        in_axes=(0, None)))
    key = jax.random.PRNGKey(a.seed)
    J, evals, t0 = [], [], time.perf_counter()
    alph = jnp.asarray(alphas)
    try:
        for k in range(a.iters + 1):
            if k % a.eval_every == 0 or k == a.iters:
                ep = jax.device_get(lines_fn(mixes, jax.random.fold_in(key, 10_000 + k)))
                evals.append((k, ep.returns.mean(1).tolist(), (1 - ep.ended).sum(1).tolist()))
                print(f"  iter {k:3d} lines/game " + "  ".join(f"α={al:g}: {v:7.1f}" for al, v in
                                                            zip(alphas, evals[-1][1]))
                      + f"   ({time.perf_counter() - t0:.0f}s)", flush=True)
            if k == a.iters:
                break
            mixes, stats = step(mixes, alph, jax.random.fold_in(key, k))
            J.append(np.asarray(stats["J"]))
            print(f"  iter {k:3d} J(π_k)    " + "  ".join(f"α={al:g}: {v:7.3f}" for al, v in zip(alphas, J[-1])),
                  flush=True)
    except KeyboardInterrupt:
        print("interrupted: reporting the iterations done so far", flush=True)
    wall = time.perf_counter() - t0
    J = np.array(J)                                        # [iters, num_alphas], J[k] = J(π_k)
    dJ = np.diff(J, axis=0)
    print(f"\nJ(π_k) = E Σ γᵗ r_t from an empty board (γ = {a.gamma}), estimated from each iteration's games")
    marks = [k for k in (0, 1, 2, 5, 10, 20, 30, 45, len(J) - 1) if k < len(J)]
    marks = sorted(set(marks))
    header = "| α | " + " | ".join(f"k={k}" for k in marks) + " | steps with ΔJ < 0 | std of J, 2nd half |"
    print(header)
    print("|" + "---|" * (len(marks) + 3))
    half = J[len(J) // 2:]
    for i, al in enumerate(alphas):
        frac = float(np.mean(dJ[:, i] < 0)) if len(dJ) else float("nan")
        print(f"| {al:g}{' (API)' if al == 0 else ''} | " + " | ".join(f"{J[k, i]:.2f}" for k in marks)
              + f" | {frac:.2f} | {np.std(half[:, i]):.3f} |")
    print(f"\nlines per game (stochastic mixture, {a.eval_games} games, cut at {a.max_pieces} pieces)")
    print("| α | " + " | ".join(f"k={k}" for k, _, _ in evals) + " |")
    print("|" + "---|" * (len(evals) + 1))
    for i, al in enumerate(alphas):
        print(f"| {al:g} | " + " | ".join(f"{v[i]:.1f}" for _, v, _ in evals) + " |")
    cut = sum(sum(c) for _, _, c in evals)
    print(f"(eval games cut at the limit: {cut:.0f}; wall {wall:.0f}s)")

    os.makedirs(a.out, exist_ok=True)
    plt = common.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for i, al in enumerate(alphas):
        lab = f"α = {al:g}" + (" (API)" if al == 0 else "")
        axes[0].plot(np.arange(len(J)), J[:, i], "o-", ms=3, label=lab)
        axes[1].plot([k for k, _, _ in evals], [v[i] for _, v, _ in evals], "o-", ms=3, label=lab)
    axes[0].set_xlabel("iteration k")
    axes[0].set_ylabel(f"J(π_k), γ = {a.gamma}")
    axes[1].set_xlabel("iteration k")
    axes[1].set_ylabel("lines per game")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"CPI vs API, Tetris {a.width}x{a.height}, Bertsekas features", fontsize=10)
    fig.tight_layout()
    fig_path = os.path.join(a.out, "cpi_tetris.png")
    fig.savefig(fig_path, dpi=120)
    plt.close(fig)
    res = dict(**common.provenance(__file__, argv), alphas=alphas.tolist(), J=J.tolist(), evals=evals,
               wall_s=wall, args=vars(a), hardware=hw)
    with open(os.path.join(a.out, "cpi_tetris.json"), "w") as f:
        json.dump(res, f)
    print(f"figure: {fig_path}")
    return res


if __name__ == "__main__":
    main()
