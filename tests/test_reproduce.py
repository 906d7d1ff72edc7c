"""``pgjax reproduce``: the claim table, its report and its door. The cheap claims run here and the
whole ``--fast`` report by hand (it takes minutes); each claim's reference is independent of the
code it checks (scipy, jax.grad, finite differences, pgjax.lecture.exact)."""
import pytest

from pgjax.studies import reproduce
from pgjax.cli import main


def test_cheap_claims_write_a_report_row_each_with_its_command(tmp_path, capsys):
    names = ["riccati", "ddp_linear", "alg21_scale", "worked_example", "ddp_pendulum"]
    assert main(["reproduce", "--fast", "--only", ",".join(names), "--out", str(tmp_path), "--cache", ""]) == 0
    text = (tmp_path / "REPORT.md").read_text()
    rows = [ln for ln in text.splitlines() if ln.startswith("| ") and "--only" in ln]
    assert len(rows) == len(names)
    for n, row in zip(names, rows):
        assert f"`pgjax reproduce --only {n} --fast`" in row
        assert row.count(" | ") == 6                                        # seven cells
    verdicts = {n: r.split("**")[1] for n, r in zip(names, rows)}
    assert verdicts == {"riccati": "holds", "ddp_linear": "holds", "alg21_scale": "holds",
                        "worked_example": "holds", "ddp_pendulum": "holds"}, verdicts
    assert "![ddp_pendulum](ddp_pendulum.png)" in text and (tmp_path / "ddp_pendulum.png").stat().st_size > 5000
    assert "-20.78" in text and "Checked elsewhere" not in text            # every claim is a row now
    assert "every claim checked" in capsys.readouterr().out


def test_every_claim_names_its_section_equation_and_claim():
    for name, c in reproduce.CLAIMS.items():
        assert c.section.startswith("§") and c.equation and c.claim and callable(c.run), name


def test_an_unknown_claim_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["reproduce", "--only", "riccati,nope", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown claim(s) nope" in err[0]
    assert not (tmp_path / "r").exists()


def test_a_failing_claim_is_reported_as_an_error_row_and_the_others_go_on(monkeypatch):
    def broken(fast, out=""):
        raise RuntimeError("boom")
    monkeypatch.setitem(reproduce.CLAIMS, "broken", reproduce.Claim("§0", "none", "a broken row", broken))
    out = reproduce.run(["broken", "riccati"], fast=True, progress=None)
    assert [r["verdict"] for r in out] == ["error", "holds"] and "boom" in out[0]["measured"]


# --- each row can fail: a defect planted in the code it checks turns its verdict ----------------

def test_kl_quadratic_is_an_erratum_and_fails_when_the_kl_or_the_fvp_is_wrong(monkeypatch):
    from pgjax.core import natural
    assert reproduce.kl_quadratic(True)["verdict"] == reproduce.ERRATUM
    mean_kl = natural.mean_kl
    monkeypatch.setattr(natural, "mean_kl", lambda *a, **k: (lambda th: 2.0 * mean_kl(*a, **k)(th)))
    assert reproduce.kl_quadratic(True)["verdict"] == reproduce.FAILS        # a KL off by 2
    monkeypatch.setattr(natural, "mean_kl", mean_kl)
    kl_fvp = natural.kl_fvp
    monkeypatch.setattr(natural, "kl_fvp", lambda *a, **k: (lambda v: 1.01 * kl_fvp(*a, **k)(v)))
    assert reproduce.kl_quadratic(True)["verdict"] == reproduce.FAILS        # an FVP off by 1 %


@pytest.mark.long   # twelve DDP solves on T = 100: about 20 s on 2 cores
def test_ddp_pendulum_s_model_check_fails_on_a_wrong_second_order_term(monkeypatch):
    """The row's check that can fail (it replaced "monotone", which the line search guarantees):
    DDP's predicted cost change ΔJ(α) = α·dV₀ + α²·dV₁ matches the actual one at α = 0.1; with dV₁
    planted twice too large it does not."""
    import jax
    import jax.numpy as jnp
    from pgjax.lecture import ddp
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


def test_fazel_lqr_holds_and_fails_when_gauss_newton_is_not_gauss_newton(monkeypatch):
    """With m = 2 the Gauss–Newton direction differs from the natural gradient, so the row's
    "Gauss–Newton fastest" can fail: planted as the natural direction at η = ½, it does."""
    from pgjax.lecture import lqr
    assert reproduce.fazel_lqr(True)["verdict"] == reproduce.HOLDS
    natural = lqr.natural_policy_gradient
    monkeypatch.setattr(lqr, "gauss_newton_step", lambda *a: natural(*a))
    assert reproduce.fazel_lqr(True)["verdict"] == reproduce.FAILS
