"""§11.9–11.10: with duplicated (perfectly correlated) features the vanilla gradient step depends on
the parameterisation and the natural gradient step does not.

A one-step placement problem (a contextual bandit): each state offers A placements, each with the
features (holes, height) after placing, and a mask of legal placements; the mean reward of placement a
is −holes − 0.5·height. The policy is Gibbs, π(a|s) ∝ exp(wᵀ f(s, a)), under two parameterisations:

  1. f = (holes, height),                  θ ∈ R²
  2. g = (holes × 100 copies, height),     φ ∈ R¹⁰¹, effective weights (Σ_{i≤100} φ_i, φ_101)

J(w) = (1/M) Σ_s Σ_a π_w(a|s) r̄(s, a) over M sampled states is computed exactly by enumerating
actions, so gradients and Fishers carry no sampling noise. Printed: (a) the ratio of the vanilla
step on the effective holes weight (≈ 100, §11.9); (b) the pseudo-inverse and CG natural steps give
the same effective weights and KL under both parameterisations (§11.10); (c) learning curves of
vanilla gradient ascent and of the natural gradient with a fixed step (Eq. 11.10.12) under both.
(The curves use a fixed step, not a fixed KL budget: near a deterministic policy the quadratic KL
model behind a fixed-ε step is poor, which is what TRPO's line search is for.)

A problem is a sampler ``(seed, n) -> {"features": [n, A, 2], "mask": [n, A], "reward": [n, A]}``
(the mean reward of each placement); ``--env tetris`` (``tetris_states``) samples boards from Tetris
games played by a fixed Gibbs policy, with the (holes, max height) afterstate features of all 40
placements, the legal mask, and reward = rows cleared − holes of each placement.

    python experiments/correlated_features.py [--fast] [--env synthetic|tetris] [--out experiments/out]
"""
from __future__ import annotations

import argparse
import os
import time

import common
import jax
import jax.numpy as jnp
import numpy as np

from pgjax.core import natural
from pgjax.core.policies import gibbs_policy

NUM_COPIES = 100


