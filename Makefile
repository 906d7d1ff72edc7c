# Set-up is two commands: `make demo` and `make test`; both bootstrap .venv when it is absent.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

BRAX_VENV := benchmarks/.venv-brax
REJAX_VENV := benchmarks/.venv-rejax
JUMANJI_VENV := benchmarks/.venv-jumanji

.PHONY: venv test test-long demo bench bench-fast clean lock lint results

# constraints.txt pins the whole resolved set the project was measured with (`make lock` regenerates it).
$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[test,gymnax,playground]'
	touch $(STAMP)

venv: $(STAMP)

# The suite (about 7-10 minutes on 2 cores from a cold compilation cache). The few end-to-end runs
# that compile MJX training programs or start several processes are marked `long`: `make test-long`.
test: $(STAMP)
	$(PY) -m pytest -n 2 --dist loadfile --durations=15 -m "not long" tests

test-long: $(STAMP)
	$(PY) -m pytest -n 2 --durations=15 -m long tests

lint: $(STAMP)
	$(VENV)/bin/ruff check .

demo: $(STAMP)
	$(PY) -m pgjax demo --out runs/demo

# Brax's own trainers need jax 0.9 (jax 0.10 removed device_put_replicated): a separate venv.
$(BRAX_VENV)/.installed: benchmarks/setup_venv.sh benchmarks/brax_pins.sh benchmarks/constraints-brax.txt
	PYTHON=$(PYTHON) bash benchmarks/setup_brax_venv.sh

# rejax 0.1.3 (the gymnax peer) runs only on gymnax 0.0.9: a separate venv.
$(REJAX_VENV)/.installed: benchmarks/setup_venv.sh benchmarks/rejax_pins.sh benchmarks/constraints-rejax.txt
	PYTHON=$(PYTHON) bash benchmarks/setup_rejax_venv.sh

$(JUMANJI_VENV)/.installed: benchmarks/setup_venv.sh benchmarks/jumanji_pins.sh benchmarks/constraints-jumanji.txt
	PYTHON=$(PYTHON) bash benchmarks/setup_venv.sh jumanji

bench: $(STAMP) $(BRAX_VENV)/.installed $(REJAX_VENV)/.installed $(JUMANJI_VENV)/.installed
	$(PY) benchmarks/rollout.py
	$(PY) benchmarks/progress_overhead.py
	$(PY) benchmarks/seed_sweep.py
	$(PY) benchmarks/sweep.py
	$(PY) benchmarks/fisher.py
	$(PY) benchmarks/tetris.py
	$(PY) benchmarks/vs_brax_ppo.py
	$(PY) benchmarks/backends.py
	$(PY) benchmarks/profile_iteration.py --env hopper
	$(PY) benchmarks/compile_time.py
	$(PY) benchmarks/locomotion.py   # the fair protocol: days on 2 cores; resumable
	$(PY) benchmarks/suites.py       # hours on 2 cores; resumable: finished runs are skipped

bench-fast: $(STAMP) $(BRAX_VENV)/.installed $(REJAX_VENV)/.installed
	$(PY) benchmarks/seed_sweep.py --fast
	$(PY) benchmarks/sweep.py --fast
	$(PY) benchmarks/vs_brax_ppo.py --fast
	$(PY) benchmarks/locomotion.py --fast --envs hopper
	$(PY) benchmarks/suites.py --fast

# docs/results/<study>.md from the JSON files each study wrote (standard library only: no venv needed).
results:
	$(PYTHON) benchmarks/results.py

# Re-resolve the dependency sets in fresh venvs (LOCK=main, brax, rejax or jumanji for one; default
# all four); then `make test` (and `make bench` after a brax or rejax lock) before committing.
LOCK ?= main brax rejax jumanji
lock:
	PYTHON=$(PYTHON) bash .ci/lock.sh $(LOCK)

clean:
	rm -rf $(VENV) $(BRAX_VENV) $(REJAX_VENV) $(JUMANJI_VENV) runs .pytest_cache
