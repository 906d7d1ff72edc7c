"""Erratum rows: mathematical slips in the lecture's printed statements, each with two checks (the
corrected statement holds, the printed one does not), and the list of possible transcription
artefacts, which are not errata and not rows."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.core import estimators as est
from pgjax.core.policies import gibbs
from pgjax.lecture import exact, lqr
from pgjax.studies.reproduce.common import _tabular_problem, _visits, erratum_verdict, errata_verdict

EXACT, PRINTED = 1e-10, 1e-6
"""Tolerances (relative, float64): the corrected statement must hold to rounding (``EXACT``); the
printed one "holds" when it is within ``PRINTED``, loose enough that rounding cannot fake an erratum."""

QUOTED = ("0.88",)
"""Numbers the rows' text quotes rather than computes: the lecture's π(a₀|s) ≈ 0.88 (§11.8's example)."""


def _rel(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(np.asarray(b)))


# --- Eqs. 11.8.1–11.8.2: the factor T ------------------------------------------------------------

def _finite_horizon_checks(mdp, theta, T: int) -> dict:
    """Exact ∇J of the T-step tabular problem against Σ_t E_{s~p(·,t)} E_π[∇log π · Q_t] (corrected)
    and against E_{s~d} E_π[∇log π · Q] with d = (1/T) Σ_t p(s, t) as printed, Q read as Q_t (t
    uniform, the favourable reading) or as Q_0; the printed statement holds if either reading does."""
    pi = exact.policy_table(mdp, theta)
    p = _visits(mdp, pi, T)                                                        # [T, S]
    q, _ = exact.finite_horizon_values(mdp, theta, T)                              # [T, S, A]
    A = mdp.r.shape[1]
    score = jax.vmap(lambda f: jax.vmap(lambda a: gibbs.score(theta, f, a))(jnp.arange(A)))(mdp.features)
    g = exact.finite_horizon_gradient(mdp, theta, T)
    corrected = jnp.einsum("ts,sa,sad,tsa->d", p, pi, score, q)
    uniform_t = jnp.full((T,), 1.0 / T, p.dtype)
    printed_qt = jnp.einsum("t,ts,sa,sad,tsa->d", uniform_t, p, pi, score, q)
    printed_q0 = jnp.einsum("s,sa,sad,sa->d", uniform_t @ p, pi, score, q[0])
    e_qt, e_q0 = _rel(printed_qt, g), _rel(printed_q0, g)
    return dict(T=T, e_corrected=_rel(corrected, g), e_printed_qt=e_qt, e_printed_q0=e_q0,
                ratio=float(printed_qt @ g / (g @ g)),
                corrected_ok=_rel(corrected, g) < EXACT, printed_holds=min(e_qt, e_q0) < PRINTED)


def pgt_finite_horizon(fast: bool, out: str = "") -> dict:
    """Eqs. 11.8.1–11.8.2 with d = (1/T) Σ_t p(s, t): the finite-horizon theorem needs a factor T
    (and a time-indexed Q_t). One slip, two checks against the exact ∇J."""
    with jax.enable_x64(True):
        mdp, theta, T = _tabular_problem()
        mdp = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), mdp)
        c = _finite_horizon_checks(mdp, jnp.asarray(theta, jnp.float64), T)
    v = erratum_verdict(c["corrected_ok"], c["printed_holds"])
    return dict(reference=f"exact ∇J (jax.grad of the exact return) of the tabular MDP, T = {T}, float64",
                measured=f"corrected T·E_(t,s~p(·,t)) E_π[∇log π · Q_t] vs ∇J: rel. error {c['e_corrected']:.1e}; "
                         f"printed E_(s~d) E_π[∇log π · Q]: rel. error {c['e_printed_qt']:.2f} with Q = Q_t "
                         f"(its component along ∇J: {c['ratio']:.4f}·∇J; 1/T = {1 / T:.4f}), "
                         f"{c['e_printed_q0']:.2f} with Q = Q_0",
                verdict=v,
                note="Finite horizon: ∇J = Σ_t Σ_s p(s,t) Σ_a π(a|s) ∇log π(a|s) Q_t(s,a) = T·E_{t,s}[…] with "
                     "t uniform, so with d = (1/T)Σ_t p(s,t) the expectation needs the factor T, and Q the time "
                     "index. The printed form is the gradient of J/T, the average reward per step that the "
                     "sentence before Eq. 11.8.2 speaks of; the J of §11.4, whose gradient §11.8 starts from, is "
                     "the total. (The discounted infinite-horizon form, d_γ and Q^π, is Eq. 11.8.1 as written up "
                     "to (1 − γ)⁻¹: `pgjax.lecture.exact.policy_gradient_theorem`.)")


