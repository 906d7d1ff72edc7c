"""The program cache (``pgjax.runner.programs``): a hit traces nothing and computes what ``jax.jit`` does,
bit for bit; the key moves with the recipe, the inputs and pgjax's sources; a broken entry is traced
again; a whole CLI run from the cache writes the same metrics as one without it."""
import json
import os
import subprocess
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax.runner import programs

RECIPE = {"env": "test", "method": "test", "settings": {"a": 1}}


def _counted():
    """A function whose Python body counts its traces; (state dict, key) -> (state, metric)."""
    traces = []

    def fn(state, k):
        traces.append(1)
        noise = jax.random.normal(k, state["w"].shape)
        w = state["w"] * 0.9 + 0.1 * jnp.tanh(noise) + state["lr"]
        return {"w": w, "lr": state["lr"]}, {"mean": jnp.mean(w), "n": jnp.sum(w > 0)}
    return fn, traces


def _args():
    return {"w": jnp.linspace(-1.0, 1.0, 12).reshape(3, 4), "lr": 0.01}, jax.random.PRNGKey(3)


def test_a_hit_traces_nothing_and_equals_jit_bit_for_bit(tmp_path):
    d = str(tmp_path)
    fn, traces = _counted()
    ref = jax.jit(fn)(*_args())
    first = programs.compile_cached(fn, _args(), label="step", recipe=RECIPE, directory=d, donate_argnums=(0,))
    files = os.listdir(d)
    assert len(files) == 1 and files[0].endswith(programs.SUFFIX)
    n = len(traces)
    fn2, traces2 = _counted()
    second = programs.compile_cached(fn2, _args(), label="step", recipe=RECIPE, directory=d, donate_argnums=(0,))
    assert traces2 == [] and len(traces) == n                     # read from disk: nothing traced
    for out in (first(*_args()), second(*_args())):
        assert jax.tree.structure(out) == jax.tree.structure(ref)
        for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(ref)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    state, _ = second(*_args())                                   # donated input, outputs chain
    state, m = second(state, jax.random.PRNGKey(4))
    assert np.isfinite(float(m["mean"]))


def test_the_key_moves_with_the_recipe_the_inputs_and_the_sources(tmp_path, monkeypatch):
    d = str(tmp_path)
    fn, _ = _counted()
    programs.compile_cached(fn, _args(), label="step", recipe=RECIPE, directory=d)
    programs.compile_cached(fn, _args(), label="step", recipe=dict(RECIPE, settings={"a": 2}), directory=d)
    state, k = _args()
    programs.compile_cached(fn, ({"w": state["w"][:2], "lr": 0.01}, k), label="step", recipe=RECIPE, directory=d)
    programs.compile_cached(fn, _args(), label="other", recipe=RECIPE, directory=d)
    assert len(os.listdir(d)) == 4
    monkeypatch.setattr(programs, "source_digest", lambda: "an edited pgjax")
    fn2, traces2 = _counted()
    programs.compile_cached(fn2, _args(), label="step", recipe=RECIPE, directory=d)
    assert len(os.listdir(d)) == 5 and len(traces2) >= 1


def test_the_key_ignores_object_addresses_in_static_tree_data():
    """MJX keeps static model arrays in the tree as objects whose repr is an address."""
    class Opaque:
        pass

    @jax.tree_util.register_pytree_node_class
    class Box:
        def __init__(self, x, meta):
            self.x, self.meta = x, meta

        def tree_flatten(self):
            return (self.x,), self.meta

        @classmethod
        def tree_unflatten(cls, meta, children):
            return cls(children[0], meta)
    keys = []
    for _ in range(2):
        leaves, tree = jax.tree.flatten(Box(jnp.ones(2), Opaque()))
        assert " at 0x" in str(tree)
        keys.append(programs.program_key("l", RECIPE, leaves, tree))
    assert keys[0] == keys[1]


def test_a_broken_entry_is_traced_again_and_rewritten_and_off_means_plain_jit(tmp_path, monkeypatch):
    d = str(tmp_path)
    fn, _ = _counted()
    programs.compile_cached(fn, _args(), label="step", recipe=RECIPE, directory=d)
    (path,) = [os.path.join(d, f) for f in os.listdir(d)]
    with open(path, "wb") as f:
        f.write(b"truncated")
    fn2, traces2 = _counted()
    with pytest.warns(UserWarning, match="unreadable"):
        again = programs.compile_cached(fn2, _args(), label="step", recipe=RECIPE, directory=d)
    assert len(traces2) >= 1 and os.path.getsize(path) > 100
    np.testing.assert_array_equal(np.asarray(again(*_args())[0]["w"]), np.asarray(jax.jit(fn)(*_args())[0]["w"]))
    e = str(tmp_path / "none")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        programs.compile_cached(fn, _args(), label="step", recipe=None, directory=e)       # no recipe: not kept
    assert not os.path.exists(e)
    assert programs.directory_for("") is None and programs.directory_for("/c") == os.path.join("/c", "programs")
    monkeypatch.setenv("PGJAX_PROGRAM_CACHE", "0")
    assert programs.directory_for("/c") is None


def _train(tmp_path, name, cache, programs_on):
    out = tmp_path / name
    env = dict(os.environ, PGJAX_PROGRAM_CACHE="1" if programs_on else "0")
    r = subprocess.run([sys.executable, "-m", "pgjax", "train", "--env", "two_action", "--method", "reinforce",
                        "--seeds", "2", "--num-iterations", "6", "--eval-every", "2", "--quiet",
                        "--cache", cache, "--out", str(out)], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    return (out / "metrics.csv").read_text(), json.loads((out / "summary.json").read_text())


@pytest.mark.long
def test_a_cli_run_from_the_program_cache_writes_the_same_metrics(tmp_path):
    """Three CLI processes (≈ 25 s): in ``make test-long``; the suite's other CLI runs use the cache too."""
    cache = str(tmp_path / "cache")
    first, _ = _train(tmp_path, "a", cache, True)
    n = len(os.listdir(os.path.join(cache, "programs")))
    assert n == 3                                               # init, chunk, evaluation
    second, s = _train(tmp_path, "b", cache, True)
    assert len(os.listdir(os.path.join(cache, "programs"))) == n and s["status"] == "finished"
    plain, _ = _train(tmp_path, "c", str(tmp_path / "other"), False)
    assert not os.path.exists(tmp_path / "other" / "programs")
    assert first == second == plain
