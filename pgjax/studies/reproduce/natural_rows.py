"""Rows for §11.9–11.11: the Fisher, the natural gradient and CG, conservative policy iteration, Tetris."""
from __future__ import annotations

import contextlib
import functools
import io
import os
import shutil
import tempfile

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from pgjax.core import natural
from pgjax.core.networks import mlp_apply, mlp_init
from pgjax.lecture import cpi, exact
from pgjax.studies import tetris_npg
from pgjax.studies.reproduce.common import HOLDS, FAILS, ERRATUM, _verdict, _placements


def _enumerated_fisher(theta, feats):
    """F = mean_s Σ_a π(a|s) ∇log π(a|s) ∇log π(a|s)ᵀ of a Gibbs policy, by enumerating actions
    (score by ``jax.grad`` of each action's log-softmax): independent of pgjax's KL and FVP code."""
    def one_state(f):
        logp = lambda th, a: jax.nn.log_softmax(f @ th)[a]
        pi = jax.nn.softmax(f @ theta)
        scores = jax.vmap(lambda a: jax.grad(logp)(theta, a))(jnp.arange(f.shape[0]))
        return jnp.einsum("a,ai,aj->ij", pi, scores, scores)
    return jnp.mean(jax.vmap(one_state)(feats), axis=0)


def kl_quadratic(fast: bool, out: str = "") -> dict:
    """KL(π_θ ‖ π_{θ+Δθ}) ≈ ½ΔθᵀFΔθ (the lecture's Eq. 11.10.9 omits the ½), F the Fisher by
    enumeration. Two checks: the corrected model holds (else the KL code is wrong: fails) and the
    printed one does not (else there is no erratum: holds)."""
    with jax.enable_x64(True):
        key = jax.random.PRNGKey(0)
        feats = jax.random.normal(key, (64, 5, 6), jnp.float64)
        theta = 0.5 * jax.random.normal(jax.random.fold_in(key, 1), (6,), jnp.float64)
        d = jax.random.normal(jax.random.fold_in(key, 2), (6,), jnp.float64)
        dist = lambda th, f: f @ th          # Gibbs logits θᵀf(s, a) of each state's 5 actions
        F = _enumerated_fisher(theta, feats)
        fvp_err = float(jnp.linalg.norm(natural.kl_fvp(dist, theta, feats)(d) - F @ d) / jnp.linalg.norm(F @ d))
        eps = 1e-3
        kl = float(natural.mean_kl(dist, theta, feats)(theta + eps * d))
        quad = float(eps ** 2 * d @ F @ d)
    corrected, printed = kl / (0.5 * quad), kl / quad
    right = abs(corrected - 1) < 1e-2 and fvp_err < 1e-8
    as_printed = abs(printed - 1) < 1e-2
    return dict(reference="F = E_π[∇log π ∇log πᵀ] by enumerating actions (not pgjax's KL code); "
                          "second-order model KL ≈ ½ΔθᵀFΔθ; the lecture writes ΔθᵀFΔθ",
                measured=f"at ‖Δθ‖ ∝ {eps:g}: KL / (½ΔθᵀFΔθ) = {corrected:.5f}, KL / (ΔθᵀFΔθ) = {printed:.5f}; "
                         f"pgjax's kl_fvp vs the enumerated F: relative error {fvp_err:.1e}",
                verdict=FAILS if not right else (HOLDS if as_printed else ERRATUM),
                note="pgjax's trust-region steps use ½ΔθᵀFΔθ = ε.")


def correlated_features(fast: bool, out: str = "") -> dict:
    """§11.9: 100 copies of one feature make the vanilla step on its effective weight 100× larger;
    the natural step (§11.10) is the same under both parameterisations."""
    with jax.enable_x64(True):
        f, reward, C = _placements()
        g_feat = jnp.concatenate([jnp.repeat(f[..., :1], C, -1), f[..., 1:]], -1)     # [n, A, 101]
        J = lambda w, ff: jnp.mean(jnp.sum(jax.nn.softmax(ff @ w) * reward, -1))
        eff = lambda phi: jnp.array([jnp.sum(phi[:C]), phi[C]])
        w0, phi0 = jnp.array([-0.1, -0.05]), jnp.concatenate([jnp.full((C,), -0.1 / C), jnp.array([-0.05])])
        gw, gphi = jax.grad(J)(w0, f), jax.grad(J)(phi0, g_feat)
        ratio = float(eff(gphi)[0] / gw[0])
        dist = lambda th, ff: ff @ th
        steps = []
        for th, ff, gr in ((w0, f, gw), (phi0, g_feat, gphi)):
            fvp = natural.kl_fvp(dist, th, ff)
            Fm = jax.vmap(fvp)(jnp.eye(th.shape[0]))
            steps.append(jnp.linalg.pinv(Fm, rtol=1e-10) @ gr)
        diff = float(jnp.max(jnp.abs(steps[0] - eff(steps[1]))) / jnp.max(jnp.abs(steps[0])))
    return dict(reference="§11.9: ×100 (the number of copies); §11.10: the natural step does not depend on it",
                measured=f"vanilla step on the effective holes weight: ×{ratio:.3f}; natural steps (pseudo-inverse "
                         f"of the exact Fisher, float64) in effective weights differ by {diff:.1e} (relative)",
                verdict=_verdict(abs(ratio - C) < 1e-6 * C and diff < 1e-6))