# --- §11.6 and §11.8: two notational slips --------------------------------------------------------

def expansion_problem(key, T: int, A: int, d: int):
    """A random Gibbs episode of T steps plus the step past it (call under enable_x64): features
    ``[T + 1, A, d]``, actions and rewards ``[T + 1]``, θ ``[d]``."""
    feats = jax.random.normal(key, (T + 1, A, d), jnp.float64)
    acts = jax.random.randint(jax.random.fold_in(key, 1), (T + 1,), 0, A)
    rew = jax.random.normal(jax.random.fold_in(key, 2), (T + 1,), jnp.float64)
    theta = jax.random.normal(jax.random.fold_in(key, 3), (d,), jnp.float64)
    return feats, acts, rew, theta


def _expansion_checks(feats, acts, rew, theta) -> dict:
    """§11.6's expansion Σ_t e_t·r_t of a T-step episode against the reward-to-go gradient
    (``estimators.reward_to_go_loss``): corrected with last term e_(T−1)·r(s_(T−1), a_(T−1)), printed
    with r(s_T, a_T), the reward one step past the episode (``rew`` has T + 1 entries, float64)."""
    T = acts.shape[0] - 1
    lp = lambda th: jax.vmap(gibbs.log_prob, (None, 0, 0))(th, feats[:T], acts[:T])
    traces = jnp.cumsum(jax.jacrev(lp)(theta), 0)                                  # e_t = Σ_(t'≤t) ∇log π_t'
    rtg = -jax.grad(lambda th: est.reward_to_go_loss(lp(th), rew[:T], jnp.zeros(T)))(theta)
    corrected = jnp.sum(rew[:T, None] * traces, 0)
    printed = jnp.sum(rew[:T - 1, None] * traces[:T - 1], 0) + rew[T] * traces[T - 1]
    e_c, e_p = _rel(corrected, rtg), _rel(printed, rtg)
    return dict(T=T, e_corrected=e_c, e_printed=e_p, corrected_ok=e_c < EXACT, printed_holds=e_p < PRINTED)


def _softmax_checks(f, theta) -> dict:
    """π(·|s) of ``gibbs.log_prob`` against the Boltzmann formula exp θf(s, a) / Σ_a′ exp θf(s, a′)
    evaluated in numpy (corrected), and the printed denominator Σ_a′ exp θf(s, a) against it."""
    f, theta = np.asarray(f, np.float64), np.asarray(theta, np.float64)
    z = np.exp(f @ theta)
    right = z / z.sum()
    printed = z / (f.shape[0] * z)                                   # Σ over a′ of a term without a′
    lib = np.exp([float(gibbs.log_prob(jnp.asarray(theta), jnp.asarray(f), a)) for a in range(f.shape[0])])
    e_c, e_p = float(np.max(np.abs(lib - right))), float(np.max(np.abs(printed - right)))
    return dict(pi_right=float(lib[0]), pi_printed=float(printed[0]), e_corrected=e_c, e_printed=e_p,
                corrected_ok=e_c < EXACT, printed_holds=e_p < PRINTED)


