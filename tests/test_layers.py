"""The layers of ``pgjax`` (``pgjax.LAYERS``, lowest first): each sub-package imports only the layers below it.

Three checks, each able to fail on its own:
* static: every ``import`` of a pgjax module anywhere in a module's source (module level or inside
  a function) goes to the same layer or one below;
* dynamic: a fresh interpreter that imports every module of a layer finds no module of a higher
  layer in ``sys.modules`` (and ``pgjax.core`` loads no env, trainer or runner module, nor Brax);
* no import cycle between pgjax modules at module level.
"""
import ast
import functools
import json
import os
import pathlib
import subprocess
import sys

import pytest

from pgjax import LAYERS

ROOT = pathlib.Path(__file__).resolve().parents[1] / "pgjax"


def _modules():
    """{dotted module name: path} of every module of the package."""
    out = {}
    for p in sorted(ROOT.rglob("*.py")):
        rel = p.relative_to(ROOT.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


MODULES = _modules()


def layer_of(module: str):
    """The index of ``module``'s layer in ``LAYERS`` (None for the top-level ``pgjax`` package)."""
    parts = module.split(".")
    if len(parts) < 2 or parts[1] == "__main__":
        return None
    return LAYERS.index(parts[1])


def _targets(node, module: str, is_package: bool):
    """The pgjax modules an import node names (``from pgjax.a import b`` names ``pgjax.a.b`` where
    that is a module, else ``pgjax.a``)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name.split(".")[0] == "pgjax"]
    if node.level:
        base = module.split(".") if is_package else module.split(".")[:-1]
        base = base[:len(base) - node.level + 1]
        name = ".".join(base + ([node.module] if node.module else []))
    else:
        name = node.module or ""
    if name.split(".")[0] != "pgjax":
        return []
    return [f"{name}.{a.name}" if f"{name}.{a.name}" in MODULES else name for a in node.names]


def _imports(module: str, top_level_only: bool):
    path = MODULES[module]
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else ast.walk(tree)
    out = set()
    for node in nodes:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            out.update(_targets(node, module, path.name == "__init__.py"))
    return out


def test_every_module_belongs_to_a_layer():
    stray = [m for m in MODULES if m.count(".") >= 1 and m.split(".")[1] not in LAYERS + ("__main__",)]
    assert not stray, f"modules outside the layers {LAYERS}: {stray}"


@pytest.mark.parametrize("module", [m for m in MODULES if layer_of(m) is not None])
def test_imports_go_down(module):
    mine = layer_of(module)
    up = sorted(t for t in _imports(module, top_level_only=False)
                if layer_of(t) is not None and layer_of(t) > mine)
    assert not up, f"{module} (layer {LAYERS[mine]}) imports higher layers: {up}"


def test_no_import_cycles():
    graph = {m: {t for t in _imports(m, top_level_only=True) if t in MODULES and t != m} for m in MODULES}
    state, stack = {}, []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in graph[m]:
            if state.get(t) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(t):] + [t]))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m)


def _loaded_after_import(modules):
    code = ("import sys\n" + "".join(f"import {m}\n" for m in modules)
            + "print('\\n'.join(sorted(m for m in sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert out.returncode == 0, out.stderr[-2000:]
    return set(out.stdout.split())


@functools.cache
def _loaded_bottom_up():
    """{layer: modules loaded once it and every layer below it are imported}, in one subprocess:
    importing the layers bottom up, whatever of a higher layer is loaded after layer k came from
    layers ≤ k (nothing imported it yet), as in a fresh process per layer, for one start of jax.
    A defect shows in its own layer and every layer above; the lowest failing one names it."""
    code = ["import json, sys", "out = {}"]
    for k, layer in enumerate(LAYERS[:-1]):
        code += [f"import {m}" for m in sorted(m for m in MODULES if layer_of(m) == k)]
        code.append(f"out[{layer!r}] = sorted(sys.modules)")
    code.append("print(json.dumps(out))")
    out = subprocess.run([sys.executable, "-c", "\n".join(code)], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert out.returncode == 0, out.stderr[-2000:]
    return {k: set(v) for k, v in json.loads(out.stdout.splitlines()[-1]).items()}


@pytest.mark.parametrize("layer", LAYERS[:-1])
def test_a_layer_loads_nothing_above_it(layer):
    mine = LAYERS.index(layer)
    loaded = _loaded_bottom_up()[layer]
    above = sorted(m for m in loaded if m.startswith("pgjax.") and layer_of(m) is not None
                   and layer_of(m) > mine)
    assert not above, f"importing pgjax.{layer} loaded higher layers: {above}"


def test_core_is_usable_alone():
    """``import pgjax.core`` brings jax, optax and chex, and nothing of envs, training or Brax."""
    loaded = _loaded_after_import(["pgjax.core"])
    pg = sorted(m for m in loaded if m.startswith("pgjax.") and not m.startswith("pgjax.core"))
    assert not pg, pg
    heavy = sorted(m for m in loaded if m.split(".")[0] in ("brax", "mujoco", "orbax", "matplotlib", "tqdm",
                                                              "scipy", "pandas", "tensorboardX"))
    assert not heavy, heavy


def test_the_layer_checks_can_fail(tmp_path):
    """A planted upward import is caught by the static check (the check is not vacuous)."""
    src = "from pgjax.runner import io\n"
    tree = ast.parse(src)
    targets = _targets(tree.body[0], "pgjax.core.estimators", False)
    assert targets == ["pgjax.runner.io"] and layer_of(targets[0]) > layer_of("pgjax.core.estimators")
