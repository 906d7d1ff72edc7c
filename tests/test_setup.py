"""The installed set: every Brax backend the CLI offers builds and steps an env, the installed
versions equal constraints.txt, and `pgjax --version` / config.json report them."""
import os
import re
import subprocess
import sys
from importlib import metadata

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax import envs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# one Brax compile each, in test-long; make test steps spring through test_rollout's Brax test
@pytest.mark.parametrize("backend", [pytest.param(b, marks=pytest.mark.long) for b in envs.BRAX_BACKENDS])
def test_every_brax_backend_builds_and_steps_an_env(backend):
    """mujoco 4.1.0 + brax 0.14.2 fail here for spring/positional/generalized (MjModel.geom_solmix)."""
    env = envs.make("inverted_pendulum", episode_length=10, backend=backend)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    step = jax.jit(env.step)
    for _ in range(3):
        state = step(state, jnp.full((env.action_size,), 0.5))
    obs = np.asarray(state.obs)
    assert obs.shape == (4,) and np.all(np.isfinite(obs))
    assert float(np.abs(obs).sum()) > 0  # the action moved the cart: the physics ran


def _pins(path):
    pins = {}
    for line in open(path):
        line = line.split("#")[0].strip()
        if line:
            name, version = line.split("==")
            pins[re.sub(r"[-_.]+", "-", name).lower()] = version
    return pins


def test_installed_versions_equal_the_constraints_file():
    pins = _pins(os.path.join(ROOT, "constraints.txt"))
    for name in ("jax", "jaxlib", "brax", "mujoco", "mujoco-mjx", "optax", "chex", "numpy"):
        assert name in pins, f"constraints.txt does not pin {name}"
    wrong = {n: (v, metadata.version(n)) for n, v in pins.items() if metadata.version(n) != v}
    assert not wrong, f"installed versions differ from constraints.txt (pinned, installed): {wrong}"


def test_version_flag_prints_pgjax_and_library_versions():
    r = subprocess.run([sys.executable, "-m", "pgjax", "--version"], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == f"pgjax {metadata.version('pgjax')}"
    for name in ("jax", "brax", "mujoco", "mujoco-mjx", "optax"):
        assert f"  {name} {metadata.version(name)}" in lines


def test_cli_prints_no_warp_import_noise():
    r = subprocess.run([sys.executable, "-m", "pgjax", "list"], capture_output=True, text=True,
                       cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "Failed to import" not in r.stdout + r.stderr


def _shell_pins(path):
    """{package: version} of the one ``*_PINS="..."`` line of a benchmarks/<set>_pins.sh file."""
    line = next(ln for ln in open(path) if re.match(r"^[A-Z]+_PINS=", ln))
    return dict(p.split("==") for p in line.split("=", 1)[1].strip().strip('"').split())


def test_every_benchmark_venv_is_pinned_and_covered_by_make_lock():
    """Each benchmarks/<set>_pins.sh has a constraints-<set>.txt holding its pins at the same
    versions, and both setup_venv.sh and .ci/lock.sh take the set (issue 29: every venv pinned)."""
    root, bench = ROOT, os.path.join(ROOT, "benchmarks")
    sets = sorted(f[:-len("_pins.sh")] for f in os.listdir(bench) if f.endswith("_pins.sh"))
    assert {"brax", "rejax", "jumanji"} <= set(sets), sets
    lock, setup = (open(os.path.join(root, p)).read() for p in (".ci/lock.sh", "benchmarks/setup_venv.sh"))
    for s in sets:
        text = open(os.path.join(bench, f"constraints-{s}.txt")).read().lower().replace("_", "-")
        for pkg, ver in _shell_pins(os.path.join(bench, f"{s}_pins.sh")).items():
            assert f"\n{pkg.lower().replace('_', '-')}=={ver}\n" in text, (s, pkg, ver)
        assert re.search(rf"\b{s}\b", lock.split("case")[1]) and f"  {s})" in setup, s
    default = re.search(r"^LOCK \?=(.*)$", open(os.path.join(root, "Makefile")).read(), re.M).group(1).split()
    assert sorted((set(sets) | {"main"}) - set(default)) == [], default   # a bare `make lock` re-resolves them all
