"""The claim table, running it, and REPORT.md."""
from __future__ import annotations

import os
import time
from typing import Dict

from pgjax.runner.io import write_json


from pgjax.studies.reproduce.common import ERRATUM, FAILS, HOLDS, Claim
from pgjax.studies.reproduce.errata_rows import (POSSIBLE_TRANSCRIPTION_ARTEFACTS, backprop_lqr_errata,
    notation_errata, pgt_finite_horizon)
from pgjax.studies.reproduce.estimator_rows import (discounted_reward_to_go_bias, eligibility_trace_scale,
    exact_critics_unbiased, unbiased_estimators, variance_ordering, worked_example)
from pgjax.studies.reproduce.lqr_rows import (backprop_modules, ddp_linear_is_riccati, ddp_pendulum, fazel_lqr,
    lqr_open_loop_gradient, riccati_from_gradients)
from pgjax.studies.reproduce.natural_rows import (cg_early_stopping, cg_in_training, correlated_features, cpi_bound,
    kl_quadratic, tetris_natural_gradient)


CLAIMS: Dict[str, Claim] = {
    "backprop": Claim("§11.1–11.2", "Eqs. 11.2.1–11.2.3",
                      "back-propagation through modules computes the gradient", backprop_modules),
    "lqr_gradient": Claim("§11.3", "Eqs. 11.3.3–11.3.6",
                          "the adjoint recursion gives the open-loop LQR gradient", lqr_open_loop_gradient),
    "riccati": Claim("§11.3", "Eqs. 11.3.7–11.3.12",
                     "zeroing the cost-to-go's gradient gives the Riccati gains", riccati_from_gradients),
    "unbiased": Claim("§11.4–11.7", "Eqs. 11.4.3, 11.5.1, 11.5.4, Alg. 20–21",
                      "REINFORCE, reward-to-go, baselines and Alg. 21 (×T) are unbiased, also across episode ends",
                      unbiased_estimators),
    "variance": Claim("§11.5", "Eqs. 11.5.1–11.5.4",
                      "reward-to-go and baselines lower the variance", variance_ordering),
    "worked_example": Claim("§11.8", "the two-action example",
                            "at θ = 1 the policy gradient is ≈ −20.79", worked_example),
    "gamma_t_bias": Claim("§11.5 (discounted)", "γᵗ weighting: Thomas 2014; Sutton & Barto 2018, §13.3",
                          "with γ < 1, reward-to-go without γᵗ is biased for ∇J_γ; with γᵗ it is not",
                          discounted_reward_to_go_bias),
    "alg21_scale": Claim("§11.7", "Alg. 21 (GPOMDP: Baxter & Bartlett 2001)",
                         "Alg. 21's running average Δ estimates ∇J/T, the average-reward gradient (GPOMDP)",
                         eligibility_trace_scale),
    "kl_quadratic": Claim("§11.10", "Eq. 11.10.9", "KL(π_θ‖π_{θ+Δθ}) ≈ ΔθᵀFΔθ", kl_quadratic),
    "ddp_linear": Claim("§11.3", "Eq. 11.3.12 (DDP: Jacobson & Mayne 1970)",
                        "on a linear-quadratic problem one DDP/iLQR iteration is Riccati", ddp_linear_is_riccati),
    "ddp_pendulum": Claim("§11.3", "DDP / iLQR (Tassa et al. 2012)",
                          "DDP and iLQR solve a nonlinear swing-up", ddp_pendulum),
    "pgt_finite_horizon": Claim("§11.8", "Eqs. 11.8.1–11.8.2",
                                "one slip: ∇J = E_{s~d, a~π}[∇log π · Q] with d = (1/T) Σ_t p(s, t) lacks a factor T",
                                pgt_finite_horizon),
    "exact_critics": Claim("§11.8", "Eqs. 11.8.2–11.8.8, GAE (Schulman et al. 2016)",
                           "GAE(λ = 1) and actor-critic with exact critics are unbiased", exact_critics_unbiased),
    "correlated_features": Claim("§11.9–11.10", "Eqs. 11.10.7–11.10.10",
                                 "duplicated features scale the vanilla step ×100; the natural step is invariant",
                                 correlated_features),
    "cg": Claim("§11.10", "conjugate gradient on F x = g", "early-stopped CG trades residual for iterations",
                cg_early_stopping),
    "cg_training": Claim("§11.10", "Eq. 11.10.12 with CG (Schulman et al. 2015)",
                         "early-stopped CG trades return for Fisher-vector products", cg_in_training),
    "fazel_lqr": Claim("§11.3, §11.10", "Fazel et al. 2018",
                       "natural gradient and Gauss–Newton converge to the LQR optimum", fazel_lqr),
    "cpi_bound": Claim("§11.11", "Kakade & Langford 2002, Thm 4.1",
                       "CPI's steps improve J by at least the bound", cpi_bound),
    "backprop_lqr_errata": Claim("§11.3", "Eq. 11.3.11 (the x_(T−2) step; Eq. 11.3.5 has it right)",
                                 "one slip in the LQR derivation: the spurious 2 in 2Aᵀ∇_(x_(T−1))J",
                                 backprop_lqr_errata),
    "notation": Claim("§11.6, §11.8", "the §11.6 expansion; the §11.8 softmax",
                      "two notational slips: the last reward r(s_T, a_T) and the denominator's f(s, a)",
                      notation_errata),
    "tetris_npg": Claim("§11.10", "Eqs. 11.10.11–11.10.12 (Kakade 2001)",
                        "the natural gradient learns Tetris far faster than the vanilla gradient",
                        tetris_natural_gradient),
}


