import os

# Persistent compilation cache: repeated `make test` runs skip most XLA compiles.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
os.environ.setdefault("PGJAX_CACHE_DIR", os.environ["JAX_COMPILATION_CACHE_DIR"])  # CLI subprocesses too

# What `pgjax train --seeds N` does for N > 1: the tests vmap seeds too (pgjax/runner/xla_cpu.py).
from pgjax.runner.xla_cpu import enable_sweep_hang_workaround  # noqa: E402

enable_sweep_hang_workaround()
