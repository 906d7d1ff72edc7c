"""Vanilla vs natural policy gradient for a Gibbs policy on Tetris with Bertsekas features (§11.4, §11.10).

The env is ``pgjax.envs.make("tetris", feature_set="bertsekas")`` (a placement MDP, reward = rows
cleared) with a time limit of ``--max-pieces`` placements per game (brax ``EpisodeWrapper``), so a
game — and the evaluation — is bounded: at most max_pieces·4/width lines per game. ``--max-pieces 0``
plays uncapped games (evaluation by ``pgjax.agents.rollout.evaluate_episodes`` until every eval game is
over, cut only at ``--eval-limit`` pieces, reported). The policy is the
Gibbs policy π_θ(a|s) ∝ exp(θᵀ D f(s,a)) (Eq. 11.4.4) over the d = 2·width + 2 Bertsekas & Ioffe
(1996) afterstate features f, rescaled by the fixed diagonal D (heights, height differences, max
height and holes divided by the board height; the constant feature, which cancels in the softmax,
kept). Without D the logits of a random θ span tens of units and the policy is almost greedy.

Both methods run ``pgjax.agents.train``'s loop (``make_parts``: rollout → objective → one optimiser, in
jitted chunks of ``--eval-every`` updates) and see the same samples per update: ``--envs`` games
played in parallel for ``--steps`` placements (the games continue across updates and restart at
game over). The objective is ``OBJECTIVES["time_baseline"]`` on those segments: reward-to-go with
a time-dependent leave-one-out batch-mean baseline (Eq. 11.5.4, discount γ, cut at the end of the
segment, with no bootstrap), averaged over the B·T samples:

    ĝ = (1/BT) Σ_{i,t} ∇θ log π(a_it|s_it) (G_it − b_t).

The methods differ only in the optimiser (``METHODS``):

* vanilla:  θ ← θ + α ĝ (``optax.sgd``).
* natural (Kakade 2001, "A natural policy gradient"; lecture Eq. 11.10.11–11.10.12):
  ``pgjax.agents.natural_updates.empirical_npg_optimizer`` — a running empirical Fisher
  F ← (1 − β) F + β (1/BT) Σ s sᵀ over the scores s = ∇θ log π (Eq. 11.10.11) held in the
  optimiser's state, x = (F + δI)⁻¹ ĝ by ``jnp.linalg.solve`` (d = 22), and θ ← θ + η x with
  η = sqrt(2ε / ĝᵀx), so that the quadratic KL model ½Δθᵀ(F + δI)Δθ of each step is ε
  (Eq. 11.10.12 with λ set per step).

Initial θ0: −10 on the scaled max height and holes (= −1 per row of height and per hole in raw
units), zero elsewhere, so that early games last; vanilla step α = 30 (not tuned: its first steps
move θ by ≈ 0.4, the natural steps by ≈ 2–4). ``compare`` runs several seeds at once (vmapped) and
sweeps the vanilla step size on them, so the comparison can be between two tuned methods.

Evaluation: mean lines per game of the greedy policy (``policy.mode``) over ``--eval-games`` fresh
games, each capped at ``--max-pieces``; printed as a table and plotted against updates.
Published with Bertsekas features on 10×10: λ-policy iteration ≈ 350 lines/game, cross-entropy
≈ 500 (Thiery & Scherrer 2009); Kakade (2001) reports natural gradient improving on 20×10 where
the vanilla gradient stalls.

    python experiments/tetris_policy_gradient.py [--fast] [--height 20] [--out experiments/out]
    python experiments/tetris_policy_gradient.py --height 20 --max-pieces 0 --updates 300 \
        --eval-every 50 --eval-games 16 --final-eval-games 128      # Kakade's uncapped 10×20 setting
"""
from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from pgjax import envs
from pgjax.envs import tetris
from pgjax.agents.natural_updates import empirical_npg_optimizer, empirical_npg_optimizer_args
from pgjax.agents.objectives import OBJECTIVES
from pgjax.core.policies import gibbs_policy
from pgjax.agents.rollout import evaluate_episodes
from pgjax.agents.train import HParams, TrainConfig, make_parts

UNCAPPED = 10_000_000   # EpisodeWrapper limit standing in for 'no cap' (float32 step counter)


def vanilla_optimizer(hp: HParams, total_updates: int, anneal_lr: bool = False):
    """θ ← θ + α ĝ: ``optax.sgd(hp.lr)`` on all params (the objective has no critic: its gradient is 0)."""
    return optax.sgd(hp.lr)


METHODS = {"vanilla": (vanilla_optimizer, None),
           "natural": (empirical_npg_optimizer, empirical_npg_optimizer_args)}
