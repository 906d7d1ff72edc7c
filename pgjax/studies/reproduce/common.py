"""What the rows share: the verdicts, the claim record, the tabular problems and their samplers."""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.core.policies import gibbs
from pgjax.lecture import exact
from pgjax.studies import diagnostics


HOLDS, FAILS, ERRATUM = "holds", "does not hold", "erratum"


class Claim(NamedTuple):
    """One row of the report: where in the lecture, what it says, and the experiment that checks it."""
    section: str
    equation: str
    claim: str
    run: Callable[..., dict]   # (fast, out) -> {"reference", "measured", "verdict"[, "figure", "note"]}


def _pyplot():
    import matplotlib  # deferred: matplotlib is heavy and only the figures need it
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred with matplotlib, after choosing the Agg backend
    return plt


def _verdict(ok: bool) -> str:
    return HOLDS if ok else FAILS


def erratum_verdict(corrected_ok: bool, printed_holds: bool) -> str:
    """The verdict of one erratum from its two independent checks: FAILS when the corrected
    statement does not hold (the code that checks it is wrong, whatever the lecture says), else
    HOLDS when the printed statement holds too (there is no erratum), else ERRATUM."""
    if not corrected_ok:
        return FAILS
    return HOLDS if printed_holds else ERRATUM


def errata_verdict(verdicts) -> str:
    """A row that bundles several slips: FAILS if any slip fails, ERRATUM only if every slip is one,
    else HOLDS (some printed statement held, so the row's list of slips is not what was measured)."""
    verdicts = list(verdicts)
    if not verdicts or FAILS in verdicts:
        return FAILS
    return ERRATUM if all(v == ERRATUM for v in verdicts) else HOLDS


def _rows(env, methods, ns, batches, **kw):
    return {(diagnostics.label(r), r["N"]): r for r in diagnostics.diagnose(env, methods, ns, batches, **kw)}


def _tabular_episode(mdp, theta, T: int, key):
    """One T-step episode of the Gibbs policy θ on ``mdp``, sampled from its tables:
    ``(s, a, r, s_next)`` ``[T]`` each and ``log_probs(θ') -> [T]`` along it."""
    S = mdp.p0.shape[0]
    k0, key = jax.random.split(key)

    def step(s, kk):
        ka, ks = jax.random.split(kk)
        a = gibbs.sample(theta, mdp.features[s], ka)
        s2 = jax.random.choice(ks, S, p=mdp.P[s, a])
        return s2, (s, a, mdp.r[s, a], s2)
    _, (s, a, r, s2) = jax.lax.scan(step, jax.random.choice(k0, S, p=mdp.p0), jax.random.split(key, T))
    log_probs = lambda th: jax.vmap(lambda s_, a_: gibbs.log_prob(th, mdp.features[s_], a_))(s, a)
    return s, a, r, s2, log_probs


def _tabular_problem(T: int = 10):
    mdp = exact.random_mdp(jax.random.PRNGKey(0))
    theta = 0.5 * jax.random.normal(jax.random.PRNGKey(3), (mdp.features.shape[-1],))
    return mdp, theta, T


def _visits(mdp, pi, T):
    """p(s, t) ``[T, S]``: the state distribution at each step from p0 under the table ``pi``."""
    P_pi = jnp.einsum("sa,sax->sx", pi, mdp.P)
    return jax.lax.scan(lambda p, _: (p @ P_pi, p), mdp.p0, None, length=T)[1]


def _placements(n: int = 256, A: int = 10):
    """A one-step placement problem (float64; call under enable_x64): features (holes, height) of A
    placements in n states, mean reward −holes − ½·height, and the number of holes copies (100)."""
    rng = np.random.default_rng(0)   # numpy's draws: jax's Poisson sampler takes seconds to compile
    f = jnp.asarray(np.stack([rng.poisson(3.0, (n, A)), rng.integers(0, 20, (n, A))], -1), jnp.float64)
    return f, -f[..., 0] - 0.5 * f[..., 1], 100



