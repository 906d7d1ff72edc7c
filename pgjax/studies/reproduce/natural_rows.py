"""Rows for §11.9–11.11: the Fisher, the natural gradient and CG, conservative policy iteration, Tetris."""
from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats
from jax.flatten_util import ravel_pytree

from pgjax.agents import natural_updates
from pgjax.core import natural
from pgjax.core.networks import mlp_apply, mlp_init
from pgjax.lecture import cpi, exact
from pgjax.studies import tetris_npg
from pgjax.studies.reproduce.common import HOLDS, FAILS, ERRATUM, _pyplot, _verdict, _placements

QUOTED = ("×100", "6,800 lines/game on 10×20", "≈ 6,800")
"""Numbers the rows' text quotes rather than computes: the lecture's ×100 (§11.9's 100 copies of a
feature) and Kakade's (2001) ≈ 6,800 lines per game on the 10×20 board."""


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


def _natural_steps(params, grads, actions, cg_iters: int, tol: float, damping: float) -> dict:
    """Each path's natural step in each parameterisation (``params``: name -> (θ, features)), one jitted
    program: ``exact`` = pinv of ``explicit_kl_fisher``; ``cg`` = ``natural_gradient`` on ``kl_fvp``;
    ``empirical`` = one update of ``empirical_natural_gradient`` with the step (Ĝ + δI)⁻¹g (Eq. 11.10.12
    with λ = ½) on the scores of ``actions`` ``[n, k]`` (k per state); ``scores`` = those scores."""
    n, k = actions.shape
    states, flat_actions = jnp.repeat(jnp.arange(n), k), actions.reshape(-1)
    logp = lambda th, ff, a: jax.nn.log_softmax(_logits(th, ff))[a]
    out = {"exact": {}, "cg": {}, "empirical": {}, "scores": {}}
    for name, (th, ff) in params.items():
        g = grads[name]
        out["exact"][name] = natural.pinv_natural_gradient(g, natural.explicit_kl_fisher(_logits, th, ff))
        out["cg"][name] = natural.natural_gradient(g, natural.kl_fvp(_logits, th, ff), cg_iters, tol)
        scores = jax.vmap(jax.grad(logp), (None, 0, 0))(th, ff[states], flat_actions)
        tx = natural_updates.empirical_natural_gradient(0.2, damping, natural_updates.lagrange(0.5))
        out["empirical"][name], _ = tx.update(-g, tx.init(th), th, scores=scores,
                                              kl=natural.mean_kl(_logits, th, ff))
        out["scores"][name] = scores
    return out


def _logits(th, ff):
    """The Gibbs logits θᵀf(s, a) of one state's actions ``ff [A, d]``."""
    return ff @ th


