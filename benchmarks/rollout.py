"""Rollout overhead: pgjax's recorded rollout vs a bare ``lax.scan`` of ``env.step``, same batch.

Both scan ``num_steps`` of ``jax.vmap(env.step)`` over B envs with Gaussian random actions; the
pgjax side goes through ``pgjax.agents.rollout.rollout`` with a random-action ``Policy`` and records the
full ``Trajectory`` (obs, action, reward, log-prob, flags, true next obs, time). A third column
adds a 2×32 MLP Gaussian policy (what training uses) for reference. Ratios are measured side by
side in one process; outputs depend on the final physics state and are blocked on.

    python benchmarks/rollout.py [--envs inverted_pendulum ant] [--batch 512] [--steps 100]
"""
from __future__ import annotations

import argparse
import time

import common
import jax
import jax.numpy as jnp

from pgjax import envs
from pgjax.core.policies import Policy, gaussian_mlp_policy
from pgjax.core.policies.gaussian import diag_gaussian_log_prob
from pgjax.agents.rollout import clip_to_box, reset, rollout


def random_policy(action_size: int) -> Policy:
    """N(0, I) actions, independent of the observation (matches the bare loop's actions)."""
    zero = jnp.zeros((action_size,))
    return Policy(init=lambda k: (), log_prob=lambda p, o, a: diag_gaussian_log_prob(zero, zero, a),
                  sample=lambda p, o, k: jax.random.normal(k, (action_size,)),
                  entropy=lambda p, o: jnp.zeros(()), mode=lambda p, o: zero, dist=None, discrete=False)


def bare_scan(env, state, key, num_steps, action_size):
    step = jax.vmap(env.step)

    def body(s, k):
        keys = jax.random.split(k, s.reward.shape[0])
        a = jax.vmap(lambda kk: jax.random.normal(kk, (action_size,)))(keys)
        s = step(s, clip_to_box(a))
        return s, s.reward

    s, r = jax.lax.scan(body, state, jax.random.split(key, num_steps))
    return jnp.sum(s.obs) + jnp.sum(r)


def pgjax_scan(env, policy, params, state, key, num_steps):
    s, tr = rollout(env, policy, params, state, key, num_steps, clip_to_box)
    return (jnp.sum(s.obs) + jnp.sum(tr.reward) + jnp.sum(tr.log_prob) + jnp.sum(tr.next_obs[-1])
            + jnp.sum(tr.obs[-1]))


def interleaved_best(calls, reps):
    """Best-of-``reps`` wall time of each ``(fn, args)``, the calls alternating rep by rep.

    Alternating spreads background load evenly over the contenders, so their ratio is fairer than
    timing one after the other.
    """
    for fn, args in calls:
        jax.block_until_ready(fn(*args))  # compile + warm
    best = [float("inf")] * len(calls)
    for _ in range(reps):
        for i, (fn, args) in enumerate(calls):
            t = time.perf_counter()
            jax.block_until_ready(fn(*args))
            best[i] = min(best[i], time.perf_counter() - t)
    return best


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=["inverted_pendulum", "ant"])
    p.add_argument("--backend", default="mjx")
    p.add_argument("--batch", type=int, default=512)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--reps", type=int, default=3)
    a = p.parse_args(argv)
    print(common.hardware_line(common.hardware_record()), flush=True)
    print(f"B={a.batch}, T={a.steps}, backend={a.backend}, best of {a.reps} interleaved reps")
    rows = []
    for name in a.envs:
        env = envs.make(name, episode_length=1000, backend=a.backend)
        m = env.action_size
        state = jax.jit(reset, static_argnums=(0, 2))(env, jax.random.PRNGKey(0), a.batch)
        key = jax.random.PRNGKey(1)
        print(f"[{name}] compiling and timing ...", flush=True)
        bare = jax.jit(bare_scan, static_argnums=(0, 3, 4))
        rp = random_policy(m)
        rec = jax.jit(pgjax_scan, static_argnums=(0, 1, 5))
        mlp = gaussian_mlp_policy(env.observation_size, m, (32, 32))
        t_bare, t_rec, t_mlp = interleaved_best(
            [(bare, (env, state, key, a.steps, m)), (rec, (env, rp, (), state, key, a.steps)),
             (rec, (env, mlp, mlp.init(jax.random.PRNGKey(2)), state, key, a.steps))], a.reps)
        n = a.batch * a.steps
        rows.append((name, n / t_bare, n / t_rec, n / t_mlp))
        print(f"[{name}] bare {n / t_bare:,.0f} steps/s, pgjax {n / t_rec:,.0f}, pgjax+MLP {n / t_mlp:,.0f}",
              flush=True)
    print()
    print(common.markdown_table(
        ["env", "bare scan steps/s", "pgjax rollout steps/s", "ratio", "with 2×32 MLP policy", "ratio"],
        [[name, f"{b:,.0f}", f"{r:,.0f}", f"{r / b:.3f}", f"{mm:,.0f}", f"{mm / b:.3f}"]
         for name, b, r, mm in rows]))


if __name__ == "__main__":
    main()