def _absorbing_problem(T: int = 10):
    """The `unbiased` row's problem: ``exact.absorbing_mdp`` (one terminal state, episodes of a few
    steps), Gibbs weights θ and the sequence length T, so that several episodes end inside a sequence."""
    mdp = exact.absorbing_mdp(jax.random.PRNGKey(0))
    theta = 0.5 * jax.random.normal(jax.random.PRNGKey(3), (mdp.features.shape[-1],))
    return mdp, theta, T


def _draw(p, u):
    """The index i with cumsum(p)[i−1] ≤ u·Σp < cumsum(p)[i] (inverse CDF): a draw from ``p`` given
    u ~ U(0, 1); scaling u by Σp keeps a rounding error from landing on a trailing zero-probability entry."""
    return jnp.sum(jnp.cumsum(p) <= u * jnp.sum(p))


def _reset_sequences(mdp, theta, T: int, n: int, key):
    """n sequences of T steps of the Gibbs policy θ on ``mdp`` with auto-reset (as pgjax's rollouts):
    the step that enters a terminal state keeps its reward and has ``done = 1``, and the next step
    starts a fresh episode from p0. ``(s, a, r, done)`` ``[n, T]`` each, drawn by inverse CDF from
    the exact tables (uniforms drawn outside the scan: it compiles several times faster on CPU)."""
    pi, term = exact.policy_table(mdp, theta), exact.terminal_states(mdp)

    def one(u):
        def step(s, uu):
            a = _draw(pi[s], uu[0])
            s2 = _draw(mdp.P[s, a], uu[1])
            done = term[s2]
            return jnp.where(done, _draw(mdp.p0, uu[2]), s2), (s, a, mdp.r[s, a], done.astype(mdp.r.dtype))
        return jax.lax.scan(step, _draw(mdp.p0, u[0, 2]), u[1:])[1]
    return jax.vmap(one)(jax.random.uniform(key, (n, T + 1, 3), mdp.r.dtype))


def _episode_starts(mdp, theta, T: int):
    """``[T]``: the exact probability that an episode starts at step t of an auto-reset sequence
    (1 at t = 0), from the chain that sends the mass entering a terminal state back to p0."""
    pi = exact.policy_table(mdp, theta)
    P_pi = jnp.einsum("sa,sax->sx", pi, mdp.P)
    term = exact.terminal_states(mdp)

    def step(d, _):
        nxt = d @ P_pi
        ended = jnp.sum(jnp.where(term, nxt, 0.0))
        return jnp.where(term, 0.0, nxt) + ended * mdp.p0, ended
    _, ended = jax.lax.scan(step, mdp.p0, None, length=T - 1)
    return jnp.concatenate([jnp.ones(1, ended.dtype), ended])


def _episodic_gradient(mdp, theta, T: int):
    """What an estimator that restarts at episode ends (``done``) estimates on a T-step auto-reset
    sequence: Σ_t Pr(an episode starts at t) ∇J_{T−t}, J_n the exact n-step return of the absorbing
    MDP from p0 (``exact.finite_horizon_gradient``). Given its start (a stopping time) each episode's
    part of the estimate is that of a fresh episode of at most T − t steps, by the strong Markov property."""
    starts = jax.lax.stop_gradient(_episode_starts(mdp, theta, T))
    # p0ᵀV_t is J_{T−t} (V_t of finite_horizon_values has T − t steps to go): one gradient for all t
    return jax.grad(lambda th: starts @ (exact.finite_horizon_values(mdp, th, T)[1] @ mdp.p0))(theta)


def _sequence_gradient(mdp, theta, T: int):
    """∇ of E Σ_{t<T} r_t over the whole auto-reset sequence (episode ends ignored): what an estimator
    that did not restart at ``done`` would estimate; it differs from ``_episodic_gradient`` because
    when an episode ends moves the later episodes' starts."""
    term = exact.terminal_states(mdp)

    def J(th):
        pi = exact.policy_table(mdp, th)
        P_pi = jnp.einsum("sa,sax->sx", pi, mdp.P)
        r_pi = jnp.sum(pi * mdp.r, axis=1)

        def step(d, _):
            nxt = d @ P_pi
            return jnp.where(term, 0.0, nxt) + jnp.sum(jnp.where(term, nxt, 0.0)) * mdp.p0, d @ r_pi
        return jnp.sum(jax.lax.scan(step, mdp.p0, None, length=T)[1])
    return jax.grad(J)(theta)