"""``--methods`` names -> (``TrainConfig.optimizer``, ``TrainConfig.optimizer_args``)."""

SEGMENT_TIME_BASELINE = OBJECTIVES["time_baseline"]._replace(needs_episodes=False)
"""The time-baseline estimator on segments of games that continue across updates (not episodic)."""


def make_config(args, env, policy, theta0, optimizer, optimizer_args) -> TrainConfig:
    """The run as a ``pgjax.agents.train.TrainConfig``: θ0 as the policy's init, no critic (``value_hidden=()``,
    unused), a token built-in eval (the script evaluates uncapped games itself)."""
    hp = HParams(lr=args.lr, gamma=args.gamma, max_kl=args.max_kl, damping=args.damping,
                 fisher_beta=args.beta)
    return TrainConfig(env=env, policy=policy._replace(init=lambda key: jnp.asarray(theta0)),
                       objective=SEGMENT_TIME_BASELINE, num_envs=args.envs, num_steps=args.steps,
                       num_iterations=args.updates, eval_every=args.eval_every, eval_envs=1,
                       eval_steps=1, value_hidden=(), optimizer=optimizer,
                       optimizer_args=optimizer_args, hparams=hp)


def train(name: str, optimizer, optimizer_args, args, env, policy, theta0, eval_fn, key, log=print):
    """``args.updates`` updates of ``pgjax.agents.train``'s loop with ``optimizer`` (a ``(hp, total_updates,
    anneal_lr)`` factory) and its ``optimizer_args``; greedy evaluation every ``args.eval_every``.

    ``eval_fn(theta, key) -> (lines/game, pieces/game, games cut)`` is jitted once and shared by the
    methods; the eval keys depend only on ``key``, so every method is scored on the same games.
    Returns ``(eval updates, lines/game, θ, wall s, per-update metrics)``.
    """
    _, k_train, k_eval = jax.random.split(key, 3)
    cfg = make_config(args, env, policy, theta0, optimizer, optimizer_args)
    init, run_chunk = make_parts(cfg)
    run_chunk = jax.jit(run_chunk)
    runner = jax.jit(init)(k_train, cfg.hparams)
    marks, curve, chunks, t0 = [], [], [], time.perf_counter()
    eval_keys = jax.random.split(k_eval, args.updates + 1)
    u = 0
    while True:
        theta = runner.params["policy"]
        lines, pieces, cut = (float(x) for x in eval_fn(theta, eval_keys[u]))
        marks.append(u)
        curve.append(lines)
        log(f"  {name:<8} update {u:4d}  greedy lines/game {lines:9.1f}  pieces/game {pieces:9.0f}"
            f"{f'  ({cut:.0f} games cut at the eval limit)' if cut else ''}   "
            f"({time.perf_counter() - t0:.0f}s)", flush=True)
        out_of_time = args.time_budget and time.perf_counter() - t0 > args.time_budget
        if u == args.updates or out_of_time:
            break
        runner, metrics = run_chunk(runner, cfg.hparams)
        chunks.append(jax.device_get(metrics["iter"]))
        if args.verbose:
            m = chunks[-1]
            for i in range(args.eval_every):
                extra = "".join(f" {k} {m[k][i]:.3g}" for k in ("kl", "step_norm") if k in m)
                log(f"    {u + i:4d} |g| {m['grad_norm'][i]:.3g}{extra} lines/game(train) "
                    f"{m['train_return'][i]:.1f}", flush=True)
        u += args.eval_every
    jax.block_until_ready(theta)
    if u < args.updates:
        log(f"  {name}: time budget of {args.time_budget:.0f}s spent after {u} updates", flush=True)
    metrics = {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]} if chunks else {}
    return np.asarray(marks), np.asarray(curve), np.asarray(theta), time.perf_counter() - t0, metrics


