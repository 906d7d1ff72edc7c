"""``pgjax diagnose``: bias, variance and cosine of estimators against the exact gradient."""
from __future__ import annotations

import math
import os
import sys

from pgjax import envs
from pgjax.cli._common import UsageError, add_cache_flag, int_list, set_cache, writable_dir
from pgjax.runner import io, runs, stats
from pgjax.studies import diagnostics


def add_parsers(sub) -> None:
    dg = sub.add_parser("diagnose", help="bias, variance and cosine of estimators against the exact gradient",
                        description="For each method, estimate the policy gradient from N fresh episodes "
                                    "(M independent batches per N) on an env with an exact gradient and "
                                    "compare with it: per-component bias z-scores, tr Cov, mean cosine, the N "
                                    "for a target cosine. Writes OUT/diagnostics.csv, .json and .png.")
    dg.add_argument("--env", default="tabular", help="env with an exact gradient (default tabular): "
                    + ", ".join(n for n, s in envs.ENVS.items() if s.exact_gradient is not None))
    dg.add_argument("--methods", default="reinforce,reward_to_go,baseline,gae",
                    help="comma-separated methods (default reinforce,reward_to_go,baseline,gae)")
    dg.add_argument("--ns", default="1,4,16,64,256", help="episodes per estimate, ascending (default 1,4,16,64,256)")
    dg.add_argument("--batches", type=int, default=200, help="independent estimates per N (default 200)")
    dg.add_argument("--horizon", type=int, default=None, help="episode length T (default: the env preset's)")
    dg.add_argument("--gamma", type=float, default=1.0,
                    help="discount γ of the objective (default 1); < 1 adds the γᵗ-weighted variants")
    dg.add_argument("--cosine", type=float, default=0.9, help="target cosine for the sample count (default 0.9)")
    dg.add_argument("--seed", type=int, default=0, help="seed of the params and the episodes (default 0)")
    dg.add_argument("--out", default="runs/diagnose", help="output directory (default runs/diagnose)")
    add_cache_flag(dg)
    dg.set_defaults(run=run)


def run(a) -> int:
    """Rows streamed to OUT/diagnostics.csv as each (method, N) finishes."""
    names = [m.strip() for m in a.methods.split(",") if m.strip()]
    ns = int_list("--ns", a.ns)
    if not 0 < a.cosine < 1:
        raise UsageError(f"--cosine must be in (0, 1), got {a.cosine}")
    try:
        diagnostics.check_request(a.env, names, ns, a.batches, a.horizon, a.gamma)
    except (diagnostics.DiagnosticsError, ValueError) as e:
        raise UsageError(str(e)) from None
    writable_dir("--out", a.out)
    set_cache(a.cache)
    done = []
    print(f"{'method':24s} {'N':>5s} {'max|t|':>7s} {'tr Cov':>10s} {'N·trCov':>10s} {'cos':>6s}", flush=True)

    def progress(row):
        done.append(row)
        stats.write_csv(os.path.join(a.out, "diagnostics.csv"), done)
        print(f"{diagnostics.label(row):24s} {row['N']:5d} {row['bias_max_z']:7.2f} {row['var_trace']:10.4g} "
              f"{row['n_var_trace']:10.4g} {row['cosine']:6.3f}", flush=True)
    try:
        rows = diagnostics.diagnose(a.env, names, ns, a.batches, a.horizon, a.gamma, a.seed, a.cosine,
                                    progress=progress)
    except KeyboardInterrupt:
        print(f"pgjax: interrupted; {len(done)} finished rows in {a.out}/diagnostics.csv", file=sys.stderr)
        return runs.EXIT_SIGINT
    stats.write_csv(os.path.join(a.out, "diagnostics.csv"), rows)
    record = dict(env=a.env, methods=names, ns=ns, batches=a.batches, horizon=a.horizon, gamma=a.gamma,
                  seed=a.seed, cosine_target=a.cosine, rows=rows, versions=io.package_versions())
    io.write_json(os.path.join(a.out, "diagnostics.json"), record)
    diagnostics.plot(rows, os.path.join(a.out, "diagnostics.png"),
                     f"{a.env}: estimators against the exact ∇J (γ = {a.gamma}, {a.batches} estimates per N)")
    print(f"N for mean cosine ≥ {a.cosine}: " + ", ".join(
        f"{diagnostics.label(r)} " + (f"{r['n_for_cosine']:.3g}" if math.isfinite(r["n_for_cosine"])
                                      else f"> {ns[-1]}") for r in rows if r["N"] == ns[-1]))
    on = lambda r: "" if r["rescaled_by"] == "none" else f" ({r['rescaled_by']})"
    flagged = [f"{diagnostics.label(r)} at N={r['N']}{on(r)}"
               for r in diagnostics.family_flags(rows)]
    print(f"bias rejected at α = 0.01 over all {len(rows)} rows together (Bonferroni, Student's t): "
          + (", ".join(flagged) or "none"))
    print(f"artefacts: {a.out}/{{diagnostics.csv, diagnostics.json, diagnostics.png}}")
    return 0