def notation_errata(fast: bool, out: str = "") -> dict:
    """Two notational slips, each with its two checks: (a) §11.6's expansion ends with r(s_T, a_T)
    where the episode's last reward is r(s_(T−1), a_(T−1)); (b) §11.8's softmax denominator sums
    exp θᵀf(s, a) over a′ where it must be f(s, a′)."""
    with jax.enable_x64(True):
        T = 12
        feats, acts, rew, theta = expansion_problem(jax.random.PRNGKey(0), T, 4, 3)
        a = _expansion_checks(feats, acts, rew, theta)
        f_ex, th_ex = [[3.0], [1.0]], [1.0]                             # §11.8's example
        b = _softmax_checks(f_ex, th_ex)
    va, vb = (erratum_verdict(c["corrected_ok"], c["printed_holds"]) for c in (a, b))
    return dict(reference="(a) the reward-to-go gradient (Eq. 11.5.1, `estimators.reward_to_go_loss`); (b) the "
                          f"Boltzmann policy in numpy, at the lecture's example θ = {th_ex[0]:g}, "
                          f"f(s, a₀) = {f_ex[0][0]:g}, f(s, a₁) = {f_ex[1][0]:g}, where the lecture reports "
                          "π(a₀|s) ≈ 0.88",
                measured=f"(a) Σ_(t≤T−1) e_t·r_t, last term r(s_(T−1), a_(T−1)), vs reward-to-go: rel. error "
                         f"{a['e_corrected']:.1e}; printed, last term r(s_T, a_T): {a['e_printed']:.2f} "
                         f"(T = {a['T']}) → {va}; (b) gibbs π(a₀|s) = {b['pi_right']:.4f}, off the formula with "
                         f"f(s, a′) by {b['e_corrected']:.1e}; printed f(s, a) in the denominator: "
                         f"π(a₀|s) = {b['pi_printed']:.4f}, off by {b['e_printed']:.2f} → {vb}",
                verdict=errata_verdict((va, vb)),
                note="§11.6: the expansion's last term is Σ_(t=0)^(T−1) ∇log π(a_t|s_t) r(s_(T−1), a_(T−1)); "
                     "§11.8: π(a|s) = exp θᵀf(s, a) / Σ_a′ exp θᵀf(s, a′) (as printed the denominator does not "
                     "depend on a′, so π(a|s) = 1/|A| whatever θ and f).")


# --- §11.3: the spurious 2 ------------------------------------------------------------------------

def _x_step_checks(A, B, Q, R, x0) -> dict:
    """The x_(T−2) step of §11.3 on a two-step problem (float64): jax.grad of the closed-loop cost
    J(x_(T−2)) under ``lqr.riccati``'s gains against 2Qx + Aᵀ∇_(x_(T−1))J and 2V_(T−2)x (corrected)
    and against the printed 2Qx + 2Aᵀ∇_(x_(T−1))J, with ∇_(x_(T−1))J = 2V_(T−1)x_(T−1) (Eq. 11.3.8)."""
    K, V = lqr.riccati(A, B, Q, R, 2)                        # T = 2: x_0 = x_(T−2), x_1 = x_(T−1)

    def cost(x):
        u0 = K[0] @ x
        x1 = A @ x + B @ u0
        u1 = K[1] @ x1
        return x @ Q @ x + u0 @ R @ u0 + x1 @ Q @ x1 + u1 @ R @ u1
    ref = jax.grad(cost)(x0)
    grad_x1 = 2 * V[1] @ (A @ x0 + B @ (K[0] @ x0))
    e_right = _rel(2 * Q @ x0 + A.T @ grad_x1, ref)
    e_v = _rel(2 * V[0] @ x0, ref)
    e_printed = _rel(2 * Q @ x0 + 2 * A.T @ grad_x1, ref)
    return dict(e_right=e_right, e_v=e_v, e_printed=e_printed,
                corrected_ok=max(e_right, e_v) < EXACT, printed_holds=e_printed < PRINTED)