def cg_early_stopping(fast: bool, out: str = "") -> dict:
    """§11.10: each CG iteration on (F + δI) x = g lowers the error in the F-norm (what CG minimises);
    the residual falls overall but not monotonically, so early stopping trades accuracy for products."""
    key = jax.random.PRNGKey(0)
    obs = jax.random.normal(key, (512, 8))
    params = mlp_init(jax.random.fold_in(key, 1), (8, 16, 6))
    dist = lambda p, o: mlp_apply(p, o)
    fvp = natural.kl_fvp(dist, params, obs, damping=1e-3)
    flat = lambda t: ravel_pytree(t)[0]
    g = jax.tree.map(lambda x: jax.random.normal(jax.random.fold_in(key, 2), x.shape), params)
    unravel = ravel_pytree(params)[1]
    Fm = jax.vmap(lambda e: flat(fvp(unravel(e))))(jnp.eye(flat(params).size))
    x_star = jnp.linalg.solve(Fm, flat(g))
    res, err = {}, {}
    for k in (1, 2, 5, 10, 20, 50, 100):
        x = flat(natural.natural_gradient(g, fvp, cg_iters=k, tol=1e-30))
        res[k] = float(jnp.linalg.norm(Fm @ x - flat(g)) / jnp.linalg.norm(flat(g)))
        e = x - x_star
        err[k] = float(jnp.sqrt(e @ Fm @ e / (x_star @ Fm @ x_star)))
    ks = list(err)
    mono = all(err[a] >= err[b] * (1 - 1e-4) for a, b in zip(ks[:-1], ks[1:]))
    return dict(reference=f"the dense solve of (F + δI) x = g (δ = 1e-3, P = {flat(params).size}, exact F by jvp)",
                measured="relative F-norm error after " + ", ".join(f"{k}: {v:.2g}" for k, v in err.items())
                         + " iterations; residual " + ", ".join(f"{v:.2g}" for v in res.values()),
                verdict=_verdict(mono and err[100] < 0.1 * err[1]),
                note="CG minimises the F-norm of the error over a growing Krylov space, so that error never "
                     "rises; the residual may (it did here between 1 and 2 iterations). Return vs CG "
                     "iterations in training is not measured (CG's iteration count is not a setting yet).")


def cpi_bound(fast: bool, out: str = "") -> dict:
    """§11.11: every CPI step improves J by at least the Kakade–Langford bound; with noisy Q̂,
    approximate policy iteration (α = 0) lowers J on some steps and conservative steps do not."""
    seeds, iters = (4, 30) if fast else (20, 100)
    with jax.enable_x64(True):
        keys = jax.random.split(jax.random.PRNGKey(0), seeds)
        mdps = jax.jit(jax.vmap(lambda k: exact.random_mdp(k, 10, 4, dtype=jnp.float64)))(keys)
        pi0 = jnp.full((10, 4), 0.25, jnp.float64)
        run = jax.jit(jax.vmap(jax.vmap(lambda k, m, a: cpi.run_cpi(k, m, pi0, a, 0.9, iters, cpi.noisy_q(0.3)),
                                        (0, 0, None)), (None, None, 0)))
        res = run(jax.random.split(jax.random.PRNGKey(1), seeds), mdps, jnp.array([0.0, 0.9]))
        dJ = np.diff(np.asarray(res.J), axis=-1)
        bound_ok = np.mean(dJ >= np.asarray(res.bound) - 1e-9, axis=(1, 2))
        down = np.mean(dJ < -1e-12, axis=(1, 2))
    return dict(reference="Kakade & Langford (2002), Thm 4.1: ΔJ ≥ the bound on every step",
                measured=f"{seeds} MDPs × {iters} steps, Q̂ = Q + 0.3·N(0, 1): steps meeting the bound: API "
                         f"{bound_ok[0]:.2f}, CPI (α = 0.9) {bound_ok[1]:.2f}; steps lowering J: API {down[0]:.2f}, "
                         f"CPI {down[1]:.2f}",
                verdict=_verdict(bound_ok.min() == 1.0 and down[1] < down[0]))


