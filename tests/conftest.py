import os

# Persistent compilation cache: repeated `make test` runs skip most XLA compiles.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
os.environ.setdefault("PGJAX_CACHE_DIR", os.environ["JAX_COMPILATION_CACHE_DIR"])  # CLI subprocesses too

# Tests compile with LLVM's optimiser off (XLA's own HLO passes still run): most of make test is
# compiling, and this cuts it by about a sixth. PGJAX_TEST_XLA_OPT=default keeps XLA's default.
if os.environ.get("PGJAX_TEST_XLA_OPT", "0") != "default":
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

# What `pgjax train --seeds N` does for N > 1: the tests vmap seeds too (pgjax/runner/xla_cpu.py).
from pgjax.runner.xla_cpu import enable_sweep_hang_workaround  # noqa: E402

enable_sweep_hang_workaround()


_TIMELINE = os.environ.get("PGJAX_TEST_TIMELINE")   # a file: each test's worker, start, end (make test's balance)


if _TIMELINE:
    import time

    import pytest

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):   # runs where the test runs, setup to teardown
        t0 = time.time()
        yield
        with open(_TIMELINE, "a") as f:
            f.write(f"{os.environ.get('PYTEST_XDIST_WORKER', 'main')}\t{t0!r}\t{time.time()!r}\t{item.nodeid}\n")
