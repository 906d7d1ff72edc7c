"""``pgjax reproduce``: one small experiment per claim of the lecture, written to OUT/REPORT.md."""
from __future__ import annotations

import sys

from pgjax.cli._common import UsageError, add_cache_flag, set_cache, writable_dir
from pgjax.runner import runs
from pgjax.studies import reproduce
from pgjax.studies.reproduce import provenance


def add_parsers(sub) -> None:
    rp = sub.add_parser("reproduce", help="one small experiment per claim of the lecture, written to OUT/REPORT.md",
                        description="Run one named experiment per claim of the lecture "
                                    "(pgjax.studies.reproduce.CLAIMS) "
                                    "and write OUT/REPORT.md: section, equation, claim, reference, measured "
                                    "value, verdict and the command that reproduces each row.")
    rp.add_argument("--fast", action="store_true", help="fewer samples (the same code)")
    rp.add_argument("--only", default="", metavar="NAMES", help="comma-separated claim names (default: all)")
    rp.add_argument("--out", default="runs/reproduce", help="output directory (default runs/reproduce)")
    add_cache_flag(rp)
    rp.set_defaults(run=run)


def argv_of(a) -> list:
    """The flags that reproduce this run (``--cache`` only changes where compiled programs live)."""
    return [*(["--fast"] if a.fast else []), *(["--only", a.only] if a.only else []), "--out", a.out]


def run(a) -> int:
    """REPORT.md rewritten after every claim (an interrupted run keeps its rows)."""
    try:
        names = reproduce.check_only([n.strip() for n in a.only.split(",") if n.strip()])
    except ValueError as e:
        raise UsageError(str(e)) from None
    writable_dir("--out", a.out)
    set_cache(a.cache)
    rec = provenance.record(argv_of(a), a.fast)
    header = provenance.header(rec)
    done = []

    def finished(results):            # after every claim: the report so far
        done[:] = results
        reproduce.write(a.out, results, a.fast, header, rec)
    try:
        reproduce.run(names, a.fast, out=a.out, progress=lambda line: print(line, flush=True),
                      on_result=finished)
    except KeyboardInterrupt:
        print(f"pgjax: interrupted; {len(done)} finished rows in {a.out}/REPORT.md", file=sys.stderr)
        return runs.EXIT_SIGINT
    bad = [r["name"] for r in done if r["verdict"] in ("error", reproduce.FAILS)]
    print(f"report: {a.out}/REPORT.md; "
          + (f"not holding or failed: {', '.join(bad)}" if bad else "every claim checked"))
    return 1 if any(r["verdict"] == "error" for r in done) else 0