def correlated_features(fast: bool, out: str = "") -> dict:
    """§11.9–11.10: a feature copied C times (φ, C + 1 weights) against the original (w, 2 weights).

    The natural step, mapped to effective weights w = Jφ (J sums the copies), must not depend on
    the parameterisation. Three of pgjax's paths are checked, each against a reference outside the
    path and with its own bound: the exact Fisher (``explicit_kl_fisher`` + ``pinv_natural_gradient``)
    and the jvp FVP + CG (``kl_fvp`` + ``natural_gradient``) against F_w⁻¹g with F_w enumerated over
    actions, to float64 rounding and to CG's residual tolerance (which bounds the error by
    tol‖g‖/λ_min(F_w), as σ_min(Jᵀ) = 1); the empirical-Fisher NPG transform
    (``empirical_natural_gradient``, one update on sampled actions) against numpy's solve of the same
    scores, its φ–w gap bounded by its damping. The vanilla ×C is the lecture's chain-rule
    arithmetic, reported but not evidence."""
    with jax.enable_x64(True):
        f, reward, C = _placements()
        g_feat = jnp.concatenate([jnp.repeat(f[..., :1], C, -1), f[..., 1:]], -1)     # [n, A, C + 1]
        J = lambda w, ff: jnp.mean(jnp.sum(jax.nn.softmax(ff @ w) * reward, -1))
        eff = lambda phi: jnp.array([jnp.sum(phi[:C]), phi[C]])                     # w = Jφ
        w0, phi0 = jnp.array([-0.1, -0.05]), jnp.concatenate([jnp.full((C,), -0.1 / C), jnp.array([-0.05])])
        params = {"w": (w0, f), "φ": (phi0, g_feat)}
        grads = {k: jax.grad(J)(th, ff) for k, (th, ff) in params.items()}
        ratio = float(eff(grads["φ"])[0] / grads["w"][0])
        to_w = {"w": np.asarray, "φ": lambda x: np.asarray(eff(x))}

        cg_iters, tol, damping, per_state = 10, 1e-10, 1e-4, 4
        actions = jax.vmap(lambda k, ff: jax.random.categorical(k, _logits(w0, ff), shape=(per_state,)))(
            jax.random.split(jax.random.PRNGKey(7), f.shape[0]), f)
        # a fresh closure, so jit traces the library functions as they are now (not a cached trace)
        steps = jax.jit(lambda *a: _natural_steps(*a, cg_iters, tol, damping))(params, grads, actions)
        exact, cg, emp = ({k: to_w[k](v) for k, v in steps[p].items()} for p in ("exact", "cg", "empirical"))
        F_w = np.asarray(jax.jit(_enumerated_fisher)(w0, f))                    # the reference metric, 2 × 2
    x_star = np.linalg.solve(F_w, np.asarray(grads["w"]))
    lam_min = float(np.linalg.eigvalsh(F_w)[0])
    cg_err = {k: tol * float(np.linalg.norm(grads[k])) / (lam_min * np.linalg.norm(x_star)) for k in params}
    s = np.asarray(steps["scores"]["w"])          # numpy's solve of the w scores' empirical Fisher Ĝ_w
    G_w = s.T @ s / s.shape[0]
    emp_ref = np.linalg.solve(G_w + damping * np.eye(2), np.asarray(grads["w"]))
    # Ĝ_φ = JᵀĜ_wJ, so the damped φ solve is (Ĝ_w + δ(JJᵀ)⁻¹)⁻¹g in w, and ‖(JJᵀ)⁻¹ − I‖ < 1:
    emp_bound = damping * np.linalg.norm(emp["φ"]) / (np.linalg.eigvalsh(G_w)[0] * np.linalg.norm(emp["w"]))
    rel = lambda a, b: float(np.linalg.norm(a - b) / np.linalg.norm(b))
    rounding = 1e-8   # an allowance for float64 rounding in the solves
    checks = {   # path: (error against its reference, its bound, φ–w gap, its bound)
        "exact": (rel(exact["w"], x_star), rounding, rel(exact["φ"], exact["w"]), rounding),
        "cg": (rel(cg["w"], x_star), cg_err["w"] + rounding, rel(cg["φ"], cg["w"]),
               cg_err["w"] + cg_err["φ"] + rounding),
        "empirical": (rel(emp["w"], emp_ref), rounding, rel(emp["φ"], emp["w"]), emp_bound + rounding)}
    ok = all(e <= eb and d <= db for e, eb, d, db in checks.values()) and abs(ratio - C) < 1e-6 * C
    fmt = lambda name: "vs reference {:.1e} (≤ {:.1e}), φ vs w {:.1e} (≤ {:.1e})".format(*checks[name])
    return dict(reference=f"F_w⁻¹g with the Fisher F_w enumerated over actions (w: {exact['w'].size} weights), "
                          "numpy's solve for "
                          "the empirical Fisher; §11.10: the natural step does not depend on the "
                          "parameterisation. §11.9's ×100 (the number of copies) is the chain rule",
                measured=f"natural steps in effective weights, φ ({C + 1} weights) and w: exact Fisher + pinv "
                         + fmt("exact") + f"; kl_fvp + CG ({cg_iters} iterations, tol {tol:.0e}) " + fmt("cg")
                         + f"; empirical-Fisher transform ({s.shape[0]} sampled actions, δ = {damping:.0e}) "
                         + fmt("empirical") + f". Vanilla step on the effective holes weight: ×{ratio:.3f} "
                         "(the lecture's arithmetic, not evidence)",
                verdict=_verdict(ok))


