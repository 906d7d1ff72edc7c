"""The natural-gradient rows of ``pgjax reproduce`` (§11.9–11.11) can fail: each test checks a row's real
verdict, then plants a defect in the pgjax code the row checks (monkeypatched) and sees it turn to
**does not hold**."""
import jax
import jax.numpy as jnp
import optax
import pytest

from pgjax.agents import natural_updates
from pgjax.core import natural
from pgjax.lecture import cpi
from pgjax.studies import reproduce


def test_kl_quadratic_is_an_erratum_and_fails_when_the_kl_or_the_fvp_is_wrong(monkeypatch):
    assert reproduce.kl_quadratic(True)["verdict"] == reproduce.ERRATUM
    mean_kl = natural.mean_kl
    monkeypatch.setattr(natural, "mean_kl", lambda *a, **k: (lambda th: 2.0 * mean_kl(*a, **k)(th)))
    assert reproduce.kl_quadratic(True)["verdict"] == reproduce.FAILS        # a KL off by 2
    monkeypatch.setattr(natural, "mean_kl", mean_kl)
    kl_fvp = natural.kl_fvp
    monkeypatch.setattr(natural, "kl_fvp", lambda *a, **k: (lambda v: 1.01 * kl_fvp(*a, **k)(v)))
    assert reproduce.kl_quadratic(True)["verdict"] == reproduce.FAILS        # an FVP off by 1 %


def _forgets_the_fisher(make):
    """``empirical_natural_gradient`` fed zero scores: Ĝ = 0, so its step is (δI)⁻¹g, the vanilla direction."""
    def planted(*a, **k):
        tx = make(*a, **k)

        def update(grads, state, params=None, *, scores=None, **extra):
            return tx.update(grads, state, params, scores=jax.tree.map(jnp.zeros_like, scores), **extra)
        return optax.GradientTransformationExtraArgs(tx.init, update)
    return planted


_CG_RETURNS_G = (natural, "_natural_gradient", lambda grad, fvp, cg_iters, tol=1e-10: grad)


def _correlated_features_fails_with(monkeypatch, plants):
    for module, name, wrong in plants:
        with monkeypatch.context() as m:
            m.setattr(module, name, wrong)
            assert reproduce.correlated_features(True)["verdict"] == reproduce.FAILS, name


@pytest.mark.long   # three natural-gradient paths compiled per plant; ≈ 14 s cold
def test_correlated_features_holds_and_fails_when_cg_or_the_empirical_fisher_is_planted_wrong(monkeypatch):
    """CG returning g (the matrix-free path), and the empirical transform's scores zeroed, each turn it."""
    assert reproduce.correlated_features(True)["verdict"] == reproduce.HOLDS
    _correlated_features_fails_with(monkeypatch, [
        _CG_RETURNS_G,
        (natural_updates, "empirical_natural_gradient",
         _forgets_the_fisher(natural_updates.empirical_natural_gradient))])


@pytest.mark.long   # two more runs of the row: about 15 s on 2 cores
def test_correlated_features_fails_when_the_fvp_or_the_exact_solve_is_planted_wrong(monkeypatch):
    """An FVP that is the identity (no Fisher at all), and the pseudo-inverse solve skipped."""
    _correlated_features_fails_with(monkeypatch, [
        (natural, "kl_fvp", lambda dist_fn, params, obs, damping=0.0: (lambda v: v)),
        (natural, "pinv_natural_gradient", lambda grad, fisher_matrix, rcond=None: grad)])


def test_cg_holds_states_only_computed_numbers_and_fails_when_cg_does_nothing(monkeypatch):
    r = reproduce.cg_early_stopping(True)
    assert r["verdict"] == reproduce.HOLDS and ("rose from" in r["note"] or "fell at every" in r["note"])
    monkeypatch.setattr(*_CG_RETURNS_G)
    assert reproduce.cg_early_stopping(True)["verdict"] == reproduce.FAILS   # natural_gradient returns g


def test_cg_training_holds_and_fails_when_cg_returns_the_gradient(monkeypatch):
    assert reproduce.cg_in_training(True)["verdict"] == reproduce.HOLDS
    monkeypatch.setattr(*_CG_RETURNS_G)
    assert reproduce.cg_in_training(True)["verdict"] == reproduce.FAILS      # every k the vanilla step


def _cpi_bound_fails_with(monkeypatch, name, wrong):
    """``_run_cpi`` is a module-level jit whose trace is cached: the caches are cleared around the plant."""
    try:
        with monkeypatch.context() as m:
            m.setattr(cpi, name, wrong)
            jax.clear_caches()
            assert reproduce.cpi_bound(True)["verdict"] == reproduce.FAILS, name
    finally:
        jax.clear_caches()      # no planted trace survives for later tests


@pytest.mark.long   # the CPI row compiled per plant; ≈ 20 s cold
def test_cpi_bound_holds_and_fails_when_the_bound_loses_its_penalty(monkeypatch):
    """Theorem 4.1's bound without its −2α′γε/(1 − γ(1 − α′)) term is too large: steps miss it."""
    assert reproduce.cpi_bound(True)["verdict"] == reproduce.HOLDS
    bound = cpi.kl_lower_bound
    _cpi_bound_fails_with(monkeypatch, "kl_lower_bound", lambda adv, eps, a, gamma: bound(adv, 0.0 * eps, a, gamma))


@pytest.mark.long   # one more run of the row, recompiled: about 10 s on 2 cores
def test_cpi_bound_fails_when_the_mixture_jumps_to_the_greedy_policy(monkeypatch):
    """CPI's mixture planted as α = 0 (approximate policy iteration's jump): CPI no longer lowers J
    less often than API."""
    _cpi_bound_fails_with(monkeypatch, "kl_mixture", lambda pi, pi_prime, alpha_kl: pi_prime)


@pytest.mark.long   # two fast Tetris comparisons (2 seeds each): about 2 min on 2 cores, 4 under load
def test_tetris_npg_holds_and_fails_when_the_natural_step_forgets_the_fisher(monkeypatch):
    """Planted: the empirical NPG transform with its Fisher zeroed, so the 'natural' side takes
    KL-normalised vanilla steps; it must no longer beat the vanilla gradient by ×2 on every seed."""
    r = reproduce.tetris_natural_gradient(True)
    assert r["verdict"] == reproduce.HOLDS, r["measured"]
    monkeypatch.setattr(natural_updates, "empirical_natural_gradient",
                        _forgets_the_fisher(natural_updates.empirical_natural_gradient))
    r = reproduce.tetris_natural_gradient(True)
    assert r["verdict"] == reproduce.FAILS, r["measured"]