def cg_in_training(fast: bool, out: str = "") -> dict:
    """§11.10: natural steps with k CG iterations on the duplicated-feature placement problem (101
    parameters, an ill-conditioned Fisher): the return after a fixed number of KL-normalised steps
    rises with k, at k Fisher-vector products per step (k = 1 is the KL-normalised vanilla step)."""
    with jax.enable_x64(True):
        f, reward, C = _placements()
        g_feat = jnp.concatenate([jnp.repeat(f[..., :1], C, -1), f[..., 1:]], -1)     # [n, A, 101]
        J = lambda w: jnp.mean(jnp.sum(jax.nn.softmax(g_feat @ w) * reward, -1))
        dist = lambda th, ff: ff @ th
        phi0 = jnp.concatenate([jnp.full((C,), -0.1 / C), jnp.array([-0.05])])
        steps = 20 if fast else 60

        @functools.partial(jax.jit, static_argnums=1)
        def train(phi, k):
            def one(p, _):
                fvp = natural.kl_fvp(dist, p, g_feat, damping=1e-6)
                return p + natural.trust_region_step(jax.grad(J)(p), fvp, 0.01, k), J(p)
            return jax.lax.scan(one, phi, None, length=steps)
        out = {k: float(J(train(phi0, k)[0])) for k in (1, 2, 3, 10)}
        j0 = float(J(phi0))
    ks = list(out)
    ok = all(out[a] <= out[b] + 1e-9 for a, b in zip(ks[:-1], ks[1:])) and out[ks[-1]] > out[ks[0]]
    return dict(reference=f"the exact objective J by enumeration (J(φ0) = {j0:.3f}; higher is better)",
                measured=f"J after {steps} steps of KL 0.01 with k CG iterations: "
                         + ", ".join(f"k = {k}: {v:.4f}" for k, v in out.items()),
                verdict=_verdict(ok),
                note="Here the Fisher has rank 2 (the softmax sees only the effective weights), so CG is exact "
                     "from k = 2; k = 1 is the KL-normalised vanilla step, which the duplicated feature "
                     "distorts. On the tabular MDP (12 parameters, a Fisher near a multiple of the identity on the "
                     "gradient's span) the number of CG iterations made no difference to NPG's return "
                     "(k = 1, 2, 4, 12: 5.064, 5.049, 5.049, 5.049 ± 0.012 after 10 updates, 8 seeds).")


def tetris_natural_gradient(fast: bool, out: str = "") -> dict:
    """§11.10 (Kakade 2001): on Tetris the natural gradient far outpaces the vanilla one on the same
    samples; on the 10×20 board with uncapped games it reaches Kakade's ≈ 6,800 lines per game."""
    with tempfile.TemporaryDirectory() as tmp:
        if fast:
            argv = ["--height", "10", "--updates", "30", "--eval-every", "15", "--eval-games", "16", "--out", tmp]
        else:
            argv = ["--height", "20", "--max-pieces", "0", "--updates", "300", "--eval-every", "50",
                    "--eval-games", "16", "--final-eval-games", "128", "--out", tmp]
        with contextlib.redirect_stdout(io.StringIO()):    # the script's own tables: not the report's
            r = tetris_npg.main(argv)
        figure = None
        if out:
            figure = "tetris_npg.png"
            shutil.copy(os.path.join(tmp, "tetris_pg.png"), os.path.join(out, figure))
    van, nat = r["vanilla"], r["natural"]
    finite = all(np.all(np.isfinite(x)) for x in (van["lines"], nat["lines"], van["theta"], nat["theta"]))
    if fast:
        v, n = float(van["lines"][-1]), float(nat["lines"][-1])
        return dict(reference="Kakade (2001): the natural gradient improves where the vanilla one stalls",
                    measured=f"10×10, games capped at 1,000 pieces, 30 updates of 6,400 placements, greedy "
                             f"lines/game over 16 games: vanilla {v:.1f}, natural {n:.1f} (from {van['lines'][0]:.1f})",
                    verdict=_verdict(finite and n > 2 * v), figure=figure)
    fv, fn = van["final_eval"], nat["final_eval"]
    return dict(reference="Kakade (2001): ≈ 6,800 lines/game on 10×20 with the natural gradient",
                measured=f"10×20 uncapped, 300 updates, final θ over 128 fresh games: natural {fn['mean']:,.0f} ± "
                         f"{fn['se']:,.0f}, vanilla {fv['mean']:,.0f} ± {fv['se']:,.0f} (one seed; seeds 0–4 ranged "
                         "5,947–10,284)",
                verdict=_verdict(finite and fn["mean"] > 6800 / 2 and fn["mean"] > 5 * fv["mean"]), figure=figure)

