"""Where a REPORT.md came from: the command, the commit (and whether the tree was dirty), the date,
the versions and the machine record, as data (REPORT.json) and as the report's header."""
from __future__ import annotations

import datetime
import os

import pgjax
from pgjax.runner import machine

VERDICTS = ("Verdicts: **holds** — the claim is measured to hold; **does not hold** — it is not (for an "
            "erratum row: the corrected statement fails, so the code is wrong); **erratum** — the corrected "
            "statement holds and the lecture's printed one does not.")


def source_state() -> dict:
    """``{"commit", "dirty"}`` of the checkout pgjax is imported from; None, None for an installed copy
    (a package directory that is not the ``pgjax/`` of a git checkout)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(pgjax.__file__)))
    if not os.path.exists(os.path.join(root, ".git")):
        return {"commit": None, "dirty": None}
    return machine.git_state(root)


def record(argv, fast: bool) -> dict:
    """The provenance record: command, commit, dirty, UTC date, versions, hardware. The full mode
    measures the machine speed (an MJX compile, tens of seconds); ``--fast`` leaves it out."""
    return {"command": " ".join(["pgjax", "reproduce", *argv]), **source_state(),
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "versions": machine.package_versions(), "hardware": machine.hardware_record(measure_speed=not fast)}


def header(rec: dict) -> str:
    """The report's header: one paragraph naming everything in ``rec``, then the verdicts' meaning."""
    commit = rec.get("commit")
    at = (f"at commit `{commit[:12]}`" + (" with uncommitted changes (the numbers belong to no commit exactly)"
                                           if rec.get("dirty") else " (clean tree)")) if commit \
        else "from an installed copy (no git checkout)"
    v = rec.get("versions", {})
    vers = ", ".join(f"{k} {v[k]}" for k in ("pgjax", "jax", "jaxlib", "numpy", "scipy", "brax", "mujoco-mjx")
                     if v.get(k))
    return (f"Written by `{rec['command']}` {at} on {rec['date']}; python {v.get('python')}, {vers}.\n\n"
            f"{machine.hardware_line(rec['hardware'])}\n\n{VERDICTS}")
