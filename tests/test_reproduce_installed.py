"""``pgjax reproduce`` from an installed copy of the package, run outside a clone.

The package directory alone is copied into a temporary ``site`` directory (what a wheel installs)
and a fresh interpreter runs from another temporary directory with only that copy on its path, so a
claim that reached into the clone's ``experiments/`` or ``benchmarks/`` would fail here. A cheap row
runs whole (its scipy reference included); the Tetris row trains for minutes, so its code is run
up to the training loop.
"""
import json
import os
import pathlib
import shutil
import subprocess
import sys

REPO = pathlib.Path(__file__).resolve().parents[1]

SCRIPT = r"""
import contextlib, io, json, os, sys
import pgjax
from pgjax.cli import main
from pgjax.studies import reproduce, tetris_npg

rc = main(["reproduce", "--fast", "--only", "riccati", "--out", "out", "--cache", ""])

# tetris_npg: the claim's code builds its env, policy and initial θ, then stops at an unknown
# method, before any training.
try:
    with contextlib.redirect_stdout(io.StringIO()):
        tetris_npg.main(["--fast", "--methods", "none", "--out", "tetris"])
    tetris = "ran"
except SystemExit as e:
    tetris = str(e)

clone = [os.path.join(sys.argv[1], d) + os.sep for d in ("pgjax", "experiments", "benchmarks", "tests")]
print(json.dumps(dict(
    rc=rc, package=pgjax.__file__, tetris=tetris,
    claims={n: c.run.__code__.co_filename for n, c in reproduce.CLAIMS.items()},
    from_clone=sorted({m.__file__ for m in list(sys.modules.values())
                       if (getattr(m, "__file__", None) or "").startswith(tuple(clone))}))))
"""


def test_reproduce_runs_from_an_installed_package_outside_the_clone(tmp_path):
    site, work = tmp_path / "site", tmp_path / "work"
    shutil.copytree(REPO / "pgjax", site / "pgjax", ignore=shutil.ignore_patterns("__pycache__"))
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site), "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(REPO)], cwd=work, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["package"] == str(site / "pgjax" / "__init__.py")
    assert got["from_clone"] == [], got["from_clone"]
    assert got["rc"] == 0
    outside = {n: f for n, f in got["claims"].items() if not f.startswith(str(site / "pgjax") + os.sep)}
    assert not outside, f"claims whose code is not in the installed package: {outside}"
    assert "tetris_npg" in got["claims"] and "unknown --methods ['none']" in got["tetris"], got["tetris"]
    report = (work / "out" / "REPORT.md").read_text()
    rows = [ln for ln in report.splitlines() if ln.startswith("| ") and "--only" in ln]
    assert [r.split("**")[1] for r in rows] == ["holds"], rows
