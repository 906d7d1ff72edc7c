"""Cost of matrix-free Fisher-vector products (pgjax.core.natural) relative to one policy gradient.

For MLP policies from ~10³ to ~10⁶ parameters on a fixed batch of N observations, times side by side
in one run (interleaved repetitions, AOT-compiled with jit, block_until_ready):

  grad      ∇θ (1/N) Σ log π(a_i|s_i) Â_i          (the policy gradient the FVP is used with)
  emp-FVP   empirical_fvp(...)(v), built + applied  (Eq. 11.10.11, (1/N) Jᵀ(J v))
  KL-FVP    kl_fvp(...)(v), built + applied         (Hessian of the mean KL, forward-over-reverse)
  GN-KL-FVP gauss_newton_kl_fvp(...)(v)             (the same product as Jᵀ M J v)
  NPG-CG10  grad + natural_gradient(grad, kl_fvp, cg_iters=10), a whole natural direction
            (-GN: with gauss_newton_kl_fvp); jax's cg makes cg_iters + 1 products
  explicit  explicit_empirical_fisher (a [P, P] matrix), only where P ≤ --explicit-max

(min over repetitions; medians are saved too) and XLA's compiled temp memory
(``jit(f).lower(...).compile().memory_analysis()``). The goal is FVP ≤ 3× grad and memory O(P)
(no P² term). Outputs are the computed pytrees, so XLA keeps the work.

    python benchmarks/fisher.py [--fast] [--policy categorical|gaussian] [--out benchmarks/out]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import common
import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree
from results import provenance

from pgjax.core import natural
from pgjax.core.policies import categorical_mlp_policy, gaussian_mlp_policy

OBS_SIZE, NUM_ACTIONS = 32, 8
# two hidden layers of width h: P = h² + 42h + 8 -> 1.2e3, 4.3e3, 1.0e5, 1.0e6
WIDTHS_FULL = (20, 48, 300, 980)
WIDTHS_FAST = (48,)


def make_case(policy_name, width, batch, key):
    """Policy, params, a batch (obs, actions, advantages) and a direction v like params."""
    if policy_name == "categorical":
        policy = categorical_mlp_policy(OBS_SIZE, NUM_ACTIONS, hidden=(width, width))
    else:
        policy = gaussian_mlp_policy(OBS_SIZE, NUM_ACTIONS, hidden=(width, width))
    keys = jax.random.split(key, 5)
    params = policy.init(keys[0])
    obs = jax.random.normal(keys[1], (batch, OBS_SIZE))
    actions = jax.vmap(policy.sample, (None, 0, 0))(params, obs, jax.random.split(keys[2], batch))
    adv = jax.random.normal(keys[3], (batch,))
    flat, unravel = ravel_pytree(params)
    v = unravel(jax.random.normal(keys[4], flat.shape))
    return policy, (params, obs, actions, adv, v), flat.size


def make_functions(policy, num_params, explicit_max, with_cg=True):
    """The functions to time, each of (params, obs, actions, adv, v)."""
    def pg_loss(p, obs, actions, adv):
        return jnp.mean(jax.vmap(policy.log_prob, (None, 0, 0))(p, obs, actions) * adv)

    fns = {
        "grad": lambda p, o, a, adv, v: jax.grad(pg_loss)(p, o, a, adv),
        "emp-FVP": lambda p, o, a, adv, v: natural.empirical_fvp(policy.log_prob, p, o, a)(v),
        "KL-FVP": lambda p, o, a, adv, v: natural.kl_fvp(policy.dist, p, o)(v),
        "GN-KL-FVP": lambda p, o, a, adv, v: natural.gauss_newton_kl_fvp(policy.dist, p, o)(v),
    }
    if with_cg:  # the slowest to compile: left out of --fast
        fns["NPG-CG10"] = lambda p, o, a, adv, v: natural.natural_gradient(
            jax.grad(pg_loss)(p, o, a, adv), natural.kl_fvp(policy.dist, p, o, damping=1e-3), cg_iters=10)
        fns["NPG-CG10-GN"] = lambda p, o, a, adv, v: natural.natural_gradient(
            jax.grad(pg_loss)(p, o, a, adv), natural.gauss_newton_kl_fvp(policy.dist, p, o, damping=1e-3),
            cg_iters=10)
    if num_params <= explicit_max:
        fns["explicit"] = lambda p, o, a, adv, v: natural.explicit_empirical_fisher(policy.log_prob, p, o, a)
    return fns


def compile_all(fns, args):
    """Ahead-of-time compiled executables and their XLA temp bytes (None where not reported)."""
    compiled, temp = {}, {}
    for name, f in fns.items():
        compiled[name] = jax.jit(f).lower(*args).compile()
        try:
            temp[name] = int(compiled[name].memory_analysis().temp_size_in_bytes)
        except Exception:  # memory_analysis is optional per backend
            temp[name] = None
    return compiled, temp


def time_functions(compiled, args, reps):
    """Min and median seconds per call over ``reps`` repetitions interleaved across the functions."""
    for f in compiled.values():  # warm up
        jax.block_until_ready(f(*args))
    times = {name: [] for name in compiled}
    for _ in range(reps):
        for name, f in compiled.items():
            t = time.perf_counter()
            jax.block_until_ready(f(*args))
            times[name].append(time.perf_counter() - t)
    return ({name: min(ts) for name, ts in times.items()},
            {name: statistics.median(ts) for name, ts in times.items()})


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fast", action="store_true", help="one size (P = 4328), no CG columns, few repetitions")
    parser.add_argument("--policy", choices=("categorical", "gaussian"), default="categorical")
    parser.add_argument("--batch", type=int, default=256, help="N observations")
    parser.add_argument("--reps", type=int, default=None)
    parser.add_argument("--explicit-max", type=int, default=5000, help="largest P for the explicit Fisher")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=os.path.join("benchmarks", "out"))
    args = parser.parse_args(argv)
    widths = WIDTHS_FAST if args.fast else WIDTHS_FULL
    reps = args.reps or (5 if args.fast else 7)
    hw = common.hardware_record(measure_speed=not args.fast)
    print(common.hardware_line(hw), flush=True)
    t0 = time.perf_counter()
    print(f"jax {jax.__version__}, float32, {args.policy} MLP {OBS_SIZE}->h->h->{NUM_ACTIONS}, N={args.batch}, "
          f"min of {reps} interleaved reps (the machine is shared: min is the least disturbed run)")
    rows = []
    for width in widths:
        tw = time.perf_counter()
        policy, case, num_params = make_case(args.policy, width, args.batch, jax.random.PRNGKey(args.seed))
        compiled, mem = compile_all(make_functions(policy, num_params, args.explicit_max,
                                                      with_cg=not args.fast), case)
        secs, median = time_functions(compiled, case, reps)
        rows.append(dict(width=width, params=num_params, seconds=secs, median_seconds=median, temp_bytes=mem))
        print(f"  h={width:<4d} P={num_params:<8d} done in {time.perf_counter() - tw:.1f}s", flush=True)

    names = ["grad", "emp-FVP", "KL-FVP", "GN-KL-FVP", "NPG-CG10", "NPG-CG10-GN", "explicit"]
    print("\ntime per call (ms, min over reps) and ratio to one gradient")
    print(f"{'P':>9}" + "".join(f"{n:>19}" for n in names))
    for r in rows:
        g = r["seconds"]["grad"]
        cells = [f"{1e3 * g:>19.3f}"]
        for n in names[1:]:
            s = r["seconds"].get(n)
            cells.append(f"{'—':>19}" if s is None else f"{1e3 * s:>10.3f} ({s / g:5.2f}×)")
        print(f"{r['params']:>9d}" + "".join(cells))

    print("\nXLA temp memory (MB) and temp / parameter bytes (4P)")
    print(f"{'P':>9}" + "".join(f"{n:>19}" for n in names))
    for r in rows:
        cells = []
        for n in names:
            b = r["temp_bytes"].get(n)
            cells.append(f"{'—':>19}" if b is None else f"{b / 2**20:>10.2f} ({b / (4 * r['params']):5.1f}×)")
        print(f"{r['params']:>9d}" + "".join(cells))

    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, f"fisher_{args.policy}{'_fast' if args.fast else ''}.json")
    with open(path, "w") as f:
        json.dump(dict(**provenance(__file__, argv), hardware=hw, batch=args.batch, policy=args.policy, reps=reps,
                       rows=rows), f, indent=1)

    plt = common.pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    ps = [r["params"] for r in rows]
    for n in names[1:6]:
        if all(n in r["seconds"] for r in rows):
            ax.plot(ps, [r["seconds"][n] / r["seconds"]["grad"] for r in rows], "o-", label=n)
    ax.axhline(3.0, color="k", lw=0.5, ls="--", label="goal: 3× grad")
    ax.set_xscale("log")
    ax.set_xlabel("parameters P")
    ax.set_ylabel("time / one gradient")
    ax.set_title(f"{args.policy} MLP, N={args.batch}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig_path = os.path.join(args.out, f"fisher_{args.policy}{'_fast' if args.fast else ''}.png")
    fig.savefig(fig_path, dpi=120)
    plt.close(fig)
    print(f"\nwrote {path} and {fig_path}   ({time.perf_counter() - t0:.1f}s)")
    return rows


if __name__ == "__main__":
    main()
