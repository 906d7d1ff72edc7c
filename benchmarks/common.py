"""What every benchmark and experiment script shares: the hardware record, tables, figures, the cache.

Import it as a sibling (``python benchmarks/x.py`` puts benchmarks/ first on sys.path): ``import
common``. The experiments get the same functions through ``experiments/common.py``. Only the
standard library is imported at the top, so ``brax_ppo_worker.py`` (Brax's own venv, no pgjax)
can use it too; jax, Brax and matplotlib are imported inside the functions that need them.

The hardware record (CPU, load, devices, versions, the machine speed of
``shared/tools/machine_speed.py``) is ``pgjax.runner.machine``'s, which imports no pgjax, so a venv
without pgjax loads that one file by path and records its machine the same way.
"""
from __future__ import annotations

import importlib.util
import os

# pgjax/runner/machine.py by path, not ``import pgjax``: importing the package would start jax
# before a script sets XLA_FLAGS, and the Brax-PPO worker's venv has no pgjax at all
_spec = importlib.util.spec_from_file_location(
    "pgjax_machine", os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                  "pgjax", "runner", "machine.py"))
machine = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(machine)

REFERENCE_STEPS_PER_S = machine.REFERENCE_STEPS_PER_S
cpu_model, loadavg, package_versions = machine.cpu_model, machine.loadavg, machine.package_versions
machine_speed, hardware_record, hardware_line = machine.machine_speed, machine.hardware_record, machine.hardware_line


# --- tables, figures, compilation cache -----------------------------------------------------------

def print_table(title: str, header, rows, align: str = ">") -> None:
    """An aligned plain-text table under ``title`` (``align``: ">" right, "<" left)."""
    print(f"\n{title}")
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(header)]
    print("  " + "  ".join(f"{h!s:{align}{w}}" for h, w in zip(header, widths)))
    for r in rows:
        print("  " + "  ".join(f"{c!s:{align}{w}}" for c, w in zip(r, widths)))


def markdown_table(header, rows) -> str:
    """A markdown table of already formatted cells (header row, separator, one line per row)."""
    lines = ["| " + " | ".join(map(str, header)) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(map(str, r)) + " |" for r in rows]
    return "\n".join(lines)


def pyplot():
    """``matplotlib.pyplot`` on the non-interactive Agg backend (scripts only save figures)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def use_compilation_cache(path):
    """Point JAX's persistent compilation cache at ``path`` (falsy: leave it off, so compile figures
    are cold — unlike the CLI, whose default is the user cache); returns the abs path or None.
    ``pgjax.runner.programs.use_compilation_cache`` sets it (compiles that took ≥ 1 s are stored)."""
    if not path:
        return None
    from pgjax.runner.programs import use_compilation_cache as use
    return use(os.path.abspath(path))


def setting_value(text: str):
    """A ``NAME=VALUE`` override's value from the command line: true/false, ``64,64`` (a tuple of
    ints), an int, a float, else the string itself."""
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    if "," in text:
        return tuple(int(v) for v in text.split(","))
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text