def train_runs(optimizer, optimizer_args, args, env, policy, theta0, eval_fn, keys, lrs, log=print, name=""):
    """``train`` for R runs at once: ``jax.vmap`` over the run keys ``keys [R]`` (``PRNGKey(seed)``,
    split as ``train`` splits it, so run r is ``train`` with that seed) and the step sizes ``lrs [R]``
    (``HParams.lr``; the natural optimiser ignores it). One compile serves every seed and step size.

    Returns ``(eval updates [E], lines/game [E, R], θ [R, d], training score [R], wall s)``; the
    training score is the mean over updates of ``train_return`` (lines per game completed in
    training), the area under the training curve, which the step-size choice may use without
    touching the evaluation games."""
    cfg = make_config(args, env, policy, theta0, optimizer, optimizer_args)
    init, run_chunk = make_parts(cfg)
    split = jax.vmap(lambda k: jax.random.split(k, 3))(keys)
    k_train, k_eval = split[:, 1], split[:, 2]
    hps = jax.tree.map(lambda x: jnp.full((len(lrs),), x, jnp.float32), cfg.hparams)._replace(
        lr=jnp.asarray(lrs, jnp.float32))
    eval_keys = jax.vmap(lambda k: jax.random.split(k, args.updates + 1))(k_eval)      # [R, U + 1]
    run_chunk, evaluate = jax.jit(jax.vmap(run_chunk)), jax.jit(jax.vmap(lambda th, k: eval_fn(th, k)[0]))
    runner = jax.jit(jax.vmap(init))(k_train, hps)
    marks, curve, scores, t0, u = [], [], [], time.perf_counter(), 0
    while True:
        theta = runner.params["policy"]
        curve.append(np.asarray(evaluate(theta, eval_keys[:, u])))
        marks.append(u)
        log(f"  {name:<8} update {u:4d}  greedy lines/game per run "
            + " ".join(f"{v:.1f}" for v in curve[-1]) + f"   ({time.perf_counter() - t0:.0f}s)", flush=True)
        if u >= args.updates:
            break
        runner, metrics = run_chunk(runner, hps)
        scores.append(np.asarray(metrics["iter"]["train_return"]))                     # [R, eval_every]
        u += args.eval_every
    score = np.concatenate(scores, axis=1).mean(axis=1) if scores else np.zeros(len(lrs))
    return np.asarray(marks), np.stack(curve), np.asarray(theta), score, time.perf_counter() - t0


def compare(argv, seeds, vanilla_lrs, log=print) -> dict:
    """Natural vs vanilla over ``seeds`` (each seed a run, both methods on its keys), the vanilla side
    at every step size in ``vanilla_lrs`` (a sweep on the same seeds); ``argv`` as ``main``'s
    (``--seed``, ``--lr`` and ``--methods`` are ignored). With ``--final-eval-games`` each run's final θ
    is scored on that many fresh games (keys apart from training's and from the learning curves').

    Returns ``{"natural": run, "vanilla": {lr: run}, "seeds", "args" (the parsed flags), "wall"}``
    with each ``run`` a dict of ``updates [E]``, ``lines [E, S]`` (greedy lines/game, S seeds),
    ``theta [S, d]``, ``score [S]`` (``train_runs``' training score), ``final [S]`` (mean lines/game
    over the final games, or the last learning-curve point without them) and ``wall`` (s)."""
    args = _arguments(argv)
    uncapped = args.max_pieces == 0
    t_start = time.perf_counter()
    env = envs.make("tetris", episode_length=UNCAPPED if uncapped else args.max_pieces,
                    width=args.width, height=args.height, feature_set="bertsekas")
    policy = gibbs_policy(tetris.num_features("bertsekas", args.width),
                          feature_scale=tetris.bertsekas_scale(args.width, args.height))
    theta0 = tetris.bertsekas_theta(args.width, args.init_holes, args.init_max_height)
    eval_limit = args.eval_limit if uncapped else args.max_pieces

    def play(th, k, games):
        return evaluate_episodes(env, policy, th, k, games, eval_limit, chunk=min(eval_limit, 1000))

    def eval_fn(th, k):
        ep = play(th, k, args.eval_games)
        return jnp.mean(ep.returns), jnp.mean(ep.lengths), jnp.sum(1.0 - ep.ended)

    final_play = jax.jit(jax.vmap(lambda th, k: jnp.mean(play(th, k, args.final_eval_games).returns)))
    seeds = [int(s) for s in seeds]

    def runs(method, lrs):
        n = len(lrs) // len(seeds)
        keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds * n))
        marks, lines, theta, score, wall = train_runs(*METHODS[method], args, env, policy, theta0, eval_fn,
                                                      keys, lrs, log, method)
        if args.final_eval_games:
            final_keys = jax.vmap(lambda s: jax.random.PRNGKey(10_000 + s))(jnp.asarray(seeds * n))
            final = np.asarray(final_play(jnp.asarray(theta), final_keys))
        else:
            final = lines[-1]
        return [dict(updates=marks, lines=lines[:, i * len(seeds):(i + 1) * len(seeds)],
                     theta=theta[i * len(seeds):(i + 1) * len(seeds)],
                     score=score[i * len(seeds):(i + 1) * len(seeds)],
                     final=final[i * len(seeds):(i + 1) * len(seeds)], wall=wall) for i in range(n)]
    natural = runs("natural", [args.lr] * len(seeds))[0]
    vanilla = dict(zip(vanilla_lrs, runs("vanilla", [lr for lr in vanilla_lrs for _ in seeds])))
    return dict(natural=natural, vanilla=vanilla, seeds=seeds, args=vars(args), wall=time.perf_counter() - t_start)