def cg_early_stopping(fast: bool, out: str = "") -> dict:
    """§11.10: each CG iteration on (F + δI) x = g lowers the error in the F-norm (what CG minimises);
    the residual falls overall but not monotonically, so early stopping trades accuracy for products.
    The reference is the dense solve, F built column by column from the same FVP (what CG solves)."""
    key = jax.random.PRNGKey(0)
    obs = jax.random.normal(key, (512, 8))
    params = mlp_init(jax.random.fold_in(key, 1), (8, 16, 6))
    g = jax.tree.map(lambda x: jax.random.normal(jax.random.fold_in(key, 2), x.shape), params)
    flat, unravel = ravel_pytree(params)
    ks, damping = (1, 2, 5, 10, 20, 50, 100), 1e-3

    @jax.jit
    def solves(params, g):   # the dense F and the CG iterates after each k, one program
        fvp = natural.kl_fvp(mlp_apply, params, obs, damping=damping)
        Fm = jax.vmap(lambda e: ravel_pytree(fvp(unravel(e)))[0])(jnp.eye(flat.size))
        return Fm, [ravel_pytree(natural.natural_gradient(g, fvp, cg_iters=k, tol=1e-30))[0] for k in ks]
    Fm, xs = solves(params, g)
    Fm, gf = np.asarray(Fm, np.float64), np.asarray(ravel_pytree(g)[0], np.float64)
    x_star = np.linalg.solve(Fm, gf)
    res, err = {}, {}
    for k, x in zip(ks, xs):
        x = np.asarray(x, np.float64)
        res[k] = float(np.linalg.norm(Fm @ x - gf) / np.linalg.norm(gf))
        e = x - x_star
        err[k] = float(np.sqrt(e @ Fm @ e / (x_star @ Fm @ x_star)))
    mono = all(err[a] >= err[b] * (1 - 1e-4) for a, b in zip(ks[:-1], ks[1:]))
    rises = [f"{a} to {b}" for a, b in zip(ks[:-1], ks[1:]) if res[b] > res[a]]
    return dict(reference=f"the dense solve of (F + δI) x = g (δ = {damping:g}, P = {flat.size}, exact F by jvp)",
                measured="relative F-norm error after " + ", ".join(f"{k}: {v:.2g}" for k, v in err.items())
                         + " iterations; residual " + ", ".join(f"{v:.2g}" for v in res.values()),
                verdict=_verdict(mono and err[ks[-1]] < 0.1 * err[ks[0]]),
                note="CG minimises the F-norm of the error over a growing Krylov space, so that error never "
                     "rises; the residual may: " + (f"in this run it rose from {', '.join(rises)} iterations" if rises
                                                    else "in this run it fell at every k listed")
                     + ". Return vs CG iterations in training: the row cg_training.")


