"""Imports inside ``pgjax``: a function-local import only defers a heavy optional dependency and says
so in a comment; no module loads code by file path or reaches into ``experiments/`` or ``benchmarks/``.

Both are static walks over the package's source, so they cost no import of jax.
"""
import ast
import io
import pathlib
import re
import tokenize

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1] / "pgjax"
SOURCES = sorted(ROOT.rglob("*.py"))

DEFERRABLE = {"matplotlib", "tensorboardX", "tqdm", "orbax", "brax", "mujoco", "scipy", "gymnax",
              "mujoco_playground"}
"""Top-level modules a function may import: heavy to import and needed only by some paths (figures,
TensorBoard, progress bars, checkpoints, Brax/MJX envs, independent references, the optional gymnax
and Playground suites)."""

STANDALONE = {"pgjax/runner/machine.py": {"jax", "pgjax"}}
"""Modules loaded by file path from venvs without pgjax (the Brax-PPO worker): standard library only
at module level, so jax (and pgjax's quiet MJX import) are deferred to the functions that use them."""

_DIRECTIVE = re.compile(r"(noqa(:\s*[A-Z]+\d+(,\s*[A-Z]+\d+)*)?|type:\s*ignore(\[[^\]]*\])?|pragma:[^#]*)")


def _comments(source: str) -> dict:
    """{line number: comment text} with linter directives (``noqa``, ``type: ignore``) removed."""
    out = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            text = _DIRECTIVE.sub("", tok.string.lstrip("#")).strip(" #")
            if text:
                out[tok.start[0]] = text
    return out


def function_local_imports(path: pathlib.Path):
    """``(line, top-level module, has a comment)`` for each import statement inside a function body
    (nested functions included, each statement once)."""
    source = path.read_text()
    tree = ast.parse(source)
    comments = _comments(source)
    lines = source.splitlines()
    seen, out = set(), []
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if not isinstance(node, (ast.Import, ast.ImportFrom)) or node.lineno in seen:
                continue
            seen.add(node.lineno)
            if isinstance(node, ast.Import):
                tops = {a.name.split(".")[0] for a in node.names}
            else:
                tops = {"pgjax" if node.level else (node.module or "").split(".")[0]}
            above = node.lineno - 1
            own = any(n in comments for n in range(node.lineno, node.end_lineno + 1))
            commented = own or (above in comments and lines[above - 1].lstrip().startswith("#"))
            out.extend((node.lineno, top, commented) for top in sorted(tops))
    return sorted(out)


def _rel(path: pathlib.Path) -> str:
    return str(path.relative_to(ROOT.parent))


@pytest.mark.parametrize("path", SOURCES, ids=_rel)
def test_function_local_imports_defer_a_heavy_optional_dependency_and_say_so(path):
    allowed = DEFERRABLE | STANDALONE.get(_rel(path), set())
    bad = [f"{_rel(path)}:{line}: {top}" + ("" if top in allowed else " (not a heavy optional dependency)")
           + ("" if ok else " (no comment giving the reason)")
           for line, top, ok in function_local_imports(path) if top not in allowed or not ok]
    assert not bad, "function-local imports to hoist to module level or explain:\n" + "\n".join(bad)


def test_the_import_check_can_fail(tmp_path):
    """A bare ``import jax`` in a function and an uncommented deferred matplotlib are both caught;
    a commented deferred scipy (inline or on the line above) passes."""
    p = tmp_path / "m.py"
    p.write_text("def f():\n    import jax\n\n"
                 "def g():\n    import matplotlib.pyplot as plt  # noqa: F401\n\n"
                 "def h():\n    import scipy.linalg  # deferred: heavy, only the reference needs it\n"
                 "    # deferred: heavy, only the reference needs it\n    from scipy import optimize\n")
    assert function_local_imports(p) == [(2, "jax", False), (5, "matplotlib", False),
                                         (8, "scipy", True), (10, "scipy", True)]


_BY_PATH = {"spec_from_file_location", "run_path", "load_source", "SourceFileLoader", "exec_module"}


@pytest.mark.parametrize("path", SOURCES, ids=_rel)
def test_nothing_loads_code_by_path_or_from_experiments_or_benchmarks(path):
    """The package runs from an installed copy: no ``importlib.util.spec_from_file_location``/``runpy``
    loading, no ``sys.path`` edits, no import of the clone's ``experiments`` or ``benchmarks``."""
    tree = ast.parse(path.read_text())
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and (node.attr in _BY_PATH or (
                node.attr == "path" and isinstance(node.value, ast.Name) and node.value.id == "sys")):
            bad.append(f"{node.lineno}: {ast.unparse(node)}")
        elif isinstance(node, ast.Name) and node.id in _BY_PATH:
            bad.append(f"{node.lineno}: {node.id}")
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            bad += [f"{node.lineno}: import {n}" for n in names
                    if n.split(".")[0] in ("experiments", "benchmarks", "runpy", "common")]
    assert not bad, f"{_rel(path)} loads code outside the package: {bad}"