def _parser() -> argparse.ArgumentParser:
    """The study's flags; ``None`` defaults are filled by ``_arguments`` (fast or full)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fast", action="store_true", help="tiny run (well under a minute), for tests")
    parser.add_argument("--width", type=int, default=10)
    parser.add_argument("--height", type=int, default=10, help="10 (main setting) or 20 (standard board)")
    parser.add_argument("--max-pieces", type=int, default=None,
                        help="game length cap (EpisodeWrapper), training and evaluation; default 1000; "
                             "0 = uncapped (eval games end at game over or --eval-limit)")
    parser.add_argument("--eval-limit", type=int, default=1_000_000,
                        help="with --max-pieces 0: pieces after which an eval game is cut (reported)")
    parser.add_argument("--time-budget", type=float, default=0.0,
                        help="seconds of training per method (0 = none); evaluates and stops when spent")
    parser.add_argument("--updates", type=int, default=None, help="default 150")
    parser.add_argument("--envs", type=int, default=None, help="games in parallel per batch B (default 64)")
    parser.add_argument("--steps", type=int, default=None, help="placements per game per batch T (default 100)")
    parser.add_argument("--gamma", type=float, default=0.95, help="discount of the reward-to-go")
    parser.add_argument("--lr", type=float, default=30.0, help="vanilla step size α")
    parser.add_argument("--max-kl", type=float, default=0.02, help="natural step's quadratic KL ε")
    parser.add_argument("--beta", type=float, default=0.2, help="EMA weight β of the running Fisher")
    parser.add_argument("--damping", type=float, default=1e-4, help="δ in (F + δI)")
    parser.add_argument("--init-holes", type=float, default=-10.0, help="θ0 on the scaled holes feature")
    parser.add_argument("--init-max-height", type=float, default=-10.0, help="θ0 on the scaled max height")
    parser.add_argument("--eval-games", type=int, default=None, help="default 32")
    parser.add_argument("--eval-every", type=int, default=None, help="default 15")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--methods", default="vanilla,natural", help="comma-separated subset")
    parser.add_argument("--verbose", action="store_true", help="print |ĝ|, |Δθ| every update")
    parser.add_argument("--final-eval-games", type=int, default=0,
                        help="after training, evaluate the final θ on this many fresh games (0 = skip)")
    parser.add_argument("--out", default=os.path.join("experiments", "out"))
    return parser


def _arguments(argv) -> argparse.Namespace:
    """Parsed ``argv`` with the fast/full defaults filled in."""
    args = _parser().parse_args(argv)
    fast = args.fast
    if args.max_pieces is None:
        args.max_pieces = 100 if fast else 1000
    args.updates = args.updates if args.updates is not None else (6 if fast else 150)
    args.envs = args.envs or (16 if fast else 64)
    args.steps = args.steps or (20 if fast else 100)
    args.eval_games = args.eval_games or (8 if fast else 32)
    args.eval_every = args.eval_every or (3 if fast else 15)
    return args


def _final_eval(play, theta, method: str, args) -> dict:
    """The final θ over ``args.final_eval_games`` fresh games (keys apart from training's), printed."""
    t = time.perf_counter()
    ep = jax.device_get(jax.jit(play, static_argnums=2)(
        jnp.asarray(theta), jax.random.PRNGKey(10_000 + args.seed), args.final_eval_games))
    lines = np.asarray(ep.returns)
    fe = dict(
        games=int(lines.size), mean=float(lines.mean()), se=float(lines.std(ddof=1) / np.sqrt(lines.size)),
        median=float(np.median(lines)), max=float(lines.max()), cut=int(np.sum(1 - ep.ended)),
        wall_s=time.perf_counter() - t)
    print(f"  {method}: final θ over {fe['games']} fresh games: {fe['mean']:.1f} ± {fe['se']:.1f} "
          f"(SE) lines/game, median {fe['median']:.0f}, max {fe['max']:.0f}, "
          f"{fe['cut']} cut at the limit ({fe['wall_s']:.0f}s)", flush=True)
    return fe


def _print_summary(results: dict, args, uncapped: bool) -> str:
    """Print the learning-curve table and each method's final/best line; the cap's wording."""
    cap_text = "uncapped" if uncapped else f"≤ {args.max_pieces} pieces each"
    print(f"\nmean greedy lines per game ({args.eval_games} games, {cap_text})")
    marks = next(iter(results.values()))["updates"]
    print(f"{'update':<10}" + "".join(f"{m:>9d}" for m in marks))
    for method, r in results.items():
        print(f"{method:<10}" + "".join(f"{v:>9.1f}" for v in r["lines"]))
    for method, r in results.items():
        best = int(np.argmax(r["lines"]))
        print(f"{method}: final {r['lines'][-1]:.1f}, best {r['lines'][best]:.1f} at update "
              f"{r['updates'][best]}, wall {r['wall']:.0f}s; θ(max height, holes) = "
              f"({r['theta'][2 * args.width - 1]:.2f}, {r['theta'][2 * args.width]:.2f})")
    return cap_text


def _save(results: dict, args, cap_text: str, t_start: float) -> str:
    """Write ``tetris_pg.png`` and ``tetris_pg.json`` under ``args.out``; the figure's path."""
    os.makedirs(args.out, exist_ok=True)
    import matplotlib  # deferred: matplotlib is heavy and only the figure needs it
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred with matplotlib, after choosing the Agg backend
    fig, ax = plt.subplots(figsize=(6, 4))
    for method, r in results.items():
        ax.plot(r["updates"], r["lines"], "o-", ms=3, label=f"{method} policy gradient")
    ax.set_xlabel(f"update ({args.envs * args.steps} placements each)")
    ax.set_ylabel(f"greedy lines/game ({cap_text})")
    ax.set_title(f"Tetris {args.width}x{args.height}, Gibbs policy, Bertsekas features", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = os.path.join(args.out, "tetris_pg.png")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    results["figure"] = path
    results["wall"] = time.perf_counter() - t_start
    with open(os.path.join(args.out, "tetris_pg.json"), "w") as f:
        json.dump({"args": vars(args), "wall_s": results["wall"],
                   **{m: {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r.items()}
                      for m, r in results.items() if isinstance(r, dict)}}, f, indent=1)
    return path


def main(argv=None, header=None):
    """Run the study from command-line arguments ``argv``; ``header(fast)`` returns a line printed first
    (the scripts' hardware record)."""
    args = _arguments(argv)
    fast = args.fast
    uncapped = args.max_pieces == 0
    if header is not None:
        print(header(fast), flush=True)
    t_start = time.perf_counter()
    print(f"Tetris {args.width}x{args.height}, Bertsekas features (d = {2 * args.width + 2}), "
          + (f"games uncapped (eval games cut at {args.eval_limit:,} pieces); " if uncapped else
             f"games capped at {args.max_pieces} pieces (≤ {args.max_pieces * 4 // args.width} lines); ")
          + f"{args.updates} updates of B·T = {args.envs}·{args.steps} = {args.envs * args.steps} placements; "
          f"eval: greedy policy, {args.eval_games} games")
    env = envs.make("tetris", episode_length=UNCAPPED if uncapped else args.max_pieces,
                    width=args.width, height=args.height,
                    feature_set="bertsekas")
    policy = gibbs_policy(tetris.num_features("bertsekas", args.width),
                          feature_scale=tetris.bertsekas_scale(args.width, args.height))
    theta0 = tetris.bertsekas_theta(args.width, args.init_holes, args.init_max_height)
    key = jax.random.PRNGKey(args.seed)
    methods = args.methods.split(",")
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise SystemExit(f"unknown --methods {unknown}; choose from {sorted(METHODS)}")
    eval_limit = args.eval_limit if uncapped else args.max_pieces

    def play(th, k, games):   # first-game Episodes of `games` fresh games of the greedy policy
        return evaluate_episodes(env, policy, th, k, games, eval_limit, chunk=min(eval_limit, 1000))

    @jax.jit
    def eval_fn(th, k):   # (mean lines/game, mean pieces/game, games cut at the limit)
        ep = play(th, k, args.eval_games)
        return jnp.mean(ep.returns), jnp.mean(ep.lengths), jnp.sum(1.0 - ep.ended)
    results = {}
    for method in methods:
        marks, curve, theta, wall, metrics = train(method, *METHODS[method], args, env, policy, theta0,
                                                   eval_fn, key)
        results[method] = dict(updates=marks, lines=curve, theta=theta, wall=wall,
                               **{f"iter_{k}": v for k, v in metrics.items()
                                  if k in ("grad_norm", "kl", "step_norm", "train_return")})
        if args.final_eval_games:
            results[method]["final_eval"] = _final_eval(play, theta, method, args)

    cap_text = _print_summary(results, args, uncapped)
    path = _save(results, args, cap_text, t_start)
    print(f"\nfigure: {path}   (total {results['wall']:.0f}s)")
    return results