def cpi_bound(fast: bool, out: str = "") -> dict:
    """§11.11: every CPI step improves J by at least the Kakade–Langford bound; with noisy Q̂,
    approximate policy iteration (α = 0) lowers J on some steps and conservative steps do not."""
    seeds, iters = (4, 30) if fast else (20, 100)
    noise, alpha, S, A, gamma = 0.3, 0.9, 10, 4, 0.9
    with jax.enable_x64(True):
        keys = jax.random.split(jax.random.PRNGKey(0), seeds)
        mdps = jax.jit(jax.vmap(lambda k: exact.random_mdp(k, S, A, dtype=jnp.float64)))(keys)
        pi0 = jnp.full((S, A), 1.0 / A, jnp.float64)
        run = jax.jit(jax.vmap(jax.vmap(lambda k, m, a: cpi.run_cpi(k, m, pi0, a, gamma, iters, cpi.noisy_q(noise)),
                                        (0, 0, None)), (None, None, 0)))
        res = run(jax.random.split(jax.random.PRNGKey(1), seeds), mdps, jnp.array([0.0, alpha]))
        dJ = np.diff(np.asarray(res.J), axis=-1)
        bound_ok = np.mean(dJ >= np.asarray(res.bound) - 1e-9, axis=(1, 2))
        down = np.mean(dJ < -1e-12, axis=(1, 2))
    return dict(reference="Kakade & Langford (2002), Thm 4.1: ΔJ ≥ the bound on every step",
                measured=f"{seeds} MDPs ({S} states, {A} actions, γ = {gamma:g}) × {iters} steps, "
                         f"Q̂ = Q + {noise:g}·N(0, 1): steps meeting the bound: API {bound_ok[0]:.2f}, "
                         f"CPI (α = {alpha:g}) {bound_ok[1]:.2f}; steps lowering J: API {down[0]:.2f}, "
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
        steps, max_kl, ks = (20 if fast else 60), 0.01, (1, 2, 3, 10)

        @functools.partial(jax.jit, static_argnums=1)
        def train(phi, k):
            def one(p, _):
                fvp = natural.kl_fvp(dist, p, g_feat, damping=1e-6)
                return p + natural.trust_region_step(jax.grad(J)(p), fvp, max_kl, k), J(p)
            return jax.lax.scan(one, phi, None, length=steps)
        final = {k: float(J(train(phi0, k)[0])) for k in ks}
        j0 = float(J(phi0))
        rank = int(np.linalg.matrix_rank(np.asarray(jax.jit(_enumerated_fisher)(phi0, g_feat))))
    ok = all(final[a] <= final[b] + 1e-9 for a, b in zip(ks[:-1], ks[1:])) and final[ks[-1]] > final[ks[0]]
    return dict(reference=f"the exact objective J by enumeration (J(φ0) = {j0:.3f}; higher is better)",
                measured=f"J after {steps} steps of KL {max_kl:g} with k CG iterations: "
                         + ", ".join(f"k = {k}: {v:.4f}" for k, v in final.items()),
                verdict=_verdict(ok),
                note=f"Here the Fisher at φ0 (enumerated over actions) has rank {rank} (the softmax sees only the "
                     f"effective weights), so CG is exact from k = {rank} on; k = {ks[0]} is the KL-normalised "
                     "vanilla step, which the duplicated feature distorts.")


_LEVEL = 0.95


def _interval(x) -> tuple:
    """Mean and the half-width of its ``_LEVEL`` Student-t interval over the runs ``x`` (n − 1 degrees of
    freedom: the runs are independent seeds, their spread estimated from themselves)."""
    x = np.asarray(x, np.float64)
    return float(x.mean()), float(stats.t.ppf(0.5 + _LEVEL / 2, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size))


def _tetris_figure(r: dict, path: str) -> None:
    """Greedy lines/game against updates, the mean over seeds, natural and each vanilla step size."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    curves = [("natural", r["natural"])] + [(f"vanilla α = {lr:g}", v) for lr, v in r["vanilla"].items()]
    for label, run in curves:
        ax.plot(run["updates"], run["lines"].mean(axis=1), "o-", ms=3, label=f"{label} (mean of {len(r['seeds'])})")
    ax.set_title(f"Tetris {r['args']['width']}×{r['args']['height']}, Gibbs policy, Bertsekas features", fontsize=10)
    ax.set_xlabel("update")
    ax.set_ylabel("greedy lines/game")
    ax.set_yscale("symlog")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def tetris_natural_gradient(fast: bool, out: str = "") -> dict:
    """§11.10 (Kakade 2001): on Tetris the natural gradient far outpaces the vanilla one on the same
    samples; on the 10×20 board with uncapped games it reaches Kakade's ≈ 6,800 lines per game.

    Both methods run ``tetris_npg.compare`` on the same seeds. Fast: 10×10, games capped, 2 seeds,
    vanilla at its untuned α = 30; holds when the natural gradient's final score is more than twice
    the vanilla one's on every seed. Full: 10×20 uncapped, 5 seeds, vanilla swept over α ∈ {30, 100,
    300, 1000} (α = 10 scored below 30 and 100 best of those three, at the sweep's edge) and the α
    with the best training score among the runs that stayed finite kept (the evaluation games do
    not choose it); holds
    when the natural mean is at least five times the tuned vanilla one, the two 95 % (``_LEVEL``) Student-t
    intervals over seeds do not overlap, and the natural interval reaches within a factor of two of
    Kakade's ≈ 6,800."""
    if fast:
        argv = ["--height", "10", "--updates", "30", "--eval-every", "15", "--eval-games", "16"]
        seeds, lrs = (0, 1), (30.0,)
    else:
        argv = ["--height", "20", "--max-pieces", "0", "--updates", "300", "--eval-every", "50",
                "--eval-games", "16", "--final-eval-games", "32"]
        seeds, lrs = (0, 1, 2, 3, 4), (30.0, 100.0, 300.0, 1000.0)
    r = tetris_npg.compare(argv, seeds, lrs, log=lambda *a, **k: None)
    figure = None
    if out:
        figure = "tetris_npg.png"
        _tetris_figure(r, os.path.join(out, figure))
    nat, van = r["natural"], r["vanilla"]
    ok_run = lambda run: all(np.all(np.isfinite(x)) for x in (run["final"], run["theta"], run["score"]))
    tried = [lr for lr in van if ok_run(van[lr])]   # a diverged step size loses the sweep, not the row
    best = max(tried, key=lambda lr: float(np.mean(van[lr]["score"]))) if tried else next(iter(van))
    finite = ok_run(nat) and bool(tried)
    a = r["args"]
    seeds_text = f"seeds {', '.join(map(str, r['seeds']))}"
    board = f"{a['width']}×{a['height']}"
    if fast:
        n, v = nat["final"], van[best]["final"]
        return dict(reference="Kakade (2001): the natural gradient improves where the vanilla one stalls",
                    measured=f"{board}, games capped at {a['max_pieces']:,} pieces, {nat['updates'][-1]} updates of "
                             f"{a['envs'] * a['steps']:,} placements, greedy lines/game over {a['eval_games']} games, "
                             f"{seeds_text}: natural " + ", ".join(f"{x:.1f}" for x in n)
                             + f"; vanilla (α = {best:g}, untuned) " + ", ".join(f"{x:.1f}" for x in v)
                             + f" (from {nat['lines'][0, 0]:.1f})",
                    verdict=_verdict(finite and bool(np.all(n > 2 * v))), figure=figure)
    (nm, nh), (vm, vh) = _interval(nat["final"]), _interval(van[best]["final"])
    sweep = "; ".join(f"α = {lr:g}: {_interval(run['final'])[0]:,.0f} ± {_interval(run['final'])[1]:,.0f} "
                      f"(training score {np.mean(run['score']):,.1f})" for lr, run in van.items())
    reaches = nm + nh >= 6800 / 2 and nm - nh <= 6800 * 2
    ok = finite and nm >= 5 * vm and nm - nh > vm + vh and reaches
    return dict(reference="Kakade (2001): ≈ 6,800 lines/game on 10×20 with the natural gradient",
                measured=f"{board} uncapped, {nat['updates'][-1]} updates, {seeds_text}, final θ over "
                         f"{a['final_eval_games']} fresh games per seed, mean ± {_LEVEL:.0%} t-interval over "
                         f"seeds: natural {nm:,.0f} ± {nh:,.0f} (per seed "
                         + ", ".join(f"{x:,.0f}" for x in nat["final"]) + f"); vanilla tuned (α = {best:g}) "
                         f"{vm:,.0f} ± {vh:,.0f}; the sweep: {sweep}",
                verdict=_verdict(ok), figure=figure,
                note=f"the vanilla step size is chosen by the training score (mean lines per completed training "
                     f"game over all updates), not by the evaluation games; wall {r['wall']:,.0f} s.")
