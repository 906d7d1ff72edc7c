"""Tetris throughput: afterstate placements/s and game steps/s of pgjax's Tetris, beside Jumanji's.

Measured side by side in one run, on the same CPU affinity:
  1. placements/s of ``afterstate_features_batch`` on ``--batch`` random boards (each board's
     4·width placements; features, lines, masks and game-over flags summed so XLA must compute
     them; the dense [A, height, width] afterboards are left out, XLA then skips them);
  2. game steps/s of ``jax.vmap`` over ``--batch`` envs of a ``lax.scan`` of ``env.step`` with a
     uniformly random valid policy (``gibbs.sample`` with θ = 0), with auto-reset (Brax's
     AutoResetWrapper; both feature sets) and without (Dellacherie; and mask only, the obs
     features dropped so that XLA skips them: the game engine alone);
  3. the same for Jumanji's ``Tetris-v0`` (its VmapWrapper(AutoResetWrapper), and without), run
     as a subprocess in the separate venv ``benchmarks/.venv-jumanji`` (``--jumanji-python``).
Jumanji's step returns only an action mask; pgjax's also computes the features of every placement
of the next piece (the Gibbs policy's input): only the mask-only row is like for like.

    .venv/bin/python benchmarks/tetris.py                 # 10 x 20, < 3 min on 2 cores
    .venv/bin/python benchmarks/tetris.py --sizes 10x10   # Jumanji's default board
    .venv/bin/python benchmarks/tetris.py --fast          # tiny, no Jumanji (compile-bound, ~20 s)

The Jumanji venv (pinned: jumanji_pins.sh, constraints-jumanji.txt; `make bench` creates it):
    bash benchmarks/setup_venv.sh jumanji
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import time

import common  # standard library only at import: the Jumanji worker's venv has it too
from results import provenance  # standard library only, too

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_JUMANJI_PY = os.path.join(HERE, ".venv-jumanji", "bin", "python")


def _timeit(fn, args, repeats):
    """(compile+first call seconds, best seconds per call over ``repeats``); fn's output is blocked on."""
    import jax
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return first, best


def bench_placements(batch, height, width, feature_set, repeats):
    """Afterstate placements evaluated per second on ``batch`` random boards."""
    import jax
    import jax.numpy as jnp
    from pgjax.envs import tetris
    k_b, k_p = jax.random.split(jax.random.PRNGKey(0))
    boards = tetris.random_boards(k_b, batch, height, width)
    pieces = jax.random.randint(k_p, (batch,), 0, tetris.NUM_PIECES)

    @jax.jit
    def run(boards, pieces):  # the dense afterboards are not summed: XLA skips building them
        out = tetris.afterstate_features_batch(boards, pieces, feature_set)
        return jnp.sum(out.features) + jnp.sum(out.lines) + jnp.sum(out.mask & out.game_over)

    first, best = _timeit(run, (boards, pieces), repeats)
    return {"first_s": first, "s_per_call": best,
            "per_s": batch * tetris.num_actions(width) / best}