"""The claim table: ``pgjax reproduce --only`` names, REPORT.md rows and the README derive from it."""


NOT_YET = ()


"""Claims checked elsewhere (experiments, tests) and not yet rows of the report."""


def check_only(names) -> list:
    """The claim names to run (all when ``names`` is empty); ``ValueError`` naming the valid ones."""
    bad = [n for n in names if n not in CLAIMS]
    if bad:
        raise ValueError(f"--only: unknown claim(s) {', '.join(bad)}; valid: {', '.join(CLAIMS)}")
    return list(names) or list(CLAIMS)


def run(names, fast: bool, progress=print, out: str = "", on_result=None) -> list:
    """Run the named claims; one result dict per claim (``name``, the claim's fields, the run's,
    ``seconds``). A claim that raises is reported as such (verdict ``error``), the others go on.
    Claims that draw a figure write it into ``out`` (none when ``out`` is empty) and name the file.
    ``on_result(results so far)`` is called after each claim (``pgjax reproduce`` rewrites REPORT.md)."""
    results = []
    for n in names:
        c = CLAIMS[n]
        t0 = time.perf_counter()
        try:
            r = c.run(fast, out)
        except Exception as e:   # a broken row must not hide the others; the report shows it
            r = dict(reference="", measured=f"{type(e).__name__}: {e}", verdict="error")
        r = dict(name=n, section=c.section, equation=c.equation, claim=c.claim, **r,
                 seconds=time.perf_counter() - t0)
        results.append(r)
        if on_result:
            on_result(list(results))
        if progress:
            progress(f"[{len(results)}/{len(names)}] {n}: {r['verdict']} ({r['seconds']:.0f} s) — {r['measured']}")
    return results


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def report(results, fast: bool, header: str = "") -> str:
    """REPORT.md: one table row per claim, what an erratum verdict means (when one is present), notes,
    the possible transcription artefacts beside the erratum rows that ran, the claims not yet in the report."""
    mode = "--fast" if fast else "full"
    lines = ["# pgjax reproduce: the lecture's claims, measured", "",
             header, "",
             "| claim | section | equation | reference | measured | verdict | command |",
             "|---|---|---|---|---|---|---|"]
    for r in results:
        cmd = f"`pgjax reproduce --only {r['name']}{' --fast' if fast else ''}`"
        lines.append("| " + " | ".join(_cell(x) for x in (r["claim"], r["section"], r["equation"], r["reference"],
                                                          r["measured"], f"**{r['verdict']}**", cmd)) + " |")
    figures = [r for r in results if r.get("figure")]
    if figures:
        lines += ["", "## Figures", ""]
        for r in figures:
            lines += [f"**{r['name']}** — {r['claim']}", "", f"![{r['name']}]({r['figure']})", ""]
    if any(r["verdict"] == ERRATUM for r in results):
        lines += ["", f"**{ERRATUM}**: the corrected statement holds and the printed one does not, two "
                      f"independent checks per slip; were the corrected one false the row would read "
                      f"**{FAILS}** (the code is wrong), were the printed one true, **{HOLDS}** (no erratum)."]
    notes = [r for r in results if r.get("note")]
    if notes:
        lines += ["", "## Notes", ""] + [f"- **{r['name']}**: {r['note']}" for r in notes]
    ran = {r["name"] for r in results}
    artefacts = [t for t in POSSIBLE_TRANSCRIPTION_ARTEFACTS if t.row in ran]
    if artefacts:
        lines += ["", "## Possible transcription artefacts (not errata; lower confidence)", "",
                  "Spots that read wrong as transcribed but that a lost product, a bracket or a subscript "
                  "explains; the derivation around each is right, so no row counts them.", "",
                  "| where | printed | meant | why it may be transcription |", "|---|---|---|---|"]
        lines += ["| " + " | ".join(_cell(x) for x in (t.where, t.printed, t.meant, t.why)) + " |"
                  for t in artefacts]
    if NOT_YET:
        lines += ["", "## Checked elsewhere, not yet rows of this report", "",
                  "| section | claim | where |", "|---|---|---|"]
        lines += [f"| {s} | {_cell(c)} | `{w}` |" for s, c, w in NOT_YET]
    lines += ["", f"Mode: {mode}; total {sum(r['seconds'] for r in results):.0f} s.", ""]
    return "\n".join(lines)


def write(out_dir: str, results, fast: bool, header: str = "", record=None) -> str:
    """OUT/REPORT.md and, with a provenance ``record``, OUT/REPORT.json (the record and the rows as
    data), each written atomically; returns the REPORT.md path."""
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, "REPORT.md")
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(report(results, fast, header))
    os.replace(tmp, path)
    if record is not None:
        write_json(os.path.join(out_dir, "REPORT.json"), dict(record, fast=fast, rows=results))
    return path
