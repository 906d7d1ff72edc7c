"""The docs' generated blocks: ``python -m pgjax.registry.tables`` rewrites, in each file of ``FILES``,
the text between ``<!-- NAME:begin -->`` and ``<!-- NAME:end -->`` from the method, env and presets
tables and the packages' ``__all__`` (``tests/test_docs.py`` fails when a file and its blocks drift apart)."""
from __future__ import annotations

import ast
import os
import re
import sys

import pgjax
from pgjax import envs
from pgjax.registry import methods, presets

FILES = {"README.md": ("methods-table", "envs-table", "presets-table", "presets-by-method", "public-api")}
"""The generated blocks each document holds, by path from the repository root (each block in one file)."""

_PACKAGE_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def envs_table() -> str:
    """The README's env table, generated from ``pgjax.envs.ENVS``."""
    rows = ["| `--env` | what | actions | policy | backends | refused methods |", "|---|---|---|---|---|---|"]
    for name, e in envs.ENVS.items():
        refused = [m for m in methods.METHODS if methods.refusal(m, name)]
        rows.append(f"| `{name}` | {e.help} | {e.action_space} | {e.policy.__name__.removesuffix('_for')} "
                    f"| {', '.join(e.backends) or '—'} | {', '.join(refused) or '—'} |")
    return "\n".join(rows)


def layer_all(layer: str) -> list:
    """``pgjax.<layer>.__all__`` read from its ``__init__.py`` source, without importing the layer.

    The registry lists the public names of the layers above it this way so that it never imports
    them; ``ValueError`` when ``__all__`` is missing or not a literal list of strings.
    """
    path = os.path.join(_PACKAGE_DIR, layer, "__init__.py")
    with open(path) as f:
        tree = ast.parse(f.read(), path)
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            names = ast.literal_eval(node.value)
            if isinstance(names, (list, tuple)) and all(isinstance(n, str) for n in names):
                return list(names)
    raise ValueError(f"{path}: no literal list of strings assigned to __all__")


def public_names() -> dict:
    """``{package: (modules, names)}`` for ``pgjax`` and each layer: its ``__all__`` split into the
    sub-modules it re-exports and the other names, in ``__all__``'s order."""
    out = {"pgjax": ([n for n in pgjax.__all__ if n in pgjax.LAYERS],
                     [n for n in pgjax.__all__ if n not in pgjax.LAYERS])}
    for layer in pgjax.LAYERS:
        here = os.path.join(_PACKAGE_DIR, layer)
        names = layer_all(layer)
        is_module = [os.path.isfile(os.path.join(here, n + ".py"))
                     or os.path.isfile(os.path.join(here, n, "__init__.py")) for n in names]
        out[f"pgjax.{layer}"] = ([n for n, m in zip(names, is_module) if m],
                                 [n for n, m in zip(names, is_module) if not m])
    return out


def public_api_table() -> str:
    """The README's public-names table: one row per package, generated from the ``__all__`` lists."""
    rows = ["| package | modules | names |", "|---|---|---|"]
    for package, (modules, names) in public_names().items():
        rows.append(f"| `{package}` | {_code_list(modules)} | {_code_list(names)} |")
    return "\n".join(rows)


def _code_list(names) -> str:
    return ", ".join(f"`{n}`" for n in names) or "—"


def blocks() -> dict:
    """``{block name: its current text}`` for every generated block of ``FILES``."""
    return {"methods-table": methods.markdown_table(), "envs-table": envs_table(),
            "public-api": public_api_table(),
            "presets-table": presets.markdown_table(), "presets-by-method": presets.by_method_table()}


def render(text: str, names=None) -> str:
    """``text`` with the generated blocks ``names`` (default: all) replaced by their current content.

    ``ValueError`` when a named block has no ``<!-- NAME:begin/end -->`` pair in ``text``, so a
    deleted marker fails instead of silently freezing the block.
    """
    current = blocks()
    for name in current if names is None else names:
        pattern = re.compile(rf"(<!-- {name}:begin -->\n).*?(<!-- {name}:end -->)", re.S)
        if not pattern.search(text):
            raise ValueError(f"no <!-- {name}:begin/end --> markers in the text")
        text = pattern.sub(lambda m, body=current[name]: m.group(1) + body + "\n" + m.group(2), text)
    return text


def stale(root: str = ".") -> list:
    """The paths of ``FILES`` (under ``root``) whose generated blocks are not current."""
    out = []
    for path, names in FILES.items():
        with open(os.path.join(root, path)) as f:
            text = f.read()
        if render(text, names) != text:
            out.append(path)
    return out


def main(*args: str) -> int:
    """``python -m pgjax.registry.tables [--check] [PATH ...]`` from the repository root: rewrite the
    blocks of each PATH (default: every file of ``FILES``); ``--check`` writes nothing and exits 1
    when a file is stale."""
    check = "--check" in args
    paths = [a for a in args if a != "--check"] or list(FILES)
    status = 0
    for path in paths:
        with open(path) as f:
            text = f.read()
        new = render(text, FILES.get(os.path.relpath(path).replace(os.sep, "/")))
        if new == text:
            continue
        if check:
            print(f"{path} is stale: run python -m pgjax.registry.tables")
            status = 1
        else:
            with open(path, "w") as f:
                f.write(new)
            print(f"updated {path}")
    return status


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
