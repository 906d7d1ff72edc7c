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


MC = ("reinforce", "reward_to_go", "baseline", "time_baseline", "eligibility")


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