def backprop_lqr_errata(fast: bool, out: str = "") -> dict:
    """§11.3's x_(T−2) step writes ∇_(x_(T−2))J = 2Qx + 2Aᵀ∇_(x_(T−1))J, where Eq. 11.3.5 (and the
    line after it) give Aᵀ∇_(x_(T−1))J: one slip, two checks against jax.grad of the cost-to-go."""
    with jax.enable_x64(True):
        s = lqr.double_integrator()
        A, B, Q, R = (jnp.asarray(v, jnp.float64) for v in (s.A, s.B, s.Q, s.R))
        c = _x_step_checks(A, B, Q, R, jnp.array([1.0, -2.0]))
    v = erratum_verdict(c["corrected_ok"], c["printed_holds"])
    return dict(reference=f"jax.grad of the two-step closed-loop LQR cost under `lqr.riccati`'s gains ({s.name})",
                measured=f"corrected ∇_(x_(T−2))J = 2Qx + Aᵀ∇_(x_(T−1))J: rel. error {c['e_right']:.1e}, "
                         f"= 2V_(T−2)x: {c['e_v']:.1e}; printed 2Qx + 2Aᵀ∇_(x_(T−1))J: {c['e_printed']:.2f}",
                verdict=v,
                note="In the x_(T−2) step (Eq. 11.3.11) Eq. 11.3.5 gives 2Qx + Aᵀ∇_(x_(T−1))J; the lecture's next "
                     "line, 2Qx + 2AᵀV_(T−1)(A + BK)x, is right, since ∇_(x_(T−1))J = 2V_(T−1)x_(T−1).")


# --- not errata: possible transcription artefacts --------------------------------------------------

class Transcription(NamedTuple):
    """A spot where the lecture as transcribed reads wrong but the source very likely was right: a
    lower-confidence list, kept apart from the errata (``row`` names the row whose equations it sits
    among; the report lists it when that row runs)."""
    row: str
    where: str
    printed: str
    meant: str
    why: str


POSSIBLE_TRANSCRIPTION_ARTEFACTS = (
    Transcription("backprop_lqr_errata", "§11.1, Eq. 11.1.6 (linear module)",
                  "∇_x J = (∂y/∂x)ᵀ \\quad ∇_y J = (dL/dy) w",
                  "∇_x J = (∂y/∂x)ᵀ ∇_y J = (dL/dy) w",
                  "a lost product: a spacing command (\\quad) stands where ∇_y J multiplies (∂y/∂x)ᵀ, so one chain "
                  "of equalities reads as two equations, the second false; the ∇_w J line below has the same "
                  "chain intact"),
    Transcription("backprop_lqr_errata", "§11.1, Eq. 11.1.10 (squared loss)",
                  "∇_y J = (∂z/∂y)ᵀ \\quad ∇_z J = (dL/dz)(y − x)",
                  "∇_y J = (∂z/∂y)ᵀ ∇_z J = (dL/dz)(y − x)",
                  "the same lost product as Eq. 11.1.6; Eq. 11.1.9 just above has it intact"),
    Transcription("backprop_lqr_errata", "§11.1, Eq. 11.1.12 (branch)",
                  "(∂y₂/∂y)ᵀ ∇_(y₂) J",
                  "(∂y₂/∂x)ᵀ ∇_(y₂) J",
                  "a one-letter subscript typo: Eq. 11.1.11 defines (∂y₂/∂x)ᵀ = I and the equation's own "
                  "result ∇_(y₁)J + ∇_(y₂)J uses it, so nothing in the mathematics depends on it"),
    Transcription("backprop_lqr_errata", "§11.3, Eq. 11.3.12 (the recursion)",
                  "K_(t−1)ᵀ R_t K_(t−1)",
                  "K_(t−1)ᵀ R K_(t−1)",
                  "a stray subscript: R is constant in the problem statement and in Eq. 11.3.11 just above; "
                  "a time-varying R_t would be a consistent generalisation, not a slip"),
    Transcription("notation", "§11.8, Eqs. 11.8.2–11.8.7",
                  "∇_θ log (π_θ(a|s) Q(s, a)), its bracket closed only by an empty \\right.",
                  "∇_θ log π_θ(a|s) · Q(s, a)",
                  "an unbalanced bracket: the parenthesis opened after log has no partner; in Eq. 11.8.5's first "
                  "sum, where it is balanced, it closes right after π_θ(a|s); the worked example evaluates "
                  "∇log π · Q"),
)
"""Possible transcription artefacts, not errata (lower confidence): each reads wrong as transcribed,
but a lost product, a bracket or a subscript explains it, and the derivation around it is right."""
