"""The erratum rows and the §11.1–11.3 rows of ``pgjax reproduce`` can fail: a defect planted in the
library code a row checks (monkeypatched) turns its verdict to "does not hold"; an erratum row reads
"holds" on an instance where the printed statement is true; the report lists the possible
transcription artefacts apart from the errata."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax.core import estimators as est
from pgjax.core.policies import gibbs
from pgjax.lecture import backprop, ddp, exact, lqr
from pgjax.studies import reproduce
from pgjax.studies.reproduce import common, errata_rows

HOLDS, FAILS, ERRATUM = reproduce.HOLDS, reproduce.FAILS, reproduce.ERRATUM


# --- the verdict helpers ----------------------------------------------------------------------------

def test_erratum_verdict_truth_table():
    """Where no library function computes the printed form (the rows compute it inline), its
    "holds" branch is shown here and on instances where the printed statement is true (below)."""
    assert common.erratum_verdict(True, False) == ERRATUM
    assert common.erratum_verdict(True, True) == HOLDS
    assert common.erratum_verdict(False, False) == FAILS
    assert common.erratum_verdict(False, True) == FAILS          # broken code hides any erratum


def test_errata_verdict_of_a_bundle_needs_every_slip():
    assert common.errata_verdict([ERRATUM, ERRATUM]) == ERRATUM
    assert common.errata_verdict([ERRATUM, HOLDS]) == HOLDS
    assert common.errata_verdict([ERRATUM, FAILS]) == FAILS
    assert common.errata_verdict([HOLDS, FAILS]) == FAILS
    assert common.errata_verdict([]) == FAILS


# --- pgt_finite_horizon: the factor T ----------------------------------------------------------------

def test_pgt_finite_horizon_is_an_erratum():
    assert reproduce.pgt_finite_horizon(True)["verdict"] == ERRATUM


@pytest.mark.parametrize("plant", ["q_time_reversed", "discounted_gradient", "score_sign"])
def test_pgt_finite_horizon_fails_on_wrong_values_gradient_or_score(monkeypatch, plant):
    if plant == "q_time_reversed":        # the backward scan's time order lost
        values = exact.finite_horizon_values
        monkeypatch.setattr(exact, "finite_horizon_values",
                            lambda *a, **k: tuple(x[::-1] for x in values(*a, **k)))
    elif plant == "discounted_gradient":  # the reference ∇J of a discounted return
        grad = exact.finite_horizon_gradient
        monkeypatch.setattr(exact, "finite_horizon_gradient", lambda mdp, th, T, gamma=1.0: grad(mdp, th, T, 0.9))
    else:                                 # ∇log π = E_π[f] − f
        score = gibbs.score
        monkeypatch.setattr(gibbs, "score", lambda *a, **k: -score(*a, **k))
    assert reproduce.pgt_finite_horizon(True)["verdict"] == FAILS


def test_pgt_finite_horizon_holds_at_t_1_where_the_factor_t_is_1(monkeypatch):
    """With T = 1 the printed E_d[∇log π · Q] is ∇J: the row must then say there is no erratum."""
    mdp, theta, _ = common._tabular_problem()
    monkeypatch.setattr(errata_rows, "_tabular_problem", lambda: (mdp, theta, 1))
    assert reproduce.pgt_finite_horizon(True)["verdict"] == HOLDS


# --- notation: r(s_(T−1), a_(T−1)) and the softmax's f(s, a′) ---------------------------------------------

def test_notation_is_two_errata_and_shows_both_checks_per_slip():
    r = reproduce.notation_errata(True)
    assert r["verdict"] == ERRATUM and r["measured"].count("→ erratum") == 2, r["measured"]


def test_notation_fails_on_a_wrong_reward_to_go(monkeypatch):
    rtg_loss = est.reward_to_go_loss       # G_t without its own reward r_t
    monkeypatch.setattr(est, "reward_to_go_loss", lambda lp, r, done, *a, **k: rtg_loss(lp, r, done, *a, **k)
                        + jnp.sum(lp * jax.lax.stop_gradient(r)))
    assert reproduce.notation_errata(True)["verdict"] == FAILS


def test_notation_fails_on_a_wrong_gibbs_log_prob(monkeypatch):
    monkeypatch.setattr(gibbs, "log_prob", lambda th, f, a, mask=None: jax.nn.log_softmax(2.0 * (f @ th))[a])
    assert reproduce.notation_errata(True)["verdict"] == FAILS


def test_notation_slips_hold_where_the_printed_forms_are_true():
    """(a) with r(s_T, a_T) = r(s_(T−1), a_(T−1)) and (b) with equal features, the printed forms are
    true: each slip's verdict is then "holds", and so is the bundle's."""
    with jax.enable_x64(True):
        T = 6
        feats, acts, rew, theta = errata_rows.expansion_problem(jax.random.PRNGKey(1), T, 3, 2)
        checks = [errata_rows._expansion_checks(feats, acts, rew, theta),
                  errata_rows._expansion_checks(feats, acts, rew.at[T].set(rew[T - 1]), theta),
                  errata_rows._softmax_checks([[3.0], [1.0]], [1.0]),
                  errata_rows._softmax_checks([[2.0], [2.0]], [1.0])]
    v = [common.erratum_verdict(c["corrected_ok"], c["printed_holds"]) for c in checks]
    assert v == [ERRATUM, HOLDS, ERRATUM, HOLDS], (v, checks)
    assert common.errata_verdict([v[1], v[3]]) == HOLDS


# --- backprop_lqr_errata: the spurious 2 --------------------------------------------------------------

def _riccati_without_krk(A, B, Q, R, horizon, Qf=None):
    """The recursion with V_t = Q + (A + BK)ᵀV(A + BK): the KᵀRK term dropped."""
    V, Ks, Vs = jnp.zeros_like(Q), [], []
    for _ in range(horizon):
        K = -jnp.linalg.solve(R + B.T @ V @ B, B.T @ V @ A)
        V = Q + (A + B @ K).T @ V @ (A + B @ K)
        Ks.append(K)
        Vs.append(V)
    return jnp.stack(Ks[::-1]), jnp.stack(Vs[::-1])


def test_backprop_lqr_errata_is_an_erratum():
    assert reproduce.backprop_lqr_errata(True)["verdict"] == ERRATUM


@pytest.mark.parametrize("plant", ["no_KRK", "gain_sign"])
def test_backprop_lqr_errata_fails_when_riccati_is_wrong(monkeypatch, plant):
    riccati = lqr.riccati
    wrong = _riccati_without_krk if plant == "no_KRK" else (lambda *a, **k: (lambda K, V: (-K, V))(*riccati(*a, **k)))
    monkeypatch.setattr(lqr, "riccati", wrong)
    assert reproduce.backprop_lqr_errata(True)["verdict"] == FAILS


def test_backprop_lqr_errata_holds_when_a_is_zero(monkeypatch):
    """With A = 0 the term Aᵀ∇_(x_(T−1))J vanishes, so the printed 2Aᵀ is right too: no erratum."""
    s = lqr.double_integrator()
    monkeypatch.setattr(lqr, "double_integrator", lambda: s._replace(name="dead", A=np.zeros_like(s.A)))
    assert reproduce.backprop_lqr_errata(True)["verdict"] == HOLDS


# --- the §11.1–11.3 rows ---------------------------------------------------------------------------------

def test_backprop_holds_and_fails_when_relu_passes_gradients_everywhere(monkeypatch):
    assert reproduce.backprop_modules(True)["verdict"] == HOLDS
    monkeypatch.setattr(backprop, "RELU", backprop.RELU._replace(backward=lambda inputs, cts: cts))
    assert reproduce.backprop_modules(True)["verdict"] == FAILS


def _adjoint_with_spurious_2(problem, x0, u):
    """The adjoint recursion as the x_(T−2) step prints it: λ_t = 2Qx_t + 2Aᵀλ_(t+1)."""
    xs = lqr.rollout_open_loop(problem, x0, u)
    lam, grads = jnp.zeros_like(x0), []
    for t in reversed(range(u.shape[0])):
        grads.append(2 * problem.R @ u[t] + problem.B.T @ lam)
        lam = 2 * problem.Q @ xs[t] + 2 * problem.A.T @ lam
    return jnp.stack(grads[::-1])


def test_lqr_gradient_holds_and_fails_with_the_printed_spurious_2(monkeypatch):
    assert reproduce.lqr_open_loop_gradient(True)["verdict"] == HOLDS
    monkeypatch.setattr(lqr, "open_loop_adjoint_grad", _adjoint_with_spurious_2)
    assert reproduce.lqr_open_loop_gradient(True)["verdict"] == FAILS


def test_riccati_holds_and_fails_on_a_wrong_recursion_or_fixed_point(monkeypatch):
    assert reproduce.riccati_from_gradients(True)["verdict"] == HOLDS
    monkeypatch.setattr(lqr, "riccati", _riccati_without_krk)
    assert reproduce.riccati_from_gradients(True)["verdict"] == FAILS
    monkeypatch.undo()
    infinite = lqr.infinite_horizon
    monkeypatch.setattr(lqr, "infinite_horizon", lambda *a, **k: (lambda K, P: (K, P + 1e-6 * P))(*infinite(*a, **k)))
    assert reproduce.riccati_from_gradients(True)["verdict"] == FAILS


def test_ddp_linear_holds_and_fails_on_a_wrong_feedback_gain(monkeypatch):
    assert reproduce.ddp_linear_is_riccati(True)["verdict"] == HOLDS
    backward = ddp.backward_pass

    def wrong(*a, **k):                   # the feedback K of the backward pass 10 % short
        kk, K, dv, ok = backward(*a, **k)
        return kk, 0.9 * K, dv, ok
    monkeypatch.setattr(ddp, "backward_pass", wrong)
    assert reproduce.ddp_linear_is_riccati(True)["verdict"] == FAILS


@pytest.mark.long   # twelve DDP solves and the whole row on T = 100: about 60 s on 2 cores
def test_ddp_pendulum_s_model_check_fails_on_a_wrong_second_order_term(monkeypatch):
    """The row's check that can fail (it replaced "monotone", which the line search guarantees):
    DDP's predicted cost change ΔJ(α) = α·dV₀ + α²·dV₁ matches the actual one at α = 0.1; with dV₁
    planted twice too large it does not."""
    with jax.enable_x64(True):
        x0, u0 = jnp.zeros(2), jnp.zeros((100, 1))
        good = reproduce._model_ratios(x0, u0, True, iterates=(5,), steps=(0.1,))[0.1]
        backward = ddp.backward_pass

        def wrong(*a, **k):
            kk, K, dv, ok = backward(*a, **k)
            return kk, K, dv.at[1].multiply(2.0), ok
        monkeypatch.setattr(ddp, "backward_pass", wrong)
        bad = reproduce._model_ratios(x0, u0, True, iterates=(5,), steps=(0.1,))[0.1]
    assert abs(good[0] - 1) < 0.01 and abs(bad[0] - 1) > 0.01, (good, bad)
    assert reproduce.ddp_pendulum(True)["verdict"] == FAILS                 # the whole row, planted


def test_fazel_lqr_holds_and_fails_when_gauss_newton_is_not_gauss_newton(monkeypatch):
    """With m = 2 the Gauss–Newton direction differs from the natural gradient, so the row's
    "Gauss–Newton fastest" can fail: planted as the natural direction at η = ½, it does."""
    assert reproduce.fazel_lqr(True)["verdict"] == HOLDS
    natural = lqr.natural_policy_gradient
    monkeypatch.setattr(lqr, "gauss_newton_step", lambda *a: natural(*a))
    assert reproduce.fazel_lqr(True)["verdict"] == FAILS


# --- the report: errata apart from possible transcription artefacts -----------------------------------

def test_report_lists_transcription_artefacts_apart_and_only_beside_their_rows():
    rows = [dict(name=n, claim=reproduce.CLAIMS[n].claim, section="§0", equation="", reference="",
                 measured="", verdict=v, seconds=0.0)
            for n, v in (("notation", ERRATUM), ("riccati", HOLDS))]
    text = reproduce.report(rows, fast=True)
    head = "## Possible transcription artefacts (not errata; lower confidence)"
    assert head in text and "two independent checks per slip" in text
    listed = text.split(head)[1]
    assert "Eqs. 11.8.2–11.8.7" in listed and "Eq. 11.1.6" not in listed     # only the notation row's
    alone = reproduce.report(rows[1:], fast=True)
    assert head not in alone and "two independent checks" not in alone
    every = {t.where for t in errata_rows.POSSIBLE_TRANSCRIPTION_ARTEFACTS}
    assert {"§11.1, Eq. 11.1.6 (linear module)", "§11.1, Eq. 11.1.10 (squared loss)"} <= every


def test_the_claims_count_the_slips_that_remain():
    assert reproduce.CLAIMS["backprop_lqr_errata"].claim.startswith("one slip")
    assert reproduce.CLAIMS["notation"].claim.startswith("two notational slips")
    assert "11.1.6" not in reproduce.CLAIMS["backprop_lqr_errata"].equation
    assert "11.8.2" not in reproduce.CLAIMS["notation"].equation