def synthetic_states(seed: int, n: int, num_placements: int = 10) -> dict:
    """Random placements: holes ∈ {0..4}, height ∈ {0..10} (taller when there are holes), ~20% illegal;
    mean reward −holes − 0.5·height (zero-mean reward noise would not change the exact J)."""
    rng = np.random.default_rng(seed)  # numpy: sampling once needs no XLA compile
    holes = rng.integers(0, 5, (n, num_placements))
    height = np.minimum(rng.integers(0, 8, (n, num_placements)) + holes // 2, 10)
    mask = rng.random((n, num_placements)) < 0.8
    mask[:, 0] = True
    features = np.stack([holes, height], axis=-1).astype(np.float64)
    return {"features": features, "mask": mask, "reward": -features[..., 0] - 0.5 * features[..., 1]}


TETRIS_PLAY_WEIGHTS = (-1.0, -1.0)  # (holes, max height) weights of the Gibbs policy that plays the games


def tetris_states(seed: int, n: int, width: int = 10, height: int = 20, num_games: int = 16) -> dict:
    """States of real Tetris games: boards met by ``num_games`` games played with the Gibbs policy
    π(a|s) ∝ exp(−holes − max height) (``TETRIS_PLAY_WEIGHTS``, game restarted on an empty board at
    game over); every 4th placement of the first n·4 / num_games of each game is kept (less correlated
    states). Features of placement a: (holes, max height) of its afterstate (Bertsekas & Ioffe 1996
    features, ``pgjax.envs.tetris.afterstate_features``), A = 4·width placements with the legal mask.
    Reward of a placement: rows it clears − holes it leaves (a one-step proxy of the long-run value:
    lines score, holes cost future lines; deterministic given the state, so the exact J needs no MC).
    """
    # imported here: the synthetic problem does not need the env
    from pgjax.envs import tetris
    keep = 4
    steps = keep * -(-n // num_games)
    w_holes, w_height = TETRIS_PLAY_WEIGHTS

    def one_game(key):
        def body(carry, k):
            board, k_game = carry
            k_piece, k_act = jax.random.split(k)
            piece = jax.random.randint(k_piece, (), 0, tetris.NUM_PIECES)
            af = tetris.afterstate_features(board, piece, "bertsekas")
            f2 = jnp.stack([af.features[:, 2 * width], af.features[:, 2 * width - 1]], axis=-1)
            a = jax.random.categorical(k_act, jnp.where(af.mask, f2 @ jnp.array([w_holes, w_height]), -1e30))
            nboard = jnp.where(af.game_over[a], jnp.zeros_like(board), af.boards[a])
            return (nboard, k_game), (f2, af.mask, af.lines.astype(jnp.float32) - f2[:, 0])
        board0 = jnp.zeros((height, width), bool)
        _, rec = jax.lax.scan(body, (board0, key), jax.random.split(key, steps))
        return jax.tree.map(lambda x: x[::keep], rec)

    with jax.enable_x64(False):  # the env is float32 / uint32; keep its compile independent of x64
        feats, mask, reward = jax.jit(jax.vmap(one_game))(jax.random.split(jax.random.PRNGKey(seed), num_games))
    feats, mask, reward = (np.asarray(x).reshape((-1,) + x.shape[2:])[:n] for x in (feats, mask, reward))
    feats = np.where(mask[..., None], feats, 0.0)
    return {"features": feats.astype(np.float64), "mask": mask,
            "reward": np.where(mask, reward, 0.0).astype(np.float64)}


SAMPLERS = {"synthetic": synthetic_states, "tetris": tetris_states}

# g = M f: 100 copies of holes, then height. Effective weights of φ are Mᵀφ.
DUPLICATE = np.vstack([np.tile([1.0, 0.0], (NUM_COPIES, 1)), [[0.0, 1.0]]])  # [101, 2]


def observations(states):
    """Parameterisation 1's policy observations (features, mask) of the sampled states."""
    return {"features": states["features"], "mask": states["mask"]}


def duplicated(states):
    """Parameterisation 2's observations: features [n, A, 2] -> [n, A, 101] (numpy)."""
    return {"features": np.asarray(states["features"]) @ DUPLICATE.T, "mask": states["mask"]}


def effective(w):
    """Effective (holes, height) weights of either parameterisation (numpy)."""
    w = np.asarray(w)
    return w if w.shape[0] == 2 else DUPLICATE.T @ w


def make_objective(states):
    """J(w, obs) = mean over the states of Σ_a π_w(a|s) r̄(s, a), exact over actions."""
    def objective(w, obs):
        policy = gibbs_policy(w.shape[0])
        probs = jax.nn.softmax(jax.vmap(policy.dist, in_axes=(None, 0))(w, obs), axis=-1)
        return jnp.mean(jnp.sum(jnp.where(states["mask"], probs * states["reward"], 0.0), axis=-1))
    return objective


def natural_steps(objective, w, obs, max_kl, damping):
    """J(w) and trust-region natural steps at w: by pseudo-inverse of the explicit Fisher and by CG on
    ``kl_fvp``, each with the exact mean KL(π_w ‖ π_{w+Δw}) it makes."""
    dist = gibbs_policy(w.shape[0]).dist
    value, g = jax.value_and_grad(objective)(w, obs)
    fisher = natural.explicit_kl_fisher(dist, w, obs)
    x_pinv = natural.pinv_natural_gradient(g, fisher)
    step_pinv = x_pinv * jnp.sqrt(2.0 * max_kl / jnp.vdot(g, x_pinv))
    step_cg = natural.trust_region_step(g, natural.kl_fvp(dist, w, obs, damping), max_kl, cg_iters=10)
    kl = natural.mean_kl(dist, w, obs)
    return dict(value=value, pinv=step_pinv, cg=step_cg, kl_pinv=kl(w + step_pinv), kl_cg=kl(w + step_cg))


def learning_curve(w0, num_updates, update):
    """J before each of ``num_updates + 1`` updates; ``update(w) -> (J(w), new w)``; numpy."""
    w, js = w0, []
    for _ in range(num_updates + 1):
        value, w = update(w)
        js.append(float(value))
    return np.asarray(js)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", choices=sorted(SAMPLERS), default="synthetic")
    parser.add_argument("--fast", action="store_true", help="few states and updates (seconds)")
    parser.add_argument("--states", type=int, default=None, help="number of sampled states M")
    parser.add_argument("--updates", type=int, default=None)
    parser.add_argument("--lr", type=float, default=0.05, help="vanilla gradient step size")
    parser.add_argument("--max-kl", type=float, default=0.01, help="KL budget ε of the natural steps in (b)")
    parser.add_argument("--npg-step", type=float, default=0.1, help="natural gradient step size in (c)")
    parser.add_argument("--damping", type=float, default=1e-8, help="CG damping δ (F + δI)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=os.path.join("experiments", "out"))
    args = parser.parse_args(argv)
    num_states = args.states or (64 if args.fast else 512)
    num_updates = args.updates or (25 if args.fast else 150)
    print(common.hardware_line(common.hardware_record(measure_speed=not args.fast)), flush=True)
    t0 = time.perf_counter()

    with jax.enable_x64(True):
        states = SAMPLERS[args.env](args.seed, num_states)
        objective = make_objective(states)
        obs = {1: observations(states), 2: duplicated(states)}
        dim = {1: 2, 2: NUM_COPIES + 1}
        # Two points with the same policy in both parameterisations: the uniform policy, and an
        # arbitrary one whose holes weight is split unevenly over the 100 copies in φ.
        split = np.random.default_rng(args.seed).dirichlet(np.ones(NUM_COPIES))
        theta1 = np.array([-0.3, -0.2])
        points = {"uniform": {1: np.zeros(2), 2: np.zeros(dim[2])},
                  "theta=(-0.3,-0.2)": {1: theta1, 2: np.concatenate([theta1[0] * split, theta1[1:]])}}
        results = {}

        print(f"[{args.env}] M={num_states} states, A={states['mask'].shape[1]} placements, float64")
        print("\n(a) vanilla step  Δw = lr·∇J, effective weights (param 2 over param 1)")
        print(f"{'point':<20}{'Δholes p1':>12}{'Δholes p2':>12}{'ratio':>9}{'Δheight ratio':>15}")
        value_and_grad = jax.jit(jax.value_and_grad(objective))
        for name, w in points.items():
            d1 = args.lr * effective(value_and_grad(w[1], obs[1])[1])
            d2 = args.lr * effective(value_and_grad(w[2], obs[2])[1])
            ratio, ratio_h = float(d2[0] / d1[0]), float(d2[1] / d1[1])
            results.setdefault("vanilla_holes_ratio", []).append(ratio)
            results.setdefault("vanilla_height_ratio", []).append(ratio_h)
            print(f"{name:<20}{float(d1[0]):>12.4g}{float(d2[0]):>12.4g}{ratio:>9.3f}{ratio_h:>15.3f}")

        steps = jax.jit(lambda w, o: natural_steps(objective, w, o, args.max_kl, args.damping))
        print(f"\n(b) natural step (ε = {args.max_kl}): effective weights and measured KL, param 1 vs param 2")
        print(f"{'point':<20}{'method':<8}{'Δw_eff p1':>24}{'max|p1−p2|':>13}"
              f"{'KL p1':>11}{'KL p2':>11}{'|ΔKL|':>10}")
        for name, w in points.items():
            r1, r2 = steps(w[1], obs[1]), steps(w[2], obs[2])
            for method in ("pinv", "cg"):
                e1, e2 = effective(r1[method]), effective(r2[method])
                kl1, kl2 = float(r1["kl_" + method]), float(r2["kl_" + method])
                diff = float(np.max(np.abs(e1 - e2)))
                results.setdefault(f"natural_{method}_weight_diff", []).append(diff)
                results.setdefault(f"natural_{method}_kl_diff", []).append(abs(kl1 - kl2))
                results.setdefault(f"natural_{method}_kl", []).append(kl1)
                print(f"{name:<20}{method:<8}{np.array2string(e1, precision=5):>24}"
                      f"{diff:>13.2e}{kl1:>11.3e}{kl2:>11.3e}{abs(kl1 - kl2):>10.1e}")

        print(f"\n(c) learning curves, {num_updates} updates from the uniform policy: vanilla w += {args.lr}·∇J, "
              f"natural w += {args.npg_step}·F⁻¹∇J (CG)")
        def vanilla(w, o):
            value, g = value_and_grad(w, o)
            return value, w + args.lr * np.asarray(g)

        @jax.jit
        def natural_cg(w, o):  # Eq. 11.10.12 with a fixed step 1/(2λ) = --npg-step, F⁻¹g by CG
            dist = gibbs_policy(w.shape[0]).dist
            value, g = jax.value_and_grad(objective)(w, o)
            return value, natural.npg_update(w, g, natural.kl_fvp(dist, w, o, args.damping), args.npg_step)
        updates = {"vanilla": vanilla, "natural": natural_cg}
        curves = {}
        for rule_name, update in updates.items():
            for p in (1, 2):
                tc = time.perf_counter()
                curves[(rule_name, p)] = learning_curve(points["uniform"][p], num_updates,
                                                        lambda w: update(w, obs[p]))
                print(f"  {rule_name} param {p}: {time.perf_counter() - tc:.1f}s", flush=True)
        best = float(np.mean(np.max(np.where(states["mask"], states["reward"], -np.inf), axis=-1)))
        marks = sorted({0, 1, 5, num_updates // 4, num_updates // 2, num_updates})
        print(f"{'J after update':<22}" + "".join(f"{m:>9d}" for m in marks))
        for (rule_name, p), js in curves.items():
            print(f"{rule_name + ' param ' + str(p):<22}" + "".join(f"{js[m]:>9.4f}" for m in marks))
        print(f"{'best (greedy)':<22}{best:>9.4f}")
        gap = float(np.max(np.abs(curves[("natural", 1)] - curves[("natural", 2)])))
        gap_vanilla = float(np.max(np.abs(curves[("vanilla", 1)] - curves[("vanilla", 2)])))
        print(f"max over the curve of |J param 1 − J param 2|: natural {gap:.2e}, vanilla {gap_vanilla:.2e}")
        results.update(curves=curves, natural_curve_gap=gap, vanilla_curve_gap=gap_vanilla, best=best)

    os.makedirs(args.out, exist_ok=True)
    plt = common.pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    styles = {("vanilla", 1): "C0-", ("vanilla", 2): "C0--", ("natural", 1): "C1-", ("natural", 2): "C1:"}
    for key, js in curves.items():
        space = "θ∈R²" if key[1] == 1 else "φ∈R¹⁰¹"
        ax.plot(js, styles[key], label=f"{key[0]} gradient, param {key[1]} ({space})")
    ax.axhline(best, color="k", lw=0.5, label="greedy optimum")
    ax.set_xlabel("update")
    ax.set_ylabel("expected reward J")
    ax.set_title(f"§11.9–11.10 duplicated features (vanilla lr={args.lr}, natural step={args.npg_step})",
                 fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    name = "correlated_features.png" if args.env == "synthetic" else f"correlated_features_{args.env}.png"
    path = os.path.join(args.out, name)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    results["figure"] = path
    print(f"\nfigure: {path}   ({time.perf_counter() - t0:.1f}s)")
    return results


if __name__ == "__main__":
    main()