def bench_pgjax_env(batch, height, width, feature_set, steps, repeats, auto_reset, mask_only=False):
    """Game steps/s of pgjax's Tetris: vmap over ``batch`` envs of a scan of ``steps`` random valid steps.

    ``mask_only`` drops the obs features from the scan carry (XLA then skips computing them): the
    game engine alone, like Jumanji's step, which returns only an action mask (no auto-reset:
    Brax's wrapper would restore the features)."""
    import jax
    import jax.numpy as jnp
    from brax.envs.wrappers.training import AutoResetWrapper
    from pgjax.envs import tetris
    from pgjax.core.policies import gibbs_policy
    env = tetris.Tetris(width, height, feature_set)
    if auto_reset:
        env = AutoResetWrapper(env)
    policy = gibbs_policy(tetris.num_features(feature_set, width))
    theta = policy.init(None)  # θ = 0: uniform over valid placements; an argument, so never folded

    def act(theta, obs, key):
        if mask_only:
            return jax.random.categorical(key, jnp.where(obs["mask"], 0.0, -jnp.inf))
        return policy.sample(theta, obs, key)

    def strip(state):
        return state.replace(obs={"mask": state.obs["mask"]}) if mask_only else state

    def one(key, theta):
        k_reset, key = jax.random.split(key)

        def body(carry, _):
            state, key, lines, games = carry
            key, k_a = jax.random.split(key)
            state = strip(env.step(state, act(theta, state.obs, k_a)))
            return (state, key, lines + state.reward, games + state.done), None

        zero = jnp.zeros(())
        (state, _, lines, games), _ = jax.lax.scan(
            body, (strip(env.reset(k_reset)), key, zero, zero), None, length=steps)
        return lines, games, jnp.sum(state.pipeline_state.board)

    run = jax.jit(jax.vmap(one, in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(1), batch)
    first, best = _timeit(run, (keys, theta), repeats)
    lines, games, _ = run(keys, theta)
    return {"first_s": first, "s_per_call": best, "per_s": batch * steps / best,
            "lines_per_step": float(lines.sum() / (batch * steps)), "games": float(games.sum())}


def bench_jumanji_env(batch, height, width, steps, repeats, auto_reset):
    """Game steps/s of Jumanji's Tetris-v0 under its own vmap wrappers, random valid actions."""
    import jax
    import jax.numpy as jnp
    import jumanji
    from jumanji.wrappers import AutoResetWrapper, VmapWrapper
    env = jumanji.make("Tetris-v0", num_rows=height, num_cols=width, time_limit=10 ** 9)
    if auto_reset:
        env = AutoResetWrapper(env)
    env = VmapWrapper(env)

    def body(carry, _):
        state, obs, key, reward = carry
        key, k_a = jax.random.split(key)
        mask = obs.action_mask.reshape(batch, -1)
        flat = jax.random.categorical(k_a, jnp.where(mask, 0.0, -jnp.inf), axis=-1)
        action = jnp.stack([flat // width, flat % width], axis=-1)
        state, ts = env.step(state, action)
        return (state, ts.observation, key, reward + ts.reward), None

    @jax.jit
    def run(key):
        k_reset, key = jax.random.split(key)
        state, ts = env.reset(jax.random.split(k_reset, batch))
        (state, obs, _, reward), _ = jax.lax.scan(
            body, (state, ts.observation, key, jnp.zeros(batch)), None, length=steps)
        return reward, jnp.sum(obs.grid)

    first, best = _timeit(run, (jax.random.PRNGKey(1),), repeats)
    return {"first_s": first, "s_per_call": best, "per_s": batch * steps / best,
            "jax": jax.__version__, "jumanji": jumanji.__version__}


def _jumanji_subprocess(python, args):
    """Run the Jumanji measurements in their own venv; returns the worker's JSON dict or an error string."""
    if not os.path.exists(python):
        return f"no interpreter at {python} (run `bash benchmarks/setup_venv.sh jumanji`)"
    cmd = [python, os.path.abspath(__file__), "--jumanji-worker", "--batch", str(args.batch),
           "--steps", str(args.steps), "--repeats", str(args.repeats),
           "--sizes", *[f"{w}x{h}" for w, h in args.sizes]]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-1:] or ["(no stderr)"]
        return f"jumanji worker failed (rc {proc.returncode}): {tail[0]}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _parse_size(s):
    w, h = s.lower().split("x")
    return int(w), int(h)


# (obs features, auto-reset): the third drops the features, the game engine alone.
ENV_VARIANTS = (("dellacherie", True), ("bertsekas", True), ("dellacherie", False), (None, False))


def _variant(feature_set, auto_reset):
    obs = f"{feature_set} obs" if feature_set else "mask-only obs"
    return f"{obs}, {'auto' if auto_reset else 'no'}-reset"


def _plot(rows, path):
    plt = common.pyplot()
    env_rows = [r for r in rows if r[0].startswith("game steps/s")]
    fig, ax = plt.subplots(figsize=(7, 0.5 + 0.45 * len(env_rows)))
    labels, ours, peers = zip(*env_rows)
    y = range(len(env_rows))
    ax.barh([i + 0.2 for i in y], ours, height=0.4, label="pgjax")
    ax.barh([i - 0.2 for i in y], [p or 0 for p in peers], height=0.4, label="jumanji")
    ax.set_yticks(list(y), [lab.replace("game steps/s ", "") for lab in labels], fontsize=8)
    ax.set_xlabel("game steps / s")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--steps", type=int, default=50, help="scan length of each env rollout")
    p.add_argument("--repeats", type=int, default=2, help="timed calls after the first; best is kept")
    p.add_argument("--sizes", type=_parse_size, nargs="+", default=[(10, 20)],
                   help="board sizes WIDTHxHEIGHT")
    p.add_argument("--fast", action="store_true", help="tiny batch, one env variant, no Jumanji (seconds)")
    p.add_argument("--no-jumanji", action="store_true")
    p.add_argument("--jumanji-python", default=DEFAULT_JUMANJI_PY)
    p.add_argument("--jumanji-worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--out", default=os.path.join(HERE, "out"))
    args = p.parse_args(argv)
    variants = ENV_VARIANTS
    if args.fast:
        args.batch, args.steps, args.repeats, args.sizes, args.no_jumanji = 64, 10, 1, [(10, 20)], True
        variants = ENV_VARIANTS[:1]

    if args.jumanji_worker:  # runs inside the Jumanji venv: no pgjax imports here
        res = {}
        for w, h in args.sizes:
            for auto in (True, False):
                res[f"{w}x{h}/{'auto' if auto else 'bare'}"] = bench_jumanji_env(
                    args.batch, h, w, args.steps, args.repeats, auto)
        print(json.dumps(res))
        return res

    hw = common.hardware_record(measure_speed=not args.fast)
    print(common.hardware_line(hw), flush=True)
    print(f"batch={args.batch} steps={args.steps} repeats={args.repeats} (best of repeats)", flush=True)
    rows, results = [], {}
    for w, h in args.sizes:
        for fs in ("dellacherie", "bertsekas")[: 1 if args.fast else 2]:
            r = bench_placements(args.batch, h, w, fs, args.repeats)
            results[f"placements/{w}x{h}/{fs}"] = r
            print(f"  placements {w}x{h} {fs}: {r['per_s']:,.0f}/s (first call {r['first_s']:.1f} s)", flush=True)
            rows.append((f"afterstate placements/s {w}x{h} {fs}", r["per_s"], None))
        for fs, auto in variants:
            r = bench_pgjax_env(args.batch, h, w, fs or "dellacherie", args.steps, args.repeats, auto,
                                mask_only=fs is None)
            results[f"env/{w}x{h}/{_variant(fs, auto)}"] = r
            print(f"  env {w}x{h} {_variant(fs, auto)}: {r['per_s']:,.0f} steps/s (first call "
                  f"{r['first_s']:.1f} s)", flush=True)
    jum = None
    if not args.no_jumanji:
        print("  jumanji (subprocess, its own venv) ...", flush=True)
        jum = _jumanji_subprocess(args.jumanji_python, args)
        results["jumanji"] = jum
        if isinstance(jum, str):
            print("  " + jum, flush=True)
        else:
            v = next(iter(jum.values()))
            print(f"  jumanji {v['jumanji']} on jax {v['jax']}", flush=True)
    for w, h in args.sizes:
        for fs, auto in variants:
            ours = results[f"env/{w}x{h}/{_variant(fs, auto)}"]["per_s"]
            tag = "auto" if auto else "bare"
            peer = jum.get(f"{w}x{h}/{tag}", {}).get("per_s") if isinstance(jum, dict) else None
            rows.append((f"game steps/s {w}x{h} {_variant(fs, auto)}", ours, peer))

    print()
    print(f"| what (B={args.batch}) | pgjax | jumanji | pgjax / jumanji |")
    print("|---|---:|---:|---:|")
    for name, ours, peer in rows:
        peer_s = f"{peer:,.0f}" if peer else "-"
        ratio = f"{ours / peer:.2f}" if peer else "-"
        print(f"| {name} | {ours:,.0f} | {peer_s} | {ratio} |")
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "tetris.json"), "w") as f:
        json.dump({**provenance(__file__, argv), "hardware": hw, "args": vars(args), "results": results}, f, indent=1,
                  default=str)
    _plot(rows, os.path.join(args.out, "tetris.png"))
    print(f"wrote {os.path.join(args.out, 'tetris.json')} and tetris.png", flush=True)
    return results


if __name__ == "__main__":
    main()
